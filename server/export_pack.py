"""Many recordings in one page, each distinct array stored once.

The steps of a lesson share nearly all of their arrays: every recording starts with a snapshot of
the whole scene (about 1 MB of meshes, faces and skin weights), and only the breath differs. Inside
one ``.viser`` file viser already stores identical buffers once; across files it cannot. So the
single-file page does not carry the step files themselves but their parts, in viser's own layout:

* every distinct binary buffer of every step, concatenated and gzip-compressed, once;
* each distinct msgpack metadata (gzip-compressed), and per step which one it is and the list of
  buffers it uses, in order.

The page's script (``server.export_page``) puts a step's file back together exactly as viser's
``StateSerializer.serialize`` lays it out, ``[u64 metadata size][metadata][8-byte-aligned
buffers]``, and hands it to the player inside an uncompressed zstd frame (raw blocks, which the
player's decoder reads like any other). gzip because browsers decompress it natively
(``DecompressionStream``, which viser's own page loader needs too). Measured on the shipped tour
(11 steps): 17.8 MB of step files become 9.1 MB. :func:`unpack_inner` is the same assembly in
Python, for the tests.
"""

from __future__ import annotations

import gzip
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import msgspec
import zstandard

__all__ = ["Pack", "PackedStep", "pack_recordings", "split_recording", "unpack_inner"]


@dataclass(frozen=True)
class PackedStep:
    metadata: int
    """Index into :attr:`Pack.metadata` (steps with the same recording share one)."""
    buffers: tuple[int, ...]
    """Indices into :attr:`Pack.lengths` of the step's buffers, in the step's own order."""


@dataclass(frozen=True)
class Pack:
    buffers: bytes
    """gzip of every distinct buffer, concatenated in index order."""
    lengths: tuple[int, ...]
    metadata: tuple[bytes, ...]
    """gzip of each distinct msgpack metadata, unchanged (its buffer indices are its step's own)."""
    steps: tuple[PackedStep, ...]


def _inner(recording: bytes) -> bytes:
    size = int.from_bytes(recording[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(recording[8:], max_output_size=size)
    if len(inner) != size:
        raise ValueError("not a .viser recording: its size header does not match its contents")
    return inner


def split_recording(recording: bytes) -> tuple[bytes, list[bytes]]:
    """The msgpack metadata and the binary buffers of a ``.viser`` file."""
    inner = _inner(recording)
    size = int.from_bytes(inner[:8], "little")
    metadata = inner[8 : 8 + size]
    lengths = msgspec.msgpack.decode(metadata)["binaryBufferLengths"]
    buffers, offset = [], 8 + size
    for length in lengths:
        offset += -offset % 8
        buffers.append(inner[offset : offset + length])
        offset += length
    if offset != len(inner):
        raise ValueError("not a .viser recording: its buffers do not fill it")
    return metadata, buffers


def _gzip(data: bytes) -> bytes:
    # mtime=0: the same lesson exports to the same bytes.
    return gzip.compress(data, compresslevel=9, mtime=0)


def pack_recordings(recordings: Sequence[bytes]) -> Pack:
    buffer_index: dict[bytes, int] = {}
    distinct: list[bytes] = []
    metadata_index: dict[bytes, int] = {}
    metadatas: list[bytes] = []
    steps = []
    for recording in recordings:
        metadata, buffers = split_recording(recording)
        indices = []
        for buffer in buffers:
            digest = hashlib.sha256(buffer).digest()
            if digest not in buffer_index:
                buffer_index[digest] = len(distinct)
                distinct.append(buffer)
            indices.append(buffer_index[digest])
        digest = hashlib.sha256(metadata).digest()
        if digest not in metadata_index:
            metadata_index[digest] = len(metadatas)
            metadatas.append(_gzip(metadata))
        steps.append(PackedStep(metadata_index[digest], tuple(indices)))
    return Pack(_gzip(b"".join(distinct)), tuple(len(b) for b in distinct), tuple(metadatas), tuple(steps))


def unpack_inner(pack: Pack, index: int) -> bytes:
    """Step ``index``'s recording, decompressed (what the page's script builds)."""
    shared = gzip.decompress(pack.buffers)
    starts = [0]
    for length in pack.lengths:
        starts.append(starts[-1] + length)
    step = pack.steps[index]
    metadata = gzip.decompress(pack.metadata[step.metadata])
    parts = [len(metadata).to_bytes(8, "little"), metadata]
    offset = 8 + len(metadata)
    for buffer in step.buffers:
        parts.append(b"\0" * (-offset % 8))
        offset += -offset % 8
        parts.append(shared[starts[buffer] : starts[buffer + 1]])
        offset += pack.lengths[buffer]
    return b"".join(parts)

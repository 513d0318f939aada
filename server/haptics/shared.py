"""Named arrays packed into one buffer: private memory, or a shared-memory segment another process attaches.

The force loop and the surfaces exchange everything through preallocated arrays. When the loop runs in
its own process those arrays must live in ``multiprocessing.shared_memory``; laying them out in one
block makes the child's view a single attach (by name) with the same shapes, and one unlink cleans up.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

__all__ = ["ArrayBlock", "BlockSpec"]

# Cache-line alignment keeps arrays written by different threads off each other's lines.
_ALIGN = 64


class _Segment(shared_memory.SharedMemory):
    """A segment whose views may outlive it: numpy arrays handed to a kernel or a test keep the mapping
    exported, and the standard class would print a BufferError from its finaliser."""

    def __del__(self) -> None:
        with contextlib.suppress(BufferError):
            self.close()


@dataclass(frozen=True)
class BlockSpec:
    """What a process needs to attach a block: the segment's name and the arrays' layout."""

    name: str | None
    layout: tuple[tuple[str, tuple[int, ...], str], ...]
    """(array name, shape, dtype string) in packing order."""


def _offsets(layout) -> tuple[list[int], int]:
    offsets = []
    position = 0
    for _, shape, dtype in layout:
        position = -(-position // _ALIGN) * _ALIGN
        offsets.append(position)
        position += int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    return offsets, max(position, 1)


class ArrayBlock:
    """Arrays laid out in one zero-filled buffer.

    Args:
        layout: ``{name: (shape, dtype)}``.
        shared: put the buffer in a new shared-memory segment (this block then owns it and unlinks
            it on :meth:`close`) instead of private memory.
    """

    def __init__(self, layout: dict[str, tuple[tuple[int, ...], object]], *, shared: bool = False) -> None:
        packed = tuple((name, tuple(int(n) for n in shape), np.dtype(dtype).str) for name, (shape, dtype) in layout.items())
        offsets, size = _offsets(packed)
        self._owner = True
        if shared:
            self._shm = _Segment(create=True, size=size)
            buffer = self._shm.buf
            name = self._shm.name
        else:
            self._shm = None
            buffer = memoryview(bytearray(size))
            name = None
        self.spec = BlockSpec(name, packed)
        self.arrays = self._views(buffer, packed, offsets)
        for array in self.arrays.values():
            array.fill(0)

    @classmethod
    def attach(cls, spec: BlockSpec) -> ArrayBlock:
        """Open the shared block described by ``spec`` (made by another process); does not own it."""
        if spec.name is None:
            raise ValueError("attach: this block is private to its process (made with shared=False)")
        block = cls.__new__(cls)
        block._owner = False
        # A spawned child shares its parent's resource tracker, so attaching registers nothing new
        # and the owner's unlink is the one that counts.
        block._shm = _Segment(name=spec.name, create=False)
        block.spec = spec
        offsets, _ = _offsets(spec.layout)
        block.arrays = cls._views(block._shm.buf, spec.layout, offsets)
        return block

    @staticmethod
    def _views(buffer, layout, offsets) -> dict[str, np.ndarray]:
        views = {}
        for (name, shape, dtype), offset in zip(layout, offsets):
            count = int(np.prod(shape, dtype=np.int64))
            views[name] = np.frombuffer(buffer, dtype=np.dtype(dtype), count=count, offset=offset).reshape(shape)
        return views

    @property
    def shared(self) -> bool:
        return self._shm is not None

    @property
    def name(self) -> str | None:
        return self.spec.name

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def close(self) -> None:
        """Drop the views; the owner of a shared block also unlinks the segment (its name disappears now,
        the memory once every process has let go of it)."""
        self.arrays = {}
        shm, self._shm = self._shm, None
        if shm is None:
            return
        if self._owner:
            with contextlib.suppress(FileNotFoundError):
                shm.unlink()
        # Arrays handed out earlier (to a finished kernel, a test) may still export the buffer; the
        # mapping then goes when they do.
        with contextlib.suppress(BufferError):
            shm.close()

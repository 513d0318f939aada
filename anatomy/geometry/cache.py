"""Caches for the procedural build: in memory per process, and on disk across processes.

The disk cache is an ``.npz`` per sex whose name carries a hash of the generator's source
(every module of `anatomy.geometry`, plus `anatomy.ids`) and of numpy's version, so editing
any builder invalidates it. Location: ``$RIBCAGE_CACHE_DIR`` if set (an empty value turns the
disk cache off), else ``$XDG_CACHE_HOME/ribcage/geometry`` or ``~/.cache/ribcage/geometry``. A
cache that cannot be read or written is simply ignored: it only saves time. The lungs' fitted edge
flips (``anatomy.triangulation_fit``) are kept in the same directory.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO

import numpy as np

from .assemble import OrganRecord, ThoraxBuild, build_thorax_mm

__all__ = ["add_sources", "cache_directory", "cached_build", "clear_memory_cache", "write_atomically"]

_FORMAT = 1
_memory: dict[str, ThoraxBuild] = {}
_lock = threading.Lock()


def cache_directory() -> Path | None:
    configured = os.environ.get("RIBCAGE_CACHE_DIR")
    if configured is not None:
        return Path(configured) if configured.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ribcage" / "geometry"


def _source_hash() -> str:
    digest = hashlib.sha256(f"format {_FORMAT} numpy {np.__version__}".encode())
    here = Path(__file__).resolve().parent
    add_sources(digest, sorted(here.glob("*.py")) + [here.parent / "ids.py"])
    return digest.hexdigest()[:16]


def add_sources(digest, paths) -> None:
    """Feed each file's name and contents to ``digest``: editing any of them changes the key."""
    for path in paths:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())


def write_atomically(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """``write`` a file beside ``path``, then rename it into place, so a reader never sees half a file; a
    cache that cannot be written is ignored (it only saves time)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as handle:
            write(handle)
        os.replace(handle.name, path)
    except OSError:
        try:
            os.unlink(handle.name)  # type: ignore[possibly-undefined]
        except (OSError, NameError):
            pass


def clear_memory_cache() -> None:
    with _lock:
        _memory.clear()


def cached_build(sex: str, progress: Callable[[str, float], None] | None = None) -> ThoraxBuild:
    with _lock:
        if sex in _memory:
            return _memory[sex]
        directory = cache_directory()
        path = directory / f"thorax-{sex}-{_source_hash()}.npz" if directory is not None else None
        build = _load(path, sex) if path is not None and path.exists() else None
        if build is None:
            build = build_thorax_mm(sex, progress)
            if path is not None:
                _save(path, build)
        _memory[sex] = build
        return build


def _save(path: Path, build: ThoraxBuild) -> None:
    arrays = {"wall/vertices": build.wall_vertices, "wall/faces": build.wall_faces.astype(np.int32)}
    for organ_id, r in build.records.items():
        arrays[f"{organ_id}/vertices"] = r.vertices
        arrays[f"{organ_id}/faces"] = r.faces.astype(np.int32)
        arrays[f"{organ_id}/closed"] = np.array(r.closed)
        arrays[f"{organ_id}/region_names"] = np.array(r.face_region_names, dtype=str)
        if r.face_regions is not None:
            arrays[f"{organ_id}/regions"] = r.face_regions
        for prefix, mapping in (("lm", r.landmarks), ("vs", r.vertex_sets), ("at", r.attachments)):
            for key, value in mapping.items():
                arrays[f"{organ_id}/{prefix}/{key}"] = value
    write_atomically(path, lambda handle: np.savez(handle, **arrays))


def _load(path: Path, sex: str) -> ThoraxBuild | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {key: data[key] for key in data.files}
    except (OSError, ValueError, KeyError):
        return None
    from ..ids import ORGAN_IDS

    records = {}
    try:
        for organ_id in ORGAN_IDS:
            prefix = f"{organ_id}/"
            maps = {"lm": {}, "vs": {}, "at": {}}
            for key, value in contents.items():
                if key.startswith(prefix) and key.count("/") >= 2:
                    _, kind, name = key.split("/", 2)
                    if kind in maps:
                        maps[kind][name] = value
            names = tuple(str(n) for n in contents[prefix + "region_names"])
            records[organ_id] = OrganRecord(
                organ_id,
                contents[prefix + "vertices"],
                contents[prefix + "faces"].astype(np.int64),
                bool(contents[prefix + "closed"]),
                maps["lm"], maps["vs"], maps["at"],
                contents.get(prefix + "regions"),
                names,
            )
    except KeyError:
        return None
    return ThoraxBuild(sex, records, contents["wall/vertices"], contents["wall/faces"].astype(np.int64))

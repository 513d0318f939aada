"""Benchmarks: each prints a table and can write its results as JSON. Run with ``ribcage bench NAME``."""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path


def environment() -> dict:
    import numba
    import numpy

    return {"python": platform.python_version(), "numpy": numpy.__version__, "numba": numba.__version__,
            "machine": platform.machine(), "processor": platform.processor() or "unknown",
            "cpus": __import__("os").cpu_count()}


def write_json(path: str | None, payload: dict) -> None:
    if path is None:
        return
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {target}", file=sys.stderr)


def run_benchmark(
    name: str, json_path: str | None = None, quick: bool = False, options: dict | None = None
) -> int:
    """Run benchmark ``name`` (or "all"); ``options`` are benchmark-specific (stream: clients, seconds;
    haptics: seconds; soak: minutes)."""
    if name not in ("chainmail", "thorax", "stream", "haptics", "soak", "all"):
        raise ValueError(f"unknown benchmark {name!r}")
    import importlib

    options = {key: value for key, value in (options or {}).items() if value is not None}

    def chainmail():
        return importlib.import_module("bench.chainmail_bench").main(quick=quick)

    def thorax():
        return importlib.import_module("bench.thorax_bench").main(quick=quick)

    def stream():
        return importlib.import_module("bench.stream_bench").main(
            quick=quick, clients=options.get("clients"), seconds=options.get("seconds")
        )

    def haptics():
        return importlib.import_module("bench.haptics_bench").main(quick=quick, seconds=options.get("seconds"))

    def soak():
        return importlib.import_module("bench.soak_bench").main(quick=quick, minutes=options.get("minutes"))

    # Imported only when run, so one benchmark's dependencies cannot break the other.
    runners = {"chainmail": chainmail, "thorax": thorax, "stream": stream, "haptics": haptics, "soak": soak}
    names = list(runners) if name == "all" else [name]
    results = {}
    for each in names:
        results[each] = runners[each]()
    write_json(json_path, results if name == "all" else results[name])
    return 0

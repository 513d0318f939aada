"""Self-paced benchmark: what one more student costs, for ``server/self_paced.py``'s default cap.

``python -m bench.self_paced_bench [--students 0,2,4,8] [--seconds 20] [--json FILE]``

1. A thorax per student, the design self-paced mode avoids: the time to build one
   (``anatomy.build_thorax``) and one simulation step.
2. Breath tables: the time the one simulation takes to render the tables of the shipped "tour"
   lesson's first step and of deep breathing, their entries and size.
3. Streaming: ``ribcage serve --self-paced`` as it runs (the simulation in its own process), with N
   raw websocket students in a second process (so their decoding does not compete for the server's
   GIL), each at its own place in the tour. Measured over ``seconds``: the server process's CPU
   (every thread: the UI thread's interpolation, bone fits and viser writes, and viser's event loop
   serialising and sending), the student stream task's CPU per streamed frame, and the bytes each
   student receives. The cost per student is the slope of server CPU against N.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import queue
import sys
import time


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _students(url: str, count: int, seconds: float, out) -> None:
    from server.wire import WireClient

    try:
        clients = [WireClient(url, mirror=False).start(timeout_s=120.0) for _ in range(count)]
        out.put(("ready", None))
        time.sleep(5.0)  # every student's tier built and streaming
        before = [c.stats.snapshot() for c in clients]
        out.put(("start", None))
        time.sleep(seconds)
        after = [c.stats.snapshot() for c in clients]
        out.put(("stop", None))
        rates = [(b.bytes - a.bytes) / seconds for a, b in zip(before, after)]
        for client in clients:
            client.close()
        out.put(("result", rates))
    except BaseException as error:  # noqa: BLE001 - reported to the parent
        out.put(("error", f"{type(error).__name__}: {error}"))


def _cpu_s() -> float:
    times = os.times()
    return times.user + times.system


def measure_thorax() -> dict:
    from anatomy import build_thorax

    started = time.perf_counter()
    thorax = build_thorax()
    build_s = time.perf_counter() - started
    for _ in range(60):
        thorax.advance(1 / 60)
    steps = []
    for _ in range(240):
        started = time.perf_counter()
        thorax.advance(1 / 60)
        steps.append(time.perf_counter() - started)
    steps.sort()
    return {"build_s": build_s, "step_ms_median": 1000 * steps[len(steps) // 2], "thorax": thorax}


def measure_tables(thorax) -> list[dict]:
    from server.breath_table import ENTRIES_PER_CHUNK, BreathKey, BreathTable, render_entries, table_volumes
    from server.lessons import load_lesson, resolve_lesson

    tour = load_lesson(resolve_lesson("tour"))
    rows = []
    for label, key in (
        ("tour step 1 (quiet)", BreathKey.of(tour.states[0].breathing)),
        ("deep breathing", BreathKey("deep", (), 1.0)),
    ):
        volumes = table_volumes(key)
        started = time.perf_counter()
        entries = []
        for first in range(0, len(volumes), ENTRIES_PER_CHUNK):
            entries += render_entries(thorax, key, volumes[first : first + ENTRIES_PER_CHUNK])
        table = BreathTable(key, volumes, entries)
        rows.append(
            {
                "table": label,
                "entries": len(table),
                "render_s": time.perf_counter() - started,
                "mb": table.nbytes / 1e6,
            }
        )
    return rows


def measure_streams(counts: list[int], seconds: float) -> list[dict]:
    from anatomy import build_thorax
    from server.app import RibcageApp
    from server.lesson_runtime import LessonSetup
    from server.lessons import load_lesson, resolve_lesson
    from server.sim_process import SimProcess

    lesson = load_lesson(resolve_lesson("tour"))
    rows = []
    for count in counts:
        _progress(f"  {count} student(s)")
        simulation = SimProcess(build_thorax, {}).prepare()
        setup = LessonSetup(lesson=lesson, self_paced=True, max_students=max(counts) + 1)
        app = RibcageApp(simulation=simulation, port=0, lessons=setup, stylus=False).start()
        try:
            # The first step's table is rendered at start; wait for it before measuring.
            deadline = time.monotonic() + 300.0
            while len(app.lessons.tables) == 0 and time.monotonic() < deadline:
                time.sleep(0.5)
            context = multiprocessing.get_context("spawn")
            out = context.Queue()
            process = context.Process(
                target=_students, args=(f"ws://127.0.0.1:{app.port}", count, seconds, out)
            )
            process.start()
            marks, rates = {}, []
            while True:
                try:
                    kind, payload = out.get(timeout=300.0)
                except queue.Empty:
                    raise TimeoutError("the student process went silent") from None
                if kind == "error":
                    raise RuntimeError(payload)
                if kind in ("start", "stop"):
                    task = next(t for t in app.scheduler.tasks() if t.name == "self-paced streams")
                    marks[kind] = (time.perf_counter(), _cpu_s(), task.cpu_s, task.runs)
                if kind == "result":
                    rates = payload
                    break
            process.join(timeout=30.0)
            (t0, cpu0, task0, runs0), (t1, cpu1, task1, runs1) = marks["start"], marks["stop"]
            wall = t1 - t0
            rows.append(
                {
                    "students": count,
                    "server_cpu_share": (cpu1 - cpu0) / wall,
                    "stream_task_ms_per_student_frame": (
                        1000 * (task1 - task0) / max(1, (runs1 - runs0) * count) if count else 0.0
                    ),
                    "kb_s_per_student": (sum(rates) / len(rates) / 1000) if rates else 0.0,
                    # Below the task's rate means the UI thread could not keep up with the students.
                    "stream_hz": (runs1 - runs0) / wall,
                }
            )
        finally:
            app.stop()
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--students", default="0,2,4,8", help="comma-separated student counts")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    counts = [int(c) for c in args.students.split(",")]
    _progress("a thorax per student")
    thorax = measure_thorax()
    _progress(f"  build {thorax['build_s']:.1f} s, step {thorax['step_ms_median']:.1f} ms")
    _progress("breath tables")
    tables = measure_tables(thorax.pop("thorax"))
    for row in tables:
        _progress(f"  {row}")
    _progress("streams")
    streams = measure_streams(counts, args.seconds)
    for row in streams:
        _progress(f"  {row}")
    if len(streams) >= 2:
        first, last = streams[0], streams[-1]
        slope = (last["server_cpu_share"] - first["server_cpu_share"]) / (
            last["students"] - first["students"]
        )
        _progress(f"server CPU per student: {100 * slope:.1f} % of a core")
    result = {"thorax": thorax, "tables": tables, "streams": streams}
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(result, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

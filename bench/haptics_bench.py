"""Haptics benchmark: does the 1 kHz force loop hold its rate while everything else runs?

For each loop variant (``thread``: a nogil numba thread of the server process; ``process``: the same
kernel in a child process over shared memory), for ``seconds``:

* the real thorax (``anatomy.build_thorax``) breathes in the served app (``server.app.create_app``,
  its ``SimLoop`` on a thread of this process, so the simulation, viser and the loop's Python side
  share one GIL);
* every published frame updates the haptic surfaces (``positions_from_frame`` + ``SurfaceSet.update``
  on the simulation thread), the organs taken as the frame shows them;
* a scripted stylus presses into the right lung's mediastinal surface and slides in circles while
  pressing in and out, in continuous contact (the JSON reports the share of ticks in contact);
* 10 raw websocket clients (``server.wire``) are connected from a second process;
* a thread of this process hogs the GIL three quarters of the time, alternating pure-Python work and
  GIL-holding numba work.

Reported per variant: loop rate, median / p99 / worst period, force-kernel microseconds per tick
(median, p99), and the simulation's rate under the same load. Targets: 1000 Hz within 0.5 %, p99
period <= 1.5 ms, force kernel <= 50 us.
"""

from __future__ import annotations

import math
import multiprocessing
import queue
import sys
import threading
import time

import numba as nb
import numpy as np

from . import environment

DEFAULT_SECONDS = 60.0
QUICK_SECONDS = 8.0
WARMUP_S = 3.0
CLIENTS = 10
VARIANTS = ("thread", "process")
TARGETS = {"rate_hz": 1000.0, "rate_tolerance": 0.005, "period_p99_ms": 1.5, "kernel_us": 50.0}
#: The stylus: how far from the surface it starts, how deep it presses (mean and swing), the circle
#: it slides along, and their periods.
APPROACH_M = 0.003
DEPTH_M = 0.005
DEPTH_SWING_M = 0.002
DEPTH_PERIOD_S = 1.5
SLIDE_RADIUS_M = 0.006
SLIDE_PERIOD_S = 4.0
PRESS_S = 0.5


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --- load ------------------------------------------------------------------------------------------


@nb.njit(cache=True)  # deliberately not nogil: this kernel holds the GIL while it runs
def _gil_holding_numba(n):
    total = 0.0
    for i in range(n):
        total += math.sqrt(i + 0.5)
    return total


class _GilHog:
    """A thread that keeps the GIL busy three quarters of the time: 10 ms of Python loops, about 10 ms
    of GIL-holding numba, then a 7 ms rest (without it the simulation thread falls to a frame or two a
    second and the surfaces barely move, which would flatter the loop)."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-gil-hog", daemon=True)
        _gil_holding_numba(10)
        started = time.perf_counter()
        _gil_holding_numba(1_000_000)
        # Sized on this machine so the numba part takes about as long as the Python part.
        self._numba_n = max(10_000, int(1_000_000 * 0.01 / max(time.perf_counter() - started, 1e-6)))
        self.rounds = 0

    def _run(self) -> None:
        while not self._stop.is_set():
            end = time.perf_counter() + 0.01
            total = 0
            while time.perf_counter() < end:
                for i in range(2000):
                    total += i * i
            _gil_holding_numba(self._numba_n)
            self.rounds += 1
            self._stop.wait(0.007)

    def start(self) -> _GilHog:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def _clients_process(url: str, count: int, ready, stop, out) -> None:
    from server.wire import WireClient

    try:
        clients = [WireClient(url, mirror=(i == 0)).start(timeout_s=60.0) for i in range(count)]
        ready.set()
        stop.wait(600.0)
        frames = [c.stats.snapshot().frames for c in clients]
        for c in clients:
            c.close()
        out.put(("frames", frames))
    except BaseException as error:  # noqa: BLE001 - reported to the parent
        out.put(("error", f"{type(error).__name__}: {error}"))
        ready.set()


# --- the stylus --------------------------------------------------------------------------------------


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    face_normals = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    normals = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    return normals / np.linalg.norm(normals, axis=1)[:, None]


def _touch_point(surfaces, organ_id: str = "lung_R", clearance_m: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """The flattest spot of ``organ_id`` with nothing else within ``clearance_m`` along its outward
    normal: the stylus reaches the lung without touching another organ first, and its sliding circle
    stays on the lung instead of running off a curved edge. (point, normal)."""
    from server.haptics.grid import first_hit

    a = surfaces.arrays
    vertices = surfaces.positions(organ_id)
    span = surfaces._slices[organ_id]
    faces = a["faces"][surfaces.organ_faces(organ_id)] - span.start
    normals = _vertex_normals(vertices, faces)
    buffer = surfaces.active_buffer
    reach = 1.5 * (SLIDE_RADIUS_M * 2)
    best = None
    for i in range(0, vertices.shape[0], 3):
        start = vertices[i] + 2e-4 * normals[i]
        end = vertices[i] + clearance_m * normals[i]
        _, face, _ = first_hit(tuple(start), tuple(end), a["vertices"][buffer], a["faces"], a["two_sided"],
                               surfaces.index, surfaces.slots(buffer), (-1, -1, -1), 0, 1e-7)
        if face >= 0:
            continue
        offsets = vertices - vertices[i]
        near = np.linalg.norm(offsets, axis=1) < reach
        # How far the surface around the spot departs from its tangent plane.
        bulge = float(np.abs(offsets[near] @ normals[i]).max())
        if best is None or bulge < best[0]:
            best = (bulge, i)
    if best is None:
        raise RuntimeError(f"no vertex of {organ_id} has {clearance_m * 1000:.0f} mm of free space outside it")
    i = best[1]
    return vertices[i].copy(), normals[i].copy()


def stylus_path(point: np.ndarray, normal: np.ndarray):
    """t -> tip: approach from outside, press in, then slide in circles while pressing in and out."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)

    def path(t: float) -> np.ndarray:
        if t < PRESS_S:
            depth = -APPROACH_M + (APPROACH_M + DEPTH_M) * t / PRESS_S
            return point - depth * normal
        s = t - PRESS_S
        depth = DEPTH_M + DEPTH_SWING_M * math.sin(2 * math.pi * s / DEPTH_PERIOD_S)
        angle = 2 * math.pi * s / SLIDE_PERIOD_S
        # The circle starts at its centre's edge and the centre is offset, so the slide begins at rest.
        slide = SLIDE_RADIUS_M * ((math.cos(angle) - 1.0) * u + math.sin(angle) * w)
        return point - depth * normal + slide

    return path


# --- one run -------------------------------------------------------------------------------------------


def run_variant(variant: str, seconds: float, thorax_factory, *, hog: bool = True, clients: int = CLIENTS) -> dict:
    from server.app import create_app
    from server.haptics import HapticLoop, ScriptedStylus, SurfaceSet, positions_from_frame

    thorax = thorax_factory()
    app = create_app(thorax, host="127.0.0.1", port=0)
    sim = app.sim
    surfaces = SurfaceSet(thorax.organs, shared=(variant == "process"))
    organs = thorax.organs
    rigid_ids = sim.rigid_ids
    update_ms: list[float] = []

    def on_frame(frame) -> None:
        started = time.perf_counter()
        surfaces.update(positions_from_frame(frame, organs, rigid_ids))
        update_ms.append(1000.0 * (time.perf_counter() - started))

    context = multiprocessing.get_context("spawn")
    ready, stop, out = context.Event(), context.Event(), context.Queue()
    process = context.Process(target=_clients_process, args=(f"ws://127.0.0.1:{app.port}", clients, ready, stop, out),
                              daemon=True)
    loop = None
    gil_hog = None
    try:
        sim.add_listener(on_frame)
        process.start()
        if not ready.wait(180.0):
            raise TimeoutError("the websocket clients did not connect")
        point, normal = _touch_point(surfaces)
        loop = HapticLoop(surfaces, mode=variant).start()
        stylus = ScriptedStylus(stylus_path(point, normal))
        loop.attach(0, stylus)
        if hog:
            gil_hog = _GilHog().start()
        time.sleep(WARMUP_S)
        sim_before = sim.stats().steps
        ticks_before = loop.slot_ticks(0)
        updates_before = (surfaces.updates, surfaces.rebuilds, surfaces.skipped)
        since = loop.snapshot()
        started = time.perf_counter()
        time.sleep(seconds)
        elapsed = time.perf_counter() - started
        stats = loop.stats(since)
        ticks_after = loop.slot_ticks(0)
        sim_steps = sim.stats().steps - sim_before
        updates = tuple(b - a for a, b in zip(updates_before, (surfaces.updates, surfaces.rebuilds, surfaces.skipped)))
        last = loop.contact(0)
    finally:
        if gil_hog is not None:
            gil_hog.stop()
        if loop is not None:
            loop.stop()
        stop.set()
        frames = None
        try:
            kind, payload = out.get(timeout=30.0)
            if kind == "error":
                raise RuntimeError(f"client process failed: {payload}")
            frames = payload
        except queue.Empty:
            pass
        process.join(timeout=10.0)
        if process.is_alive():
            process.terminate()
        app.stop()
        surfaces.close()
    engaged = ticks_after[0] - ticks_before[0]
    touching = ticks_after[1] - ticks_before[1]
    rate_error = abs(stats.rate_hz - TARGETS["rate_hz"]) / TARGETS["rate_hz"]
    return {
        "variant": variant,
        "seconds": elapsed,
        "gil_hog": hog,
        "clients": clients,
        "client_frames_s_min": (min(frames) / (elapsed + WARMUP_S)) if frames else None,
        "loop": stats.as_dict(),
        "contact_fraction": touching / engaged if engaged else 0.0,
        "last_contact": {"organ": last.organ_id, "depth_mm": 1000 * last.depth,
                         "force_n": float(np.linalg.norm(last.force))},
        "sim_hz": sim_steps / elapsed,
        "surface_updates_s": updates[0] / elapsed,
        "surface_rebuilds_s": updates[1] / elapsed,
        "surface_updates_skipped": updates[2],
        "surface_update_ms_median": float(np.median(update_ms)) if update_ms else None,
        "touch_point": point.tolist(),
        "passes": {
            "rate": rate_error <= TARGETS["rate_tolerance"],
            "period_p99": stats.period_p99_ms <= TARGETS["period_p99_ms"],
            "kernel": stats.kernel_p99_us <= TARGETS["kernel_us"],
        },
    }


def _fmt(value, spec: str) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def print_table(results: dict) -> None:
    print(f"\nHaptics benchmark: {results['thorax']}, {CLIENTS} websocket clients, stylus on the lung, "
          f"{'GIL hog on' if results['gil_hog'] else 'no GIL hog'}, {results['seconds']:g} s per variant")
    print(f"{'variant':>8} {'rate Hz':>8} {'median ms':>9} {'p99 ms':>7} {'worst ms':>8} "
          f"{'kernel med us':>13} {'kernel p99 us':>13} {'contact %':>9} {'sim Hz':>6} {'targets':>8}")
    for case in results["variants"]:
        s = case["loop"]
        ok = "met" if all(case["passes"].values()) else "MISSED"
        print(f"{case['variant']:>8} {_fmt(s['rate_hz'], '>8.1f')} {_fmt(s['period_median_ms'], '>9.3f')} "
              f"{_fmt(s['period_p99_ms'], '>7.3f')} {_fmt(s['period_worst_ms'], '>8.2f')} "
              f"{_fmt(s['kernel_median_us'], '>13.1f')} {_fmt(s['kernel_p99_us'], '>13.1f')} "
              f"{100 * case['contact_fraction']:>9.1f} {case['sim_hz']:>6.1f} {ok:>8}")
    print(f"\nTargets: {TARGETS['rate_hz']:.0f} Hz within {100 * TARGETS['rate_tolerance']:.1f} %, p99 period <= "
          f"{TARGETS['period_p99_ms']} ms, force kernel (p99) <= {TARGETS['kernel_us']:.0f} us.")
    if results.get("better"):
        print(f"Held 1 kHz better: {results['better']} (the loop's default mode is {results['default_mode']!r}).")


def _score(case: dict) -> tuple:
    s = case["loop"]
    return (sum(case["passes"].values()), -abs(s["rate_hz"] - 1000.0), -s["period_p99_ms"], -s["period_worst_ms"])


def main(quick: bool = False, seconds: float | None = None, hog: bool = True, **_ignored) -> dict:
    from anatomy import build_thorax
    from server.haptics.loop import DEFAULT_MODE

    duration = seconds if seconds is not None else (QUICK_SECONDS if quick else DEFAULT_SECONDS)
    if not duration > 0:
        raise ValueError(f"--seconds must be > 0, got {duration}")
    results = {"environment": environment(), "thorax": "anatomy.build_thorax", "seconds": duration,
               "gil_hog": hog, "targets": TARGETS, "variants": [], "default_mode": DEFAULT_MODE}
    for variant in VARIANTS:
        _progress(f"haptics: loop in a {variant}, {CLIENTS} clients, for {duration:g} s")
        case = run_variant(variant, duration, build_thorax, hog=hog)
        results["variants"].append(case)
        s = case["loop"]
        _progress(f"  {s['rate_hz']:.1f} Hz, p99 {s['period_p99_ms']:.3f} ms, worst {s['period_worst_ms']:.2f} ms, "
                  f"kernel p99 {s['kernel_p99_us']:.1f} us, contact {100 * case['contact_fraction']:.0f} %")
    results["better"] = max(results["variants"], key=_score)["variant"]
    print_table(results)
    return results

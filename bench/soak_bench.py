"""Soak benchmark: a classroom lecture, held for minutes, with every load issue 7 names at once.

What runs, as ``ribcage serve`` runs it: the real thorax (``anatomy.build_thorax``) breathing in its own
process (``SimProcess``), the viewer (``RibcageApp(simulation=..., lessons=LessonSetup())``, the stylus on)
on 127.0.0.1 with a presenter key, and

* a presenter's stylus scripted in a loop (``bench.soak_stylus``): press the right lung, slide in
  circles, lift, through the app's ``StylusDesk``, so the 1 kHz loop feels it and the dents reach the
  simulation;
* 30 raw websocket clients in a second process (``bench.soak_clients``): the presenter, 23 followers,
  5 slow readers and 1 that never reads.

Phases: the presenter and the followers connect; ``WARMUP_S`` of warm-up; a **baseline** (before the slow
clients join) measures the presenter's stream; the 5 slow clients and the never-reading one join; after
``SETTLE_S`` the **soak** runs for ``minutes``, reported per ``WINDOW_S`` window:

* the simulation rate (steps per second over the window; the 5 s ``achieved_hz`` is sampled every
  second and its lowest value kept);
* the haptic loop's p99 period over the window (``desk.loop.stats(since=...)``);
* resident memory (VmRSS) of the server process and of the simulation's child;
* messages and bytes per client, by kind of client, and the server's sessions;
* the share of simulation frames that carried the stylus's dent;
* slow and never-reading connections the server's keepalive closed (they dial again, as viser's page
  does: the server's policy, reported but not counted as a failure);
* exceptions: log records at ERROR and above in either process, uncaught thread exceptions, clients that
  failed (a frame they could not decode) or that the server closed while they kept up, and the
  simulation's own last error.

Targets (``TARGETS``): the simulation within 5 % of 60 Hz in every window; haptic p99 <= 1.5 ms in every
window; memory growth (server + child, end of the soak minus its start) <= 50 MB; zero exceptions; and the
presenter's stream unaffected by the slow clients: the vertex updates it receives per simulation step
during the soak are at least 95 % of the same measurement in the baseline, taken on the same server with
the same stylus and the other 23 clients just before the slow ones joined. Per simulation step, because
the presenter can only be sent the frames there are: on a shared machine the simulation's own rate moves
with the load, and an absolute rate would judge the machine, not the slow clients. The absolute rate is
reported beside it, with ``ribcage bench stream``'s target (30 vertex updates/s).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import queue
import sys
import time

from . import environment
from .soak_clients import NEVER_READS_LIFETIME_S, SLOW_READ_DELAY_S, SLOW_RECEIVE_BUFFER, client_process
from .soak_logs import LogTally, build_counted_thorax, child_tally
from .soak_stylus import ORGAN, ScriptedPresenterStylus

__all__ = ["TARGETS", "main", "run_soak"]

DEFAULT_MINUTES = 10.0
QUICK_MINUTES = 1.0
WINDOW_S = 10.0
WARMUP_S = 10.0
SETTLE_S = 15.0
PRESENTER_KEY = "soak-presenter-key"
CLIENTS = {"followers": 23, "slow": 5, "never_reads": 1}  # and the presenter: 30
TARGETS = {
    "sim_hz": 60.0,
    "sim_tolerance": 0.05,
    "haptic_p99_ms": 1.5,
    "memory_growth_mb": 50.0,
    "exceptions": 0,
    "presenter_share_of_baseline": 0.95,
    "presenter_updates_s": 30.0,
}
_REPLY_TIMEOUT_S = 60.0


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def rss_mb(pid: int | None) -> float | None:
    """Resident memory of process ``pid`` in MB (VmRSS), or None if it is gone."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int | None) -> float | None:
    """CPU seconds (user + system) process ``pid`` has used, or None if it is gone."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/stat") as stat:
            fields = stat.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def baseline_seconds(minutes: float) -> float:
    """A sixth of the soak, between 20 s and a minute: long enough to average the presenter's rate."""
    return min(60.0, max(20.0, 10.0 * minutes))


class _Classroom:
    """The client process and its request/reply queues."""

    def __init__(self, url: str) -> None:
        context = multiprocessing.get_context("spawn")
        self.requests, self.replies = context.Queue(), context.Queue()
        self.process = context.Process(
            target=client_process, name="soak-clients", daemon=True,
            args=(url, PRESENTER_KEY, CLIENTS["followers"], CLIENTS["slow"], CLIENTS["never_reads"],
                  self.requests, self.replies))

    def start(self) -> _Classroom:
        self.process.start()
        self._expect("ready", 300.0)
        return self

    def _expect(self, kind: str, timeout_s: float = _REPLY_TIMEOUT_S) -> tuple:
        try:
            reply = self.replies.get(timeout=timeout_s)
        except queue.Empty:
            raise TimeoutError(f"the client process did not answer within {timeout_s:g} s (waiting for "
                               f"{kind!r})") from None
        if reply[0] == "error":
            raise RuntimeError(f"the client process failed: {reply[1]}")
        if reply[0] != kind:
            raise RuntimeError(f"the client process answered {reply[0]!r}, expected {kind!r}")
        return reply

    def join_slow(self) -> None:
        self.requests.put("join_slow")
        self._expect("ready", 300.0)

    def sample(self) -> tuple[float, list[dict], list[str], list[str]]:
        self.requests.put("sample")
        _, t, rows, errors, drops = self._expect("sample")
        return t, rows, errors, drops

    def stop(self) -> tuple[list[str], list[str]]:
        """Close every client: (errors, drops) seen up to then."""
        errors: list[str] = []
        drops: list[str] = []
        if self.process.is_alive():
            self.requests.put("stop")
            try:
                _, errors, drops = self._expect("stopped")
            except (TimeoutError, RuntimeError) as error:
                errors = [str(error)]
        self.process.join(timeout=15.0)
        if self.process.is_alive():
            self.process.terminate()
        return errors, drops


class _DentCounter:
    """Frame listener: how many simulation frames carried the stylus's dent on the lung."""

    def __init__(self) -> None:
        self.frames = 0
        self.dented = 0
        self.faulted = 0

    def __call__(self, frame) -> None:
        self.frames += 1
        self.dented += ORGAN in frame.undented
        self.faulted += bool(frame.readouts.get("faults"))

    def counts(self) -> tuple[int, int, int]:
        return self.frames, self.dented, self.faulted


class _Sample:
    """Everything read at one window boundary."""

    def __init__(self, app, stylus, classroom, dents, sim_pid) -> None:
        self.t = time.perf_counter()
        self.steps = app.sim.stats().steps
        self.loop = app.stylus.desk.loop.snapshot()
        self.rss_server = rss_mb(os.getpid())
        self.rss_sim = rss_mb(sim_pid)
        self.client_t, self.clients, self.client_errors, self.client_drops = classroom.sample()
        self.dents = dents.counts()
        self.contact = stylus.contact()
        self.sessions = len(app.sessions)
        self.step_ms = app.sim.stats().step_ms_mean
        self.cpu = {"server": cpu_s(os.getpid()), "simulation": cpu_s(sim_pid),
                    "clients": cpu_s(classroom.process.pid)}


def _per_role(before: list[dict], after: list[dict], seconds: float) -> dict:
    """Per kind of client: count, and per client the mean, min and max of messages, bytes and updates per
    second over the window (clients that joined during it are measured from zero)."""
    out: dict = {}
    for index, row in enumerate(after):
        start = before[index] if index < len(before) else {key: 0 for key in row}
        rates = {
            "messages_s": (row["messages"] - start["messages"]) / seconds,
            "kb_s": (row["bytes"] - start["bytes"]) / 1000.0 / seconds,
            "frames_s": (row["frames"] - start["frames"]) / seconds,
            "vertex_updates_s": (row["vertex_frames"] - start["vertex_frames"]) / seconds,
            "deformation_updates_s": (row["deformation_frames"] - start["deformation_frames"]) / seconds,
        }
        out.setdefault(row["role"], []).append(rates)
    summary = {}
    for role, rows in out.items():
        summary[role] = {"clients": len(rows)}
        for key in rows[0]:
            values = [r[key] for r in rows]
            summary[role][key] = {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}
    return summary


def _window(a: _Sample, b: _Sample, lowest_achieved_hz: float, app) -> dict:
    seconds = b.t - a.t
    client_seconds = b.client_t - a.client_t
    loop = app.stylus.desk.loop.stats(since=a.loop)
    frames, dented, faulted = (y - x for x, y in zip(a.dents, b.dents))
    engaged, touching = (y - x for x, y in zip(a.contact, b.contact))
    return {
        "end_s": None,  # set by the caller, relative to the soak's start
        "seconds": seconds,
        "sim_hz": (b.steps - a.steps) / seconds,
        "sim_achieved_hz_lowest": lowest_achieved_hz,
        "haptic": loop.as_dict(),
        "rss_server_mb": b.rss_server,
        "rss_sim_mb": b.rss_sim,
        "clients": _per_role(a.clients, b.clients, client_seconds),
        "dented_frame_share": dented / frames if frames else 0.0,
        "faulted_frames": faulted,
        "stylus_contact_share": touching / engaged if engaged else 0.0,
        "sim_step_ms_mean": b.step_ms,
        "cpu_percent": {name: None if b.cpu[name] is None or a.cpu[name] is None
                        else 100.0 * (b.cpu[name] - a.cpu[name]) / seconds for name in b.cpu},
        "server_sessions": b.sessions,
        "dropped_by_server": len(b.client_drops) - len(a.client_drops),
    }


def _lowest_achieved(app, until: float, lowest: float) -> float:
    """Sleep until ``until``, sampling the simulation's rolling rate once a second; the lowest seen."""
    while True:
        now = time.perf_counter()
        if now >= until:
            return lowest
        time.sleep(min(1.0, until - now))
        lowest = min(lowest, app.sim.stats().achieved_hz)


def run_soak(minutes: float) -> dict:
    from server.app import RibcageApp
    from server.lesson_runtime import LessonSetup
    from server.sim_process import SimProcess

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    tally = LogTally().install()
    soak_s = 60.0 * minutes
    baseline_s = baseline_seconds(minutes)
    _progress("soak: building the thorax in its own process")
    simulation = SimProcess(build_counted_thorax, {}).prepare()
    sim_pid = simulation._process.pid
    app = classroom = stylus = None
    try:
        app = RibcageApp(simulation=simulation, host="127.0.0.1", port=0, presenter_key=PRESENTER_KEY,
                         lessons=LessonSetup()).start()
        dents = _DentCounter()
        app.sim.add_listener(dents)
        _progress(f"soak: connecting the presenter and {CLIENTS['followers']} followers")
        classroom = _Classroom(f"ws://127.0.0.1:{app.port}").start()
        stylus = ScriptedPresenterStylus(app.stylus.desk).start()
        _progress(f"soak: warm-up {WARMUP_S:g} s, then a {baseline_s:g} s baseline before the slow clients join")
        time.sleep(WARMUP_S)
        first = _Sample(app, stylus, classroom, dents, sim_pid)
        lowest = _lowest_achieved(app, first.t + baseline_s, float("inf"))
        baseline = _window(first, _Sample(app, stylus, classroom, dents, sim_pid), lowest, app)
        _progress(f"soak: {CLIENTS['slow']} slow clients and {CLIENTS['never_reads']} that never reads join")
        classroom.join_slow()
        time.sleep(SETTLE_S)
        start = previous = _Sample(app, stylus, classroom, dents, sim_pid)
        windows = []
        _progress(f"soak: {minutes:g} min with 30 clients, a row every {WINDOW_S:g} s")
        while previous.t - start.t < soak_s - 1e-6:
            until = min(previous.t + WINDOW_S, start.t + soak_s)
            lowest = _lowest_achieved(app, until, float("inf"))
            sample = _Sample(app, stylus, classroom, dents, sim_pid)
            window = _window(previous, sample, lowest, app)
            window["end_s"] = sample.t - start.t
            windows.append(window)
            _progress("  " + _row_text(window))
            previous = sample
        end = previous
        stylus_counts = {"strokes": stylus.strokes, "slides": stylus.slides, "missed_picks": stylus.missed}
        client_totals = _per_role(start.clients, end.clients, end.client_t - start.client_t)
        per_client = [
            {"index": i, "role": row["role"], "messages": row["messages"] - start_row["messages"],
             "bytes": row["bytes"] - start_row["bytes"], "frames": row["frames"] - start_row["frames"],
             "vertex_frames": row["vertex_frames"] - start_row["vertex_frames"],
             "dropped_by_server": row["drops"] - start_row["drops"],
             "replaced_by_the_client": row["replaced"] - start_row["replaced"]}
            for i, (row, start_row) in enumerate(zip(end.clients, start.clients))
        ]
        child = app.sim.apply(child_tally)
        sim_error = app.sim.stats().last_error
    finally:
        if stylus is not None:
            stylus.stop()
        closing_errors, drops = classroom.stop() if classroom is not None else ([], [])
        if app is not None:
            app.stop()
        else:
            simulation.stop()
        tally.uninstall()
    server = tally.summary()
    memory = {
        "start_mb": {"server": start.rss_server, "simulation": start.rss_sim},
        "end_mb": {"server": end.rss_server, "simulation": end.rss_sim},
        "growth_mb": (end.rss_server + end.rss_sim) - (start.rss_server + start.rss_sim),
    }
    exceptions = {
        "server_log_errors": server["errors"],
        "server_thread_exceptions": server["thread_exceptions"],
        "simulation_log_errors": child.get("errors", 0),
        "simulation_thread_exceptions": child.get("thread_exceptions", 0),
        "simulation_last_error": sim_error,
        # Read as the clients were being closed, so a failure in the last moments counts too.
        "client_errors": closing_errors,
    }
    exceptions["total"] = (server["errors"] + server["thread_exceptions"] + child.get("errors", 0)
                           + child.get("thread_exceptions", 0) + (sim_error is not None) + len(closing_errors))
    return {
        "environment": environment(),
        "thorax": "anatomy.build_thorax (in a SimProcess, as ribcage serve runs it)",
        "minutes": minutes,
        "window_s": WINDOW_S,
        "clients": {"presenter": 1, **CLIENTS, "slow_read_delay_s": SLOW_READ_DELAY_S,
                    "slow_receive_buffer_bytes": SLOW_RECEIVE_BUFFER,
                    "never_reads_replaced_every_s": NEVER_READS_LIFETIME_S},
        "baseline": {**baseline, "end_s": baseline["seconds"]},
        "windows": windows,
        "client_totals": client_totals,
        "per_client": per_client,
        "stylus": stylus_counts,
        "memory": memory,
        "exceptions": exceptions,
        # Slow and never-reading clients closed by the server's keepalive (they dial again): its policy.
        "dropped_by_server": drops,
        "logs": {"server": server, "simulation": child},
        "targets": TARGETS,
        "summary": summarise(baseline, windows, memory, exceptions),
    }


def _presenter_updates(window: dict) -> float:
    return window["clients"]["presenter"]["vertex_updates_s"]["mean"]


def _presenter_share(windows: list[dict]) -> float:
    """Vertex updates the presenter received per simulation step, over ``windows``: what the server
    delivered of what there was to deliver, whatever the machine let the simulation do."""
    updates = sum(_presenter_updates(w) * w["seconds"] for w in windows)
    steps = sum(w["sim_hz"] * w["seconds"] for w in windows)
    return updates / steps if steps else 0.0


def summarise(baseline: dict, windows: list[dict], memory: dict, exceptions: dict) -> dict:
    """Each target: the measured value and whether it was met."""
    target_hz = TARGETS["sim_hz"]
    low, high = target_hz * (1 - TARGETS["sim_tolerance"]), target_hz * (1 + TARGETS["sim_tolerance"])
    sim_rates = [w["sim_hz"] for w in windows]
    p99 = [w["haptic"]["period_p99_ms"] for w in windows]
    presenter = sum(_presenter_updates(w) * w["seconds"] for w in windows) / sum(w["seconds"] for w in windows)
    share, reference = _presenter_share(windows), _presenter_share([baseline])
    checks = {
        "sim_rate": {"lowest_hz": min(sim_rates), "highest_hz": max(sim_rates),
                     "met": all(low <= rate <= high for rate in sim_rates)},
        "haptic_p99": {"worst_ms": max(p99), "met": max(p99) <= TARGETS["haptic_p99_ms"]},
        "memory_growth": {"mb": memory["growth_mb"], "met": memory["growth_mb"] <= TARGETS["memory_growth_mb"]},
        "exceptions": {"count": exceptions["total"], "met": exceptions["total"] == TARGETS["exceptions"]},
        "presenter_stream": {
            "soak_updates_per_step": share,
            "baseline_updates_per_step": reference,
            "soak_vs_baseline": share / reference if reference else None,
            "soak_updates_s": presenter,
            "baseline_updates_s": _presenter_updates(baseline),
            "absolute_target_updates_s": TARGETS["presenter_updates_s"],
            "met": bool(reference) and share >= TARGETS["presenter_share_of_baseline"] * reference,
        },
    }
    checks["all_met"] = all(check["met"] for check in checks.values())
    # Not a target of its own: a contained numerical failure (anatomy.containment) is logged as a warning
    # and the organ recovers; a soak should show none, and says so if it did.
    checks["organ_fault_frames"] = sum(w["faulted_frames"] for w in windows)
    return checks


def _fmt(value, spec: str) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _row_text(w: dict) -> str:
    c, cpu = w["clients"], w["cpu_percent"]
    follower, slow = c.get("follower"), c.get("slow")
    return (
        f"{_fmt(w['end_s'], '>6.0f')} {w['sim_hz']:>6.1f} {_fmt(w['sim_achieved_hz_lowest'], '>6.1f')} "
        f"{_fmt(w['haptic']['period_p99_ms'], '>7.3f')} {_fmt(w['rss_server_mb'], '>7.0f')} "
        f"{_fmt(w['rss_sim_mb'], '>6.0f')} {_presenter_updates(w):>8.1f} {_presenter_share([w]):>8.2f} "
        f"{_fmt(follower and follower['deformation_updates_s']['mean'], '>8.1f')} "
        f"{_fmt(follower and follower['kb_s']['mean'], '>7.0f')} "
        f"{_fmt(slow and slow['frames_s']['mean'], '>7.1f')} {_fmt(slow and slow['kb_s']['mean'], '>7.0f')} "
        f"{100 * w['dented_frame_share']:>6.0f} {100 * w['stylus_contact_share']:>7.0f} {w['server_sessions']:>5} "
        f"{w['dropped_by_server']:>5} {_fmt(w['sim_step_ms_mean'], '>6.1f')} {_fmt(cpu['server'], '>4.0f')}/"
        f"{_fmt(cpu['simulation'], '.0f')}/{_fmt(cpu['clients'], '.0f')}"
    )


_HEADER = (
    f"{'t s':>6} {'sim Hz':>6} {'low Hz':>6} {'hap p99':>7} {'srv MB':>7} {'sim MB':>6} {'pres u/s':>8} "
    f"{'pres/step':>8} {'foll u/s':>8} {'foll KB/s':>7} {'slow f/s':>7} {'slow KB/s':>7} "
    f"{'dent %':>6} {'touch %':>7} {'conns':>5} {'drops':>5} {'step ms':>6} CPU % srv/sim/clients"
)


def _spread(stats: dict, spec: str) -> str:
    return f"{stats['mean']:{spec}} [{stats['min']:{spec}}-{stats['max']:{spec}}]"


def print_table(results: dict) -> None:
    clients = results["clients"]
    print(f"\nSoak benchmark: {results['thorax']}; {results['minutes']:g} min; 1 presenter, "
          f"{clients['followers']} followers, {clients['slow']} slow (a {clients['slow_read_delay_s']:g} s "
          f"pause per frame, a {clients['slow_receive_buffer_bytes'] // 1024} KiB receive buffer), "
          f"{clients['never_reads']} never reading (a new one every {clients['never_reads_replaced_every_s']:g} s); "
          f"stylus pressing {ORGAN} in a loop")
    print("(low Hz: the lowest 5 s simulation rate; pres/step: presenter vertex updates per simulation step; "
          "slow f/s: frames each slow client read; dent %: simulation frames carrying the stylus's dent; "
          "touch %: haptic ticks in contact; conns: server sessions; drops: connections the server's keepalive "
          "closed; CPU %: of one core, per process, the clients' process being the measurement's own)")
    print(_HEADER)
    print("baseline (before the slow clients joined):")
    print(_row_text(results["baseline"]))
    print("soak:")
    for window in results["windows"]:
        print(_row_text(window))
    print("\nPer client over the soak (mean [min-max]):")
    print(f"{'kind':>12} {'clients':>7} {'messages/s':>22} {'KB/s':>20} {'frames/s':>20}")
    for role, row in results["client_totals"].items():
        print(f"{role:>12} {row['clients']:>7} {_spread(row['messages_s'], '.1f'):>22} "
              f"{_spread(row['kb_s'], '.0f'):>20} {_spread(row['frames_s'], '.1f'):>20}")
    s = results["summary"]
    m, e = results["memory"], results["exceptions"]
    p = s["presenter_stream"]
    met = {True: "met", False: "MISSED"}
    print("\nTargets:")
    print(f"  simulation within 5 % of {TARGETS['sim_hz']:g} Hz in every window: "
          f"{s['sim_rate']['lowest_hz']:.1f}-{s['sim_rate']['highest_hz']:.1f} Hz  {met[s['sim_rate']['met']]}")
    print(f"  haptic p99 period <= {TARGETS['haptic_p99_ms']} ms in every window: worst "
          f"{_fmt(s['haptic_p99']['worst_ms'], '.3f')} ms  {met[s['haptic_p99']['met']]}")
    print(f"  memory growth <= {TARGETS['memory_growth_mb']:g} MB: server {m['start_mb']['server']:.0f} -> "
          f"{m['end_mb']['server']:.0f} MB, simulation {m['start_mb']['simulation']:.0f} -> "
          f"{m['end_mb']['simulation']:.0f} MB, growth {m['growth_mb']:+.1f} MB  {met[s['memory_growth']['met']]}")
    print(f"  zero exceptions: {e['total']} (server log {e['server_log_errors']}, server threads "
          f"{e['server_thread_exceptions']}, simulation log {e['simulation_log_errors']}, simulation threads "
          f"{e['simulation_thread_exceptions']}, clients {len(e['client_errors'])}, simulation error "
          f"{e['simulation_last_error'] or 'none'})  {met[s['exceptions']['met']]}")
    ratio = p["soak_vs_baseline"]
    print(f"  presenter unaffected by the slow clients (its vertex updates per simulation step >= "
          f"{100 * TARGETS['presenter_share_of_baseline']:.0f} % of the baseline's): {p['soak_updates_per_step']:.2f} "
          f"vs {p['baseline_updates_per_step']:.2f} ({_fmt(ratio and 100 * ratio, '.0f')} %)  {met[p['met']]}")
    print(f"    (absolute: {p['soak_updates_s']:.1f} vertex updates/s, baseline {p['baseline_updates_s']:.1f}; "
          f"the stream benchmark's target is >= {p['absolute_target_updates_s']:g})")
    print(f"  (simulation frames with an organ held after a numerical failure: {s['organ_fault_frames']})")
    for message in results["logs"]["server"]["messages"] + results["logs"]["simulation"].get("messages", []):
        print(f"  logged: {message}")
    for error in e["client_errors"]:
        print(f"  client: {error}")
    drops = results["dropped_by_server"]
    if drops:
        print(f"  {len(drops)} slow or never-reading connection(s) closed by the server's keepalive and dialled "
              f"again (its policy, not counted as exceptions); first: {drops[0]}")


def main(quick: bool = False, minutes: float | None = None, **_ignored) -> dict:
    duration = minutes if minutes is not None else (QUICK_MINUTES if quick else DEFAULT_MINUTES)
    if not duration > 0:
        raise ValueError(f"--minutes must be > 0, got {duration}")
    results = run_soak(float(duration))
    print_table(results)
    return results

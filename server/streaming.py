"""The UI thread: the one thread that writes to viser handles, at each stream's own rate.

viser's handles are not locked (a handle's read-modify-write is not atomic), so every scene and
GUI write happens here: periodic tasks (the broadcast stream, each presenter's full-detail stream,
readouts, camera moves) and one-off jobs posted by GUI callbacks and connection events. A setter
only queues a message in viser's per-connection buffer, which keeps the latest value per key, so
this thread never waits for a network: a stalled browser only misses intermediate values.

Tasks that fall behind are rescheduled from now rather than run back to back (same reasoning as
the simulation loop). Each task's CPU time is measured with ``time.thread_time`` for the benchmark.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["PeriodicTask", "Scheduler"]

log = logging.getLogger(__name__)

# A failing task logs its traceback at most once per this many seconds.
_ERROR_LOG_INTERVAL_S = 30.0


@dataclass
class PeriodicTask:
    name: str
    period_s: float
    run: Callable[[], object]
    next_due: float = 0.0
    runs: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    errors: int = 0
    active: bool = True
    _last_error_log: float = field(default=-1e9, repr=False)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.period_s


class Scheduler:
    """Runs periodic tasks and posted jobs on one daemon thread."""

    def __init__(self, name: str = "ribcage-ui") -> None:
        self._name = name
        self._tasks: list[PeriodicTask] = []
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.job_errors = 0

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def on_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def every(self, name: str, rate_hz: float, run: Callable[[], object]) -> PeriodicTask:
        if not rate_hz > 0:
            raise ValueError(f"task {name!r}: rate_hz={rate_hz!r} must be > 0")
        task = PeriodicTask(name, 1.0 / rate_hz, run, next_due=time.monotonic())
        with self._lock:
            self._tasks.append(task)
        self._wake.set()
        return task

    def cancel(self, task: PeriodicTask) -> None:
        task.active = False
        with self._lock:
            if task in self._tasks:
                self._tasks.remove(task)

    def post(self, job: Callable[[], object]) -> None:
        """Run ``job()`` on the UI thread as soon as possible (before the next due task)."""
        self._jobs.put(job)
        self._wake.set()

    def call(self, job: Callable[[], object], timeout_s: float = 10.0) -> object:
        """Run ``job()`` on the UI thread and wait for its result (raises what it raised)."""
        if self.on_thread():
            return job()
        done = threading.Event()
        box: dict = {}

        def wrapper() -> None:
            try:
                box["value"] = job()
            except BaseException as error:  # noqa: BLE001 - re-raised in the caller
                box["error"] = error
            finally:
                done.set()

        self.post(wrapper)
        if not done.wait(timeout_s):
            raise TimeoutError(f"UI job did not finish within {timeout_s} s")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def tasks(self) -> list[PeriodicTask]:
        with self._lock:
            return list(self._tasks)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._drain_jobs()
            now = time.monotonic()
            with self._lock:
                due = [task for task in self._tasks if task.next_due <= now]
                upcoming = min((task.next_due for task in self._tasks), default=now + 0.1)
            if not due:
                self._wake.wait(max(0.0, min(upcoming - now, 0.1)))
                self._wake.clear()
                continue
            self._run_due(due)

    def _run_due(self, due: list[PeriodicTask]) -> None:
        # Its own frame, so the loop variable does not keep the last task (and, for a browser's
        # stream, the browser's session) alive while the thread waits for the next one.
        for task in sorted(due, key=lambda t: t.next_due):
            if self._stop.is_set():
                return
            self._drain_jobs()
            if task.active:
                self._run_task(task)

    def _drain_jobs(self) -> None:
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            try:
                job()
            except Exception:  # one bad job must not stop the UI thread
                self.job_errors += 1
                log.exception("UI job failed")

    def _run_task(self, task: PeriodicTask) -> None:
        wall, cpu = time.monotonic(), time.thread_time()
        try:
            task.run()
        except Exception:  # a failing task is logged and rescheduled, never fatal
            task.errors += 1
            if wall - task._last_error_log > _ERROR_LOG_INTERVAL_S:
                task._last_error_log = wall
                log.exception("task %s failed (%d errors so far)", task.name, task.errors)
        task.runs += 1
        task.cpu_s += time.thread_time() - cpu
        finished = time.monotonic()
        task.wall_s += finished - wall
        task.next_due += task.period_s
        if task.next_due < finished - task.period_s:
            # Behind by more than a period: skip ahead instead of bursting.
            task.next_due = finished + task.period_s

"""``ribcage serve`` as a user runs it, in a subprocess with the real thorax (a cached build takes
about 5 s; the first build on a machine compiles for a minute, hence the generous waits).

Signals must stop the server, the simulation's child process and every connection cleanly, and
the port must be free again; a busy port must be explained, not hidden behind another port.
"""

from __future__ import annotations

import ipaddress
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from server.wire import WireClient
from tests.server_support import eventually

REPO = Path(__file__).resolve().parent.parent
# Upper bounds for waiting, never expectations: a cold numba cache compiles for about a minute.
START_TIMEOUT_S = 600.0
STOP_TIMEOUT_S = 60.0

pytestmark = pytest.mark.slow


class Serve:
    """One ``ribcage serve`` process whose output is collected line by line."""

    def __init__(self, *args: str) -> None:
        self.lines: list[tuple[str, str]] = []
        self._changed = threading.Condition()
        # As from a terminal, where Ctrl+C reaches the server: a shell's background job (how CI may start
        # the tests) ignores SIGINT, an exec'd child inherits that, and Python then never raises
        # KeyboardInterrupt. A handled signal is reset to the default across exec, an ignored one is not.
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "server.cli", "serve", *args],
                cwd=REPO,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        finally:
            signal.signal(signal.SIGINT, previous)
        self._pumps = [
            threading.Thread(target=self._pump, args=(stream, name), daemon=True)
            for stream, name in ((self.process.stdout, "stdout"), (self.process.stderr, "stderr"))
        ]
        for pump in self._pumps:
            pump.start()

    def _pump(self, stream, name: str) -> None:
        for line in stream:
            with self._changed:
                self.lines.append((name, line.rstrip("\n")))
                self._changed.notify_all()

    def text(self, stream: str) -> str:
        with self._changed:
            return "\n".join(line for name, line in self.lines if name == stream)

    def wait_for(self, pattern: str, timeout_s: float = START_TIMEOUT_S) -> re.Match:
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern)
        with self._changed:
            while True:
                for _, line in self.lines:
                    match = regex.search(line)
                    if match:
                        return match
                if self.process.poll() is not None or time.monotonic() > deadline:
                    break
                self._changed.wait(0.5)
        raise AssertionError(
            f"no line matching {pattern!r}; exit status {self.process.poll()}\n"
            f"stdout:\n{self.text('stdout')}\nstderr:\n{self.text('stderr')}"
        )

    def finish(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        try:
            status = self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            raise AssertionError(f"ribcage serve did not stop within {timeout_s} s") from None
        for pump in self._pumps:
            pump.join(10.0)
        return status

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


def _children(pid: int) -> list[int]:
    children = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                children.append(int(entry.name))
    return children


def _gone(pid: int) -> bool:
    """True once ``pid`` has exited (a zombie waiting for its reaper has exited too)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


def _busy_port(host: str) -> socket.socket:
    holder = socket.socket()
    holder.bind((host, 0))
    holder.listen()
    return holder


def _bind_again(host: str, port: int) -> None:
    # SO_REUSEADDR as a restarted server sets it: connections still in TIME_WAIT do not count,
    # a listening socket left behind does.
    with socket.socket() as again:
        again.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        again.bind((host, port))
        again.listen()


def test_a_busy_port_is_named_with_the_way_out_and_no_traceback():
    with _busy_port("127.0.0.1") as holder:
        port = holder.getsockname()[1]
        serve = Serve("--port", str(port))
        status = serve.finish()
    errors = serve.text("stderr")
    assert status == 2, errors
    assert f"port {port}" in errors and "--port" in errors and "--port-fallback" in errors, errors
    assert "Traceback" not in errors
    # Refused before the thorax was built: the user does not wait a minute to learn it.
    assert "building the thorax" not in errors
    assert serve.text("stdout") == ""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds child processes through /proc")
def test_sigint_on_a_classroom_bind_prints_the_key_and_address_then_stops_cleanly():
    with _busy_port("0.0.0.0") as holder:
        busy = holder.getsockname()[1]
        serve = Serve("--host", "0.0.0.0", "--port", str(busy), "--port-fallback")
        try:
            port = int(serve.wait_for(rf"port {busy} is busy; using port (\d+)").group(1))
            key = serve.wait_for(r"^Presenter key: (\S+)").group(1)
            students = serve.wait_for(r"^Students open: (.+)$").group(1)
            serve.wait_for(r"Ribcage is running: open http://127\.0\.0\.1:(\d+)")
        except BaseException:
            serve.kill()
            raise
    try:
        assert port != busy
        for url in re.findall(r"http://\S+", students):
            assert url.endswith(f":{port}"), students
            host = url[len("http://") : url.rindex(":")].strip("[]")
            if host.startswith("<"):
                continue  # no network address on this machine; the placeholder says so
            assert not ipaddress.ip_address(host).is_loopback, students
            # The printed address is this machine's: the page is served there.
            with urllib.request.urlopen(url, timeout=30) as response:
                assert response.status == 200
        # The printed key is the one the server checks: a browser entering it presents.
        client = WireClient(f"ws://127.0.0.1:{port}").start()
        try:
            client.set_value(client.wait_gui("Presenter key", timeout_s=30.0).uuid, key)
            client.click(client.find_gui("Present").uuid)
            assert client.wait_until(lambda: client.has_gui("Pause"), 30.0), "the printed key was refused"
        finally:
            client.close()
        children = _children(serve.process.pid)
        assert children, "the simulation should run in a child process"
        serve.process.send_signal(signal.SIGINT)
        status = serve.finish()
    finally:
        serve.kill()
    errors = serve.text("stderr")
    assert status == 0, errors
    assert "Traceback" not in errors, errors
    assert eventually(lambda: all(_gone(pid) for pid in children), STOP_TIMEOUT_S), children
    _bind_again("0.0.0.0", port)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds child processes through /proc")
def test_sigterm_stops_the_server_with_browsers_connected_and_frees_the_port():
    with _busy_port("127.0.0.1") as holder:
        port = holder.getsockname()[1]
    # The port was free a moment ago; if another program grabbed it meanwhile the server says so.
    serve = Serve("--port", str(port))
    try:
        serve.wait_for(rf"Ribcage is running: open http://127\.0\.0\.1:{port} ")
        reader = WireClient(f"ws://127.0.0.1:{port}").start()
        stalled = WireClient(f"ws://127.0.0.1:{port}", stalled=True).start()
        try:
            assert reader.wait_until(lambda: reader.stats.deformation_frames > 5, 60.0)
            children = _children(serve.process.pid)
            assert children
            serve.process.send_signal(signal.SIGTERM)
            status = serve.finish()
        finally:
            reader.close()
            stalled.close()
    finally:
        serve.kill()
    errors = serve.text("stderr")
    assert status == 0, errors
    assert "Traceback" not in errors and "Ribcage stopped" in errors, errors
    assert eventually(lambda: all(_gone(pid) for pid in children), STOP_TIMEOUT_S), children
    _bind_again("127.0.0.1", port)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds child processes through /proc")
def test_sigterm_while_the_thorax_is_being_built_leaves_no_process_behind():
    serve = Serve("--port", "0")
    try:
        # The first progress line arrives as the build starts; the build then takes seconds more.
        serve.wait_for(r"building the thorax: .*\(0 %\)")
        children = _children(serve.process.pid)
        assert children
        serve.process.send_signal(signal.SIGTERM)
        status = serve.finish()
    finally:
        serve.kill()
    errors = serve.text("stderr")
    assert status == 0, errors
    assert "stopped before it was ready" in errors and "Traceback" not in errors, errors
    assert eventually(lambda: all(_gone(pid) for pid in children), STOP_TIMEOUT_S), children

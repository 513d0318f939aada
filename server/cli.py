"""The ``ribcage`` command: serve the viewer, check and export lessons, run benchmarks."""

from __future__ import annotations

import argparse
import errno
import ipaddress
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence

from .lesson_runtime import DEFAULT_MAX_STUDENTS, MAX_STUDENTS_MEASUREMENT
from .progress import DATA_DIR_ENV

BENCHMARKS = ("chainmail", "thorax", "stream", "haptics", "soak")
# --port-fallback tries this many ports above the requested one.
PORT_FALLBACK_RANGE = 100


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ribcage",
        description="A breathing human thorax for anatomy and physiology teaching, streamed to browsers.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.required = True

    serve = commands.add_parser(
        "serve",
        help="start the viewer",
        description="Simulate breathing and stream it to browsers. With the default 127.0.0.1 bind every "
        "browser on this machine presents; with any other --host only a browser that enters "
        "the presenter key (printed at start) presents, the others follow.",
    )
    serve.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default: %(default)s; 0.0.0.0 for a classroom network)",
    )
    serve.add_argument("--port", type=int, default=8080, help="port to bind (default: %(default)s)")
    serve.add_argument(
        "--port-fallback",
        action="store_true",
        help=f"if --port is busy, use the next free port above it (up to {PORT_FALLBACK_RANGE} higher) "
        "and print it, instead of stopping",
    )
    serve.add_argument(
        "--pattern",
        default="quiet",
        help="breathing pattern to start with (default: %(default)s); e.g. deep, "
        "cheyne_stokes, forced_vital_capacity",
    )
    serve.add_argument(
        "--sex", choices=("male", "female"), default="male", help="subject (default: %(default)s)"
    )
    serve.add_argument(
        "--lesson",
        metavar="NAME",
        help="start this lesson: a shipped lesson's name (tour, spirogram, ...) or a lesson file; it is "
        "checked before the thorax is built. The browser's lesson picker offers the others",
    )
    serve.add_argument(
        "--self-paced",
        action="store_true",
        help="every browser works through lessons on its own (its own step, camera, breathing and score) "
        "instead of following a presenter",
    )
    serve.add_argument(
        "--max-students",
        type=int,
        default=None,
        metavar="N",
        help=f"with --self-paced: students at once; a browser past it is told the class is full "
        f"(default: {DEFAULT_MAX_STUDENTS}; {MAX_STUDENTS_MEASUREMENT})",
    )
    serve.add_argument(
        "--data-dir",
        metavar="DIR",
        default=None,
        help=f"folder for students' saved progress (default: ${DATA_DIR_ENV}, else ~/.local/share/ribcage)",
    )
    serve.add_argument(
        "--presenter-key",
        metavar="KEY",
        help="presenter key to use instead of a random one (also asks for it on 127.0.0.1)",
    )
    serve.add_argument(
        "--require-key",
        action="store_true",
        help="ask for the presenter key even on 127.0.0.1 (use behind a reverse proxy)",
    )
    serve.add_argument(
        "--follower-rate",
        type=float,
        default=20.0,
        metavar="HZ",
        help="update rate of the shared, bandwidth-bounded follower stream (default: %(default)s)",
    )
    serve.add_argument(
        "--presenter-rate",
        type=float,
        default=60.0,
        metavar="HZ",
        help="update rate of each presenter's full-detail stream (default: %(default)s)",
    )
    serve.add_argument("--verbose", action="store_true", help="log every connection and viser's own messages")

    lesson = commands.add_parser("lesson", help="work with lesson scripts (see docs/lessons.md)")
    lesson_commands = lesson.add_subparsers(dest="lesson_command", metavar="ACTION")
    lesson_commands.required = True
    check = lesson_commands.add_parser(
        "check",
        help="validate lessons without a browser",
        description="Check lesson files (or shipped lessons by name) and print one line per problem, "
        "naming the file, the step and the key. Exit status 0 when every lesson is valid, 1 otherwise.",
    )
    check.add_argument(
        "lessons", nargs="+", metavar="FILE", help="a lesson file, a folder of them, or a shipped lesson's name"
    )

    export = commands.add_parser(
        "export",
        help="write a lesson for offline use: a folder for any static web server, and one HTML file",
        description="Record every step of a lesson from the simulation and write a folder that plays in "
        "a browser from any static web server (index.html), with no Python, websocket or network, plus "
        "one self-contained HTML file that opens straight from a disk or USB stick.",
    )
    export.add_argument("lesson", metavar="LESSON", help="a shipped lesson's name, or a lesson file")
    export.add_argument(
        "--out", required=True, metavar="DIR", help="folder to write (an earlier export there is replaced)"
    )
    export.add_argument(
        "--fps", type=float, default=None, help="recorded frames per second, 1-60 (default: 20)"
    )
    export.add_argument(
        "--max-seconds-per-step",
        type=float,
        default=None,
        metavar="S",
        help="longest recording of one step; a breath longer than this is cut (default: 60)",
    )
    export.add_argument(
        "--sex", choices=("male", "female"), default="male", help="subject (default: %(default)s)"
    )

    commands.add_parser(
        "fit-lungs",
        help="fit the built-in thorax's lung triangulation to the present motion and rewrite the shipped "
        "flips (anatomy/lung_flips.txt; a few minutes)",
    )

    bench = commands.add_parser("bench", help="run a benchmark: print a table and optionally write JSON")
    bench.add_argument("name", choices=BENCHMARKS + ("all",), help="which benchmark")
    bench.add_argument("--json", metavar="FILE", help="also write the results to FILE as JSON")
    bench.add_argument("--quick", action="store_true", help="smaller meshes and fewer repeats (a smoke run)")
    bench.add_argument(
        "--clients",
        type=int,
        action="append",
        metavar="N",
        help="stream: number of raw websocket clients (repeatable; default 1, 10 and 30)",
    )
    bench.add_argument(
        "--seconds",
        type=float,
        default=None,
        metavar="S",
        help="stream: seconds to measure each client count (default 20); haptics: seconds per loop variant "
        "(default 60)",
    )
    bench.add_argument(
        "--minutes",
        type=float,
        default=None,
        metavar="M",
        help="soak: minutes with 30 clients and the stylus (default 10; --quick: 1)",
    )
    return parser


def _progress_printer():
    state = {"last": 0.0, "message": None}

    def progress(message: str, fraction: float) -> None:
        now = time.monotonic()
        # Print each new step, and the same step at most once a second: the numba compile can be quiet
        # for long stretches and the user should see the server is alive.
        if message != state["message"] or now - state["last"] >= 1.0:
            print(f"  building the thorax: {message} ({100 * fraction:.0f} %)", file=sys.stderr, flush=True)
            state.update(last=now, message=message)

    return progress


def _lesson_setup(args: argparse.Namespace):
    """The lessons to run, checked now (before the thorax is built); None and a message if not."""
    from pathlib import Path

    from .lesson_runtime import LessonSetup
    from .lessons import LessonError, load_lesson, resolve_lesson

    if args.max_students is not None and not args.self_paced:
        return None, "--max-students needs --self-paced"
    if args.max_students is not None and args.max_students < 1:
        return None, f"--max-students {args.max_students}: at least one student"
    lesson = None
    if args.lesson is not None:
        try:
            lesson = load_lesson(resolve_lesson(args.lesson))
        except LessonError as error:
            return None, f"--lesson {args.lesson}: the lesson cannot run:\n{error}"
    data_dir = Path(args.data_dir).expanduser() if args.data_dir else None
    setup = LessonSetup(
        lesson=lesson, self_paced=args.self_paced, max_students=args.max_students, data_dir=data_dir
    )
    return setup, None


def _serve(args: argparse.Namespace) -> int:
    lessons, problem = _lesson_setup(args)
    if problem is not None:
        print(f"ribcage serve: {problem}", file=sys.stderr)
        return 2
    args.lessons = lessons
    if not 0 <= args.port <= 65535:
        print(f"ribcage serve: --port {args.port} is not a port number (0-65535)", file=sys.stderr)
        return 2
    # Checked before the build (up to a minute) so a busy port fails at once. viser itself would
    # silently move to the next port, which students given the old address would never find.
    port, problem = _choose_port(args.host, args.port, args.port_fallback)
    if problem is not None:
        print(f"ribcage serve: {problem}", file=sys.stderr)
        return 2
    if port != args.port:
        print(f"  port {args.port} is busy; using port {port} instead", file=sys.stderr, flush=True)
    # SIGTERM (systemd, docker stop, kill) takes the same clean way out as Ctrl+C.
    previous = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    _set_signal(signal.SIGTERM, _stop_on_signal)
    try:
        return _serve_on(args, port)
    except (KeyboardInterrupt, _Stopped):
        # Interrupted while building or starting; _serve_on has stopped what it had started.
        print("\nRibcage stopped before it was ready", file=sys.stderr)
        return 0
    finally:
        for number, handler in previous.items():
            _set_signal(number, handler)


class _Stopped(Exception):
    """SIGTERM arrived (Ctrl+C raises KeyboardInterrupt; both stop the same way)."""


def _set_signal(number: int, handler) -> None:
    # Python lets only the main thread install handlers; main() called from another thread (an
    # embedding program) keeps the default behaviour instead of failing.
    if threading.current_thread() is threading.main_thread():
        signal.signal(number, handler)


def _stop_on_signal(signum, frame) -> None:
    raise _Stopped(signal.Signals(signum).name)


def _stopping_notice(signum, frame) -> None:
    # A second Ctrl+C while shutting down must not abort the clean-up half way; it is bounded.
    print("still stopping (the simulation and the connections are being closed)", file=sys.stderr)


def _bind_problem(host: str, port: int) -> tuple[str, str] | None:
    """None if ``host:port`` can be listened on now, else (``"busy"`` or ``"other"``, reason)."""
    try:
        addresses = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as error:
        return "other", f"--host {host}: cannot resolve the address ({error.strerror})"
    for family, kind, proto, _, address in addresses:
        with socket.socket(family, kind, proto) as probe:
            if os.name == "posix":
                # The server sets SO_REUSEADDR as asyncio does on POSIX, so connections of a previous
                # run still in TIME_WAIT do not make the port busy; only a listening socket does.
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                probe.bind(address)
            except OSError as error:
                if error.errno == errno.EADDRINUSE:
                    return "busy", f"port {port} on {host} is already in use"
                if error.errno == errno.EACCES:
                    return "other", (
                        f"--port {port}: permission denied (ports below 1024 need root); use a port "
                        f"such as 8080 and a reverse proxy for 443 (docs/deploy.md)"
                    )
                if error.errno == errno.EADDRNOTAVAIL:
                    return "other", f"--host {host}: this machine has no such address"
                return "other", f"cannot listen on {host}:{port}: {error.strerror or error}"
    return None


def _choose_port(host: str, port: int, fallback: bool) -> tuple[int, str | None]:
    """The port to serve on, or a message saying why there is none."""
    if port == 0:
        return 0, None
    problem = _bind_problem(host, port)
    if problem is None:
        return port, None
    kind, reason = problem
    if kind != "busy":
        return port, reason
    if not fallback:
        return port, (
            f"{reason} (another Ribcage or another program is listening there). Stop it, choose "
            f"another port with --port, e.g. --port {min(port + 1, 65535)}, or add --port-fallback "
            f"to take the next free one."
        )
    for candidate in range(port + 1, min(port + PORT_FALLBACK_RANGE, 65535) + 1):
        if _bind_problem(host, candidate) is None:
            return candidate, None
    return (
        port,
        f"{reason}, and so is every port up to {min(port + PORT_FALLBACK_RANGE, 65535)}; choose one with --port",
    )


def _url_host(address: str) -> str:
    return f"[{address}]" if ":" in address else address


def _network_addresses() -> list[str]:
    """This machine's non-loopback addresses, the one with the default route first."""
    found: list[str] = []
    try:
        # Connecting a UDP socket sends nothing; it only asks the kernel which source address it
        # would use for that (private, unroutable) destination.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect(("10.255.255.255", 9))
            found.append(probe.getsockname()[0])
    except OSError:
        pass
    try:
        for *_, address in socket.getaddrinfo(socket.gethostname(), None, type=socket.SOCK_STREAM):
            found.append(address[0])
    except OSError:
        pass
    result: list[str] = []
    for address in found:
        try:
            ip = ipaddress.ip_address(address.split("%", 1)[0])
        except ValueError:
            continue
        if ip.is_loopback or ip.is_unspecified or ip.is_link_local or address in result:
            continue
        # The host name may resolve through a stale /etc/hosts entry: keep only addresses this
        # machine really has (binding to one succeeds only then).
        try:
            with socket.socket(
                socket.AF_INET6 if ip.version == 6 else socket.AF_INET, socket.SOCK_DGRAM
            ) as probe:
                probe.bind((address, 0))
        except OSError:
            continue
        result.append(address)
    return result


def student_urls(host: str, port: int) -> list[str]:
    """Addresses students on the network can open (empty for a loopback bind)."""
    from .lecture import is_loopback

    if is_loopback(host):
        return []
    addresses = _network_addresses() if host in ("0.0.0.0", "::", "") else [host]
    return [f"http://{_url_host(address)}:{port}" for address in addresses]


def _serve_on(args: argparse.Namespace, port: int) -> int:
    try:
        from anatomy import build_thorax
    except ImportError:
        print(
            "ribcage serve: this checkout has no anatomy.build_thorax (the thorax simulation), so there is "
            "nothing to show yet. It is being written; `make test` runs the viewer against a test double "
            "meanwhile.",
            file=sys.stderr,
        )
        return 2
    from anatomy.patterns import PATTERN_IDS

    from .app import RibcageApp
    from .sim_process import SimProcess

    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(name)s: %(message)s"
    )
    print(
        f"Ribcage: building the thorax ({args.sex}); the first start compiles the simulation and can take "
        f"up to a minute.",
        file=sys.stderr,
        flush=True,
    )
    started = time.monotonic()
    # The simulation runs in its own process, so the streams to the browsers cannot slow it.
    simulation = SimProcess(build_thorax, {"sex": args.sex}, progress=_progress_printer())
    try:
        simulation.prepare()
    except (RuntimeError, TimeoutError) as error:
        print(f"ribcage serve: {error}", file=sys.stderr)
        return 1
    except BaseException:
        simulation.stop()
        raise
    print(
        f"  thorax ready in {time.monotonic() - started:.1f} s; starting the viewer",
        file=sys.stderr,
        flush=True,
    )
    try:
        app = RibcageApp(
            simulation=simulation,
            host=args.host,
            port=port,
            pattern=args.pattern,
            presenter_key=args.presenter_key,
            require_key=args.require_key,
            rates={"follower": args.follower_rate, "presenter": args.presenter_rate},
            verbose=args.verbose,
            lessons=args.lessons,
        )
    except ValueError as error:
        simulation.stop()
        known = ", ".join(PATTERN_IDS)
        print(f"ribcage serve: {error}\n(breathing patterns: {known})", file=sys.stderr)
        return 2
    except BaseException:
        simulation.stop()
        raise
    try:
        app.start()
    except BaseException:
        simulation.stop()
        raise
    try:
        return _announce_and_wait(app, args, port)
    except (KeyboardInterrupt, _Stopped):
        print("\nstopping", file=sys.stderr, flush=True)
        return 0
    finally:
        _set_signal(signal.SIGINT, _stopping_notice)
        _set_signal(signal.SIGTERM, _stopping_notice)
        app.stop()
        print("Ribcage stopped", file=sys.stderr, flush=True)


def _announce_and_wait(app, args: argparse.Namespace, port: int) -> int:
    if port != 0 and app.port != port:
        # Someone took the port during the build and viser moved on by itself.
        if not args.port_fallback:
            print(
                f"ribcage serve: port {port} on {args.host} was taken while the thorax was being built; "
                f"choose another port with --port, or add --port-fallback",
                file=sys.stderr,
            )
            return 2
        print(f"  port {port} became busy; using port {app.port} instead", file=sys.stderr, flush=True)
    if app.policy.key is not None:
        print(
            f"Presenter key: {app.policy.key}  (enter it in the browser's Present tab to take control)",
            flush=True,
        )
    if not app.policy.open:
        urls = student_urls(args.host, app.port)
        if urls:
            print(f"Students open: {'  or  '.join(urls)}", flush=True)
        elif args.host in ("0.0.0.0", "::"):
            print(
                f"Students open: http://<this machine's network address>:{app.port}  (no network address "
                f"found; is the network up?)",
                flush=True,
            )
    setup = args.lessons
    if setup is not None and setup.lesson is not None:
        mode = "self-paced" if setup.self_paced else "lecture mode"
        print(f"Lesson: {setup.lesson.title} ({len(setup.lesson.steps)} steps, {mode})", flush=True)
    if setup is not None and setup.self_paced:
        print(f"Self-paced: up to {app.lessons.cap} students at once", flush=True)
    print(f"Ribcage is running: open {app.url} in a browser (Ctrl+C to stop)", flush=True)
    forever = threading.Event()
    while not forever.wait(1.0):  # until Ctrl+C or SIGTERM raises
        pass
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    if args.command == "serve":
        return _serve(args)
    if args.command == "lesson":
        from .lessons import check_lessons

        return check_lessons(args.lessons)
    if args.command == "export":
        from .export import run_export

        return run_export(
            args.lesson, args.out, fps=args.fps, max_seconds_per_step=args.max_seconds_per_step, sex=args.sex
        )
    if args.command == "fit-lungs":
        from anatomy.thorax import refit_shipped_lung_flips

        print(f"wrote {refit_shipped_lung_flips(progress=_progress_printer())}")
        return 0
    if args.command == "bench":
        from bench import run_benchmark

        options = {"clients": args.clients, "seconds": args.seconds, "minutes": args.minutes}
        return run_benchmark(args.name, json_path=args.json, quick=args.quick, options=options)
    raise AssertionError(f"unhandled command {args.command!r}")


if __name__ == "__main__":
    sys.exit(main())

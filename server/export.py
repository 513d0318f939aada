"""``ribcage export``: a lesson as a folder any static web server can host, and as one HTML file.

What the folder holds (``README.txt`` in it says the same to whoever receives it):

* ``index.html``: the lesson's steps and text beside the 3-D view; plays the recordings next to
  it through viser's file-playback route, so it needs a web server (any static one);
* ``<lesson>.html``: the same page with viser's client and every recording inside it (the arrays
  the steps share stored once, ``server.export_pack``); opens from a file (a USB stick, an e-mail
  attachment), no server, no network;
* ``viewer.html``: viser's prebuilt client, copied from the installed wheel (``server.export_client``);
* ``recordings/NN-step.viser``: one scene recording per step (``server.export_record``); a step
  that shows exactly an earlier step's scene (a quiz after its explanation) shares that file;
* ``lesson.json``: the steps as data (text, breathing, view, camera pose, files), for other tools.

Everything is written into a folder beside ``--out`` under a temporary name and moved into place
at the end, so an interrupted or failed export never leaves half a lesson where a previous one was.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .export_client import offline_client_html
from .export_lesson import ExportLesson, ExportStep, from_lesson, slug
from .export_pack import pack_recordings
from .export_page import PageQuiz, PageStep, render_page
from .export_record import FPS_RANGE, LessonRecorder, StepRecording, recording_seconds

__all__ = [
    "DEFAULT_FPS",
    "DEFAULT_MAX_SECONDS",
    "EXPORT_FORMAT",
    "ExportError",
    "ExportResult",
    "export_lesson",
    "format_summary",
    "run_export",
    "single_file_name",
]

DEFAULT_FPS = 20.0
# Long enough for a whole Cheyne-Stokes cycle (60 s); Biot's and the sigh's longer periods are cut.
DEFAULT_MAX_SECONDS = 60.0
EXPORT_FORMAT = "ribcage-export"
_FORMAT_VERSION = 1

Report = Callable[[str], None]


class ExportError(ValueError):
    """A problem with what was asked for; the message names the argument."""


@dataclass(frozen=True)
class ExportResult:
    out: Path
    files: tuple[tuple[str, int], ...]
    """(path relative to ``out``, bytes), pages first."""
    single_file: str
    """The self-contained page's name (relative to ``out``)."""
    seconds: float
    steps: tuple[StepRecording, ...]

    @property
    def total_bytes(self) -> int:
        return sum(size for _, size in self.files)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def export_lesson(
    lesson: ExportLesson,
    out,
    *,
    fps: float = DEFAULT_FPS,
    max_seconds_per_step: float = DEFAULT_MAX_SECONDS,
    thorax=None,
    sex: str = "male",
    report: Report = _stderr,
) -> ExportResult:
    """Write ``lesson`` to the folder ``out`` (see the module docstring); ``thorax`` defaults to
    ``anatomy.build_thorax(sex)``. Raises :class:`ExportError` for bad arguments."""
    started = time.monotonic()
    low, high = FPS_RANGE
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and low <= fps <= high):
        raise ExportError(f"--fps {fps!r} is out of range; allowed {low:g} to {high:g}")
    if not (isinstance(max_seconds_per_step, (int, float)) and 0 < max_seconds_per_step <= 600):
        raise ExportError(
            f"--max-seconds-per-step {max_seconds_per_step!r} is out of range; allowed (0, 600]"
        )
    planned = _planned_seconds(lesson, max_seconds_per_step)
    # Absolute, so that "." or "lesson/" has a name and a parent to put the staging folder in.
    out = Path(out).expanduser().absolute()
    staging = _staging_folder(out)
    try:
        report(
            f'ribcage export: "{lesson.title}", {len(lesson.steps)} steps, {sum(planned):.0f} s of '
            f"recording at {fps:g} fps -> {out}"
        )
        if thorax is None:
            thorax = _build_thorax(sex, report)
        _check_organs(lesson, thorax.organs)
        recordings, names = _record(lesson, thorax, fps, max_seconds_per_step, planned, staging, report)
        report("  [100 %] writing the pages")
        single = single_file_name(lesson)
        files = _write_pages(lesson, recordings, names, thorax.organs, staging, fps, single)
        _move_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return ExportResult(out, files, single, time.monotonic() - started, tuple(recordings))


def single_file_name(lesson: ExportLesson) -> str:
    name = slug(lesson.name)
    # The folder's own files keep their names whatever the lesson is called.
    if name in ("index", "viewer", "lesson", "readme"):
        name = f"lesson-{name}"
    return f"{name}.html"


# --- planning and checks -----------------------------------------------------------------------


def _planned_seconds(lesson: ExportLesson, max_seconds: float) -> list[float]:
    """Each step's recording length, found before the (slow) thorax build: bad patterns fail fast."""
    from anatomy.patterns import make_pattern

    planned = []
    for number, step in enumerate(lesson.steps, start=1):
        try:
            pattern = make_pattern(step.breathing.pattern, **dict(step.breathing.params))
        except ValueError as error:
            raise ExportError(
                f'lesson {lesson.name}: step {number} ("{step.title}"): breathing: {error}'
            ) from None
        planned.append(recording_seconds(step, pattern.period_s, max_seconds)[0])
    return planned


def _check_organs(lesson: ExportLesson, organs: dict) -> None:
    """Organ ids the recording needs must exist in this thorax (a loaded lesson is checked already)."""
    for number, step in enumerate(lesson.steps, start=1):
        named = [*step.view.hidden_organs, *step.view.highlights, step.camera.look_at]
        for annotation in step.annotations:
            named += [annotation.at, annotation.arrow_to]
        unknown = sorted({n for n in named if isinstance(n, str) and n not in organs})
        if unknown:
            raise ExportError(
                f'lesson {lesson.name}: step {number} ("{step.title}"): unknown organ ids {unknown}'
            )


def _staging_folder(out: Path) -> Path:
    """A fresh folder beside ``out``; checks up front that ``out`` can be written."""
    existing = next(path for path in (out, *out.parents) if path.exists())
    if not existing.is_dir():
        where = "it" if existing == out else str(existing)
        raise ExportError(f"--out {out}: {where} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not _is_export(out):
        raise ExportError(
            f"--out {out}: the folder is not empty and holds no earlier Ribcage export; "
            f"choose a new or empty folder (an earlier export is replaced)"
        )
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        # Not tempfile.mkdtemp: its folder is private (0700), and a web server could not read it.
        staging = out.with_name(f".{out.name}.export-{os.getpid()}-{time.time_ns()}")
        staging.mkdir()
        return staging
    except OSError as error:
        raise ExportError(f"--out {out}: cannot write there ({error.strerror or error})") from None


def _is_export(folder: Path) -> bool:
    try:
        return json.loads((folder / "lesson.json").read_text(encoding="utf-8")).get("format") == EXPORT_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _move_into_place(staging: Path, out: Path) -> None:
    if not out.exists():
        staging.rename(out)
        return
    # Keep the folder itself (its owner and permissions on a web server, a shell inside it) and
    # swap what is in it: the earlier export out, the new one in.
    previous = out.with_name(f".{out.name}.previous-{os.getpid()}-{time.time_ns()}")
    previous.mkdir()
    for child in list(out.iterdir()):
        child.rename(previous / child.name)
    for child in list(staging.iterdir()):
        child.rename(out / child.name)
    staging.rmdir()
    shutil.rmtree(previous, ignore_errors=True)


# --- the slow part -----------------------------------------------------------------------------


def _build_thorax(sex: str, report: Report):
    from anatomy import build_thorax

    report(f"  building the thorax ({sex}; the geometry is cached after the first build)")
    started = time.monotonic()
    thorax = build_thorax(sex)
    report(f"  thorax ready in {time.monotonic() - started:.1f} s")
    return thorax


def _record(lesson, thorax, fps, max_seconds, planned, staging: Path, report: Report):
    """Every step's recording and the file it is in (a step that repeats an earlier one's scene
    shares its file)."""
    total = max(sum(planned), 1e-9)
    done = 0.0
    folder = staging / "recordings"
    folder.mkdir()
    recordings: list[StepRecording] = []
    names: list[str] = []
    written: dict[int, str] = {}
    with LessonRecorder(thorax, fps=fps, max_seconds=max_seconds) as recorder:
        for number, step in enumerate(lesson.steps, start=1):
            started = time.monotonic()
            recording = recorder.record(step)
            done += planned[number - 1]
            progress = f"  [{100 * done / total:3.0f} %] step {number}/{len(lesson.steps)} {step.title}: "
            if id(recording) in written:
                report(progress + f"the same scene as {written[id(recording)]}")
            else:
                name = _recording_name(number, step)
                (folder / name).write_bytes(recording.data)
                written[id(recording)] = name
                how = "still" if recording.still else "one breath, loops" if recording.looped else "loops"
                report(
                    progress + f"{recording.seconds:.1f} s ({how}), {recording.frames} frames, "
                    f"{_size(len(recording.data))}, {time.monotonic() - started:.1f} s"
                )
            recordings.append(recording)
            names.append(written[id(recording)])
    return recordings, names


def _recording_name(number: int, step: ExportStep) -> str:
    return f"{number:02d}-{slug(step.title, 'step')}.viser"


# --- pages -------------------------------------------------------------------------------------


def _display_name(name: str, organs: dict) -> str:
    from .controls import GROUP_TITLES, REGION_TITLES

    if name in organs:
        return organs[name].name
    return GROUP_TITLES.get(name) or REGION_TITLES.get(name) or name.replace("_", " ")


def _facts(step: ExportStep, recording: StepRecording, organs: dict) -> tuple[str, ...]:
    from anatomy.patterns import make_pattern

    from .controls import GROUP_TITLES, PATTERN_TITLES
    from .view_state import HIGHLIGHT_PALETTE

    breathing = step.breathing
    pattern = make_pattern(breathing.pattern, **dict(breathing.params))
    title = PATTERN_TITLES.get(pattern.name, pattern.name)
    facts = []
    if breathing.inspiration is not None:
        facts.append(
            f"Breath held at {100 * breathing.inspiration:.0f} % of the inspiratory capacity ({title})."
        )
    elif breathing.paused:
        facts.append(f"Breathing paused ({title}); shown at the start of a breath.")
    else:
        facts.append(f"Breathing: {pattern.description}")
    if breathing.exaggeration != 1.0:
        facts.append(f"Motion exaggerated {breathing.exaggeration:g} times, to make it visible.")
    if breathing.speed != 1.0 and not breathing.still:
        facts.append(f"Played at {breathing.speed:g} times real time.")
    view = step.view
    hidden = [GROUP_TITLES.get(g, g) for g in sorted(view.hidden_groups)]
    hidden += [_display_name(o, organs) for o in sorted(view.hidden_organs)]
    hidden += [_display_name(r, organs) for r in sorted(view.hidden_regions)]
    if hidden:
        facts.append("Hidden: " + ", ".join(hidden) + ".")
    if view.highlights:
        colours = [
            f"{_display_name(o, organs)} ({HIGHLIGHT_PALETTE[i % len(HIGHLIGHT_PALETTE)][0]})"
            for i, o in enumerate(view.highlights)
        ]
        facts.append("Highlighted: " + ", ".join(colours) + ".")
    if view.xray:
        facts.append("X-ray view: the chest wall is nearly transparent.")
    if recording.still:
        facts.append("The view is still.")
    elif recording.looped:
        facts.append(f"The view loops one breath ({recording.seconds:.1f} s).")
    else:
        facts.append(f"The view loops {recording.seconds:.1f} s of the breathing.")
    if step.stylus is not None:
        facts.append(
            f"In the live lesson the haptic stylus presses the {_display_name(step.stylus.organ, organs)} "
            f"{step.stylus.depth_mm:g} mm deep here; the offline copy does not show touches."
        )
    if step.readouts:
        shown = ", ".join(name.replace("_", " ") for name in step.readouts)
        facts.append(f"The live lesson shows readouts here ({shown}); the offline copy has no charts.")
    return tuple(facts)


def _page_quiz(quiz, organs: dict) -> PageQuiz | None:
    if quiz is None:
        return None
    if quiz.kind == "click":
        # Offline there is no scene to click; the question becomes "which structure", answered in words.
        answer = ", ".join(_display_name(a, organs) for a in quiz.answers)
        return PageQuiz(
            quiz.question,
            (),
            answer,
            quiz.explanation,
            "In the live lesson you answer by clicking the structure in the 3-D view.",
        )
    note = "Select all that apply." if len(quiz.answers) > 1 else ""
    return PageQuiz(quiz.question, quiz.choices, ", ".join(quiz.answers), quiz.explanation, note)


def _write_pages(
    lesson: ExportLesson,
    recordings,
    names: list[str],
    organs: dict,
    staging: Path,
    fps: float,
    single_name: str,
):
    steps = [
        PageStep(
            title=step.title,
            text=step.text,
            facts=_facts(step, recording, organs),
            quiz=_page_quiz(step.quiz, organs),
            recording=f"recordings/{name}",
            seconds=round(recording.seconds, 3),
            camera=recording.camera,
        )
        for step, recording, name in zip(lesson.steps, recordings, names)
    ]
    common = {
        "title": lesson.title,
        "steps": steps,
        "single_file": single_name,
        "audience": lesson.audience,
        "language": lesson.language,
        "sources": lesson.sources,
    }
    client = offline_client_html()
    (staging / "viewer.html").write_text(client, encoding="utf-8")
    (staging / "index.html").write_text(render_page(mode="folder", **common), encoding="utf-8")
    pack = pack_recordings([r.data for r in recordings])
    (staging / single_name).write_text(
        render_page(mode="single", client_page=client, pack=pack, **common), encoding="utf-8"
    )
    (staging / "lesson.json").write_text(
        json.dumps(_lesson_data(lesson, steps, recordings, fps), indent=1, ensure_ascii=False) + "\n",
        encoding="utf-8",
    )
    (staging / "README.txt").write_text(_readme(lesson, single_name), encoding="utf-8")
    files = ["index.html", single_name, "viewer.html", "lesson.json", "README.txt"]
    files += list(dict.fromkeys(step.recording for step in steps))
    return tuple((name, (staging / name).stat().st_size) for name in files)


def _lesson_data(lesson: ExportLesson, steps: list[PageStep], recordings, fps: float) -> dict:
    import viser

    def view(step: ExportStep) -> dict:
        v = step.view
        return {
            "hidden_groups": sorted(v.hidden_groups),
            "hidden_organs": sorted(v.hidden_organs),
            "hidden_regions": sorted(v.hidden_regions),
            "highlights": list(v.highlights),
            "xray": v.xray,
            "chest_wall_opacity": v.chest_wall_opacity,
            "lung_opacity": v.lung_opacity,
            "labels": v.label_set if v.labels else None,
        }

    return {
        "format": EXPORT_FORMAT,
        "version": _FORMAT_VERSION,
        "viser_version": viser.__version__,
        "fps": fps,
        "lesson": {
            "name": lesson.name,
            "title": lesson.title,
            "audience": lesson.audience,
            "language": lesson.language,
            "sources": list(lesson.sources),
        },
        "steps": [
            {
                "number": number,
                "title": step.title,
                "text_markdown": step.text,
                "recording": page.recording,
                "seconds": page.seconds,
                "frames": recording.frames,
                "loops_one_breath": recording.looped,
                "advances_after_s": step.duration_s,
                "camera": recording.camera,
                "breathing": {
                    "pattern": step.breathing.pattern,
                    "params": dict(step.breathing.params),
                    "held_inspiration": step.breathing.inspiration,
                    "paused": step.breathing.paused,
                    "exaggeration": step.breathing.exaggeration,
                    "speed": step.breathing.speed,
                },
                "view": view(step),
                "annotations": [
                    {"text": a.text, "at": a.at, "arrow_to": a.arrow_to} for a in step.annotations
                ],
                "quiz": None
                if step.quiz is None
                else {
                    "kind": step.quiz.kind,
                    "question": step.quiz.question,
                    "choices": list(step.quiz.choices),
                    "answers": list(step.quiz.answers),
                    "explanation": step.quiz.explanation,
                },
                "stylus": None
                if step.stylus is None
                else {"organ": step.stylus.organ, "depth_mm": step.stylus.depth_mm},
                "readouts": list(step.readouts),
            }
            for number, (step, page, recording) in enumerate(zip(lesson.steps, steps, recordings), start=1)
        ],
    }


def _readme(lesson: ExportLesson, single_name: str) -> str:
    return (
        f"{lesson.title}\n"
        f"{'=' * len(lesson.title)}\n\n"
        f"An offline copy of a Ribcage lesson ({len(lesson.steps)} steps).\n\n"
        f"Without a web server (from a USB stick, a download folder): open {single_name}\n"
        f"in a browser. It holds everything and needs no network.\n\n"
        f"On a web server: put this folder on any static host (a school web server, GitHub Pages,\n"
        f"or `python3 -m http.server` run inside it) and open index.html through it.\n\n"
        f"recordings/*.viser are viser scene recordings; viewer.html plays one with\n"
        f"viewer.html?playbackPath=recordings/<file>. lesson.json lists the steps as data.\n"
    )


# --- the summary -------------------------------------------------------------------------------


def _size(count: int) -> str:
    if count < 1000:
        return f"{count} B"
    if count < 1_000_000:
        return f"{count / 1000:.0f} kB"
    return f"{count / 1_000_000:.1f} MB"


def format_summary(result: ExportResult, title: str) -> str:
    width = max(len(name) for name, _ in result.files)
    lines = [f'Exported "{title}" to {result.out} in {result.seconds:.1f} s:']
    lines += [f"  {name:<{width}}  {_size(size):>8}" for name, size in result.files]
    lines.append(f"  {'total':<{width}}  {_size(result.total_bytes):>8}")
    lines.append(f"Open {result.out / result.single_file} straight from the disk, or serve the folder, e.g.")
    lines.append(f"  python3 -m http.server --directory {result.out}   and open http://localhost:8000/")
    return "\n".join(lines)


# --- the command -------------------------------------------------------------------------------


def run_export(
    lesson_name: str,
    out: str,
    *,
    fps: float | None = None,
    max_seconds_per_step: float | None = None,
    sex: str = "male",
) -> int:
    """``ribcage export LESSON --out DIR``: the exit status (0 done, 2 bad arguments, 1 failed)."""
    from .lessons import LessonError, load_lesson, resolve_lesson

    try:
        path = resolve_lesson(lesson_name)
    except LessonError as error:
        print(f"ribcage export: LESSON: {error}", file=sys.stderr)
        return 2
    try:
        lesson = from_lesson(load_lesson(path))
    except LessonError as error:
        print(f"ribcage export: LESSON {lesson_name} cannot be used:\n{error}", file=sys.stderr)
        return 2
    fps = DEFAULT_FPS if fps is None else fps
    longest = DEFAULT_MAX_SECONDS if max_seconds_per_step is None else max_seconds_per_step
    try:
        result = export_lesson(lesson, out, fps=fps, max_seconds_per_step=longest, sex=sex)
    except ExportError as error:
        print(f"ribcage export: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(
            f"ribcage export: writing the export failed ({error}); --out {out} is unchanged", file=sys.stderr
        )
        return 1
    except KeyboardInterrupt:
        print(f"\nribcage export: interrupted; --out {out} is unchanged", file=sys.stderr)
        return 130
    print(format_summary(result, lesson.title), flush=True)
    return 0

"""``ribcage export``: the offline folder, its recordings, its pages, and both ways of opening them.

One short lesson (2 steps of 2 s at 10 fps) is exported once from the real thorax for the whole
module. The browser tests drive Debian's Chromium through Playwright as tests/test_browser.py does
(software WebGL, so they check content and behaviour, never speed); under ``CI=true`` a missing
Chromium or Playwright fails them instead of skipping.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import http.server
import io
import json
import re
import shutil
import threading
from pathlib import Path

import msgspec
import numpy as np
import pytest
import viser
import zstandard

from server.cli import main
from server.export import ExportError, export_lesson, format_summary, run_export
from server.export_client import REMOTE_DRACO_DECODERS, client_html, offline_client_html, unpack_bundle
from server.export_lesson import Breathing, ExportLesson, ExportStep, Quiz, camera_move, from_lesson
from server.export_markdown import render_markdown
from server.export_pack import Pack, PackedStep, pack_recordings, split_recording, unpack_inner
from server.lessons import Annotation, StylusTouch
from server.view_state import ViewState
from tests.test_browser import ARTIFACTS, SLOW_MS, open_page
from tests.thorax_double import build_thorax_double

SCRIPT_TEXT = "Watch the **ribs** rise. <script>alert('lesson')</script> <img src=x onerror=alert(2)>"

LESSON = ExportLesson(
    name="breath-probe",
    title="Breathing <b>probe</b>",
    audience="first-year students",
    sources=("Wilson 2001 (thesis), Table 3-1",),
    steps=(
        ExportStep(
            title="Quiet breathing",
            text=SCRIPT_TEXT + "\n\n- pump handle\n- bucket handle",
            camera=camera_move("anterior"),
            breathing=Breathing.with_params("quiet"),
            annotations=(Annotation("Fifth rib", "rib_L05", arrow_to="sternum_body"),),
            quiz=Quiz(
                "Which way does the sternum move?",
                ("Up and forward", "Down and back"),
                ("Up and forward",),
                "The pump handle.",
            ),
        ),
        ExportStep(
            title="The diaphragm descends",
            text="With the ribs hidden, the *dome* is easy to follow.",
            camera=camera_move("left", fov_deg=50.0),
            breathing=Breathing.with_params("deep", exaggeration=2.0),
            view=ViewState(hidden_groups=frozenset({"ribs", "intercostals"}), highlights=("diaphragm",)),
            quiz=Quiz("Click the muscle that descends.", (), ("diaphragm",), "The diaphragm.", kind="click"),
            stylus=StylusTouch("lung_L", "centre", 10.0, 2.0),
            readouts=("volume",),
        ),
    ),
)
FPS = 10.0
SECONDS = 2.0


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from anatomy import build_thorax

    lines: list[str] = []
    out = tmp_path_factory.mktemp("export") / "lesson"
    result = export_lesson(
        LESSON, out, fps=FPS, max_seconds_per_step=SECONDS, thorax=build_thorax(), report=lines.append
    )
    return result, lines


def _read_recording(path: Path) -> tuple[dict, bytes]:
    """viser's .viser layout: [u64 inner size][zstd([u64 msgpack size][msgpack][aligned buffers])]."""
    data = path.read_bytes()
    inner_size = int.from_bytes(data[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=inner_size)
    assert len(inner) == inner_size
    size = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8 : 8 + size]), inner


def _placeholders(value, found: list) -> list:
    if isinstance(value, dict):
        if "__binary_index" in value:
            found.append(value)
        for item in value.values():
            _placeholders(item, found)
    elif isinstance(value, list):
        for item in value:
            _placeholders(item, found)
    return found


def _buffers(inner: bytes, lengths: list[int]) -> list[bytes]:
    offset = 8 + int.from_bytes(inner[:8], "little")
    out = []
    for length in lengths:
        offset += (8 - offset % 8) % 8
        out.append(inner[offset : offset + length])
        offset += length
    assert offset == len(inner), "the buffers do not fill the file exactly"
    return out


# --- the folder --------------------------------------------------------------------------------


def test_the_folder_has_the_pages_the_player_and_one_recording_per_step(exported):
    result, _ = exported
    names = {name for name, _ in result.files}
    assert {"index.html", "breath-probe.html", "viewer.html", "lesson.json", "README.txt"} <= names
    recordings = sorted(p.name for p in (result.out / "recordings").iterdir())
    assert recordings == ["01-quiet-breathing.viser", "02-the-diaphragm-descends.viser"]
    for name, size in result.files:
        assert (result.out / name).stat().st_size == size > 0
    # No staging folder is left beside the export.
    assert [p.name for p in result.out.parent.iterdir()] == ["lesson"]
    data = json.loads((result.out / "lesson.json").read_text())
    assert data["format"] == "ribcage-export" and data["viser_version"] == viser.__version__
    assert [s["recording"] for s in data["steps"]] == [f"recordings/{n}" for n in recordings]
    assert data["steps"][1]["view"]["highlights"] == ["diaphragm"]
    assert data["steps"][1]["camera"]["fov_deg"] == 50.0
    assert data["steps"][0]["text_markdown"] == LESSON.steps[0].text
    # viewer.html is the wheel's client, one address changed (see test_the_client_cannot_reach_the_network).
    assert (result.out / "viewer.html").read_text() == offline_client_html()


def test_progress_has_a_line_per_step_with_a_percentage_and_a_summary_lists_the_files(exported):
    result, lines = exported
    step_lines = [line for line in lines if re.search(r"\[\s*\d+ %\] step \d/2", line)]
    assert len(step_lines) == 2
    assert "[100 %] step 2/2" in step_lines[-1]
    summary = format_summary(result, LESSON.title)
    for name, _ in result.files:
        assert name in summary
    assert "total" in summary and "http.server" in summary


def test_each_recording_is_a_viser_file_with_the_scene_the_camera_and_the_breath(exported):
    result, _ = exported
    data = json.loads((result.out / "lesson.json").read_text())
    for step, path in zip(data["steps"], sorted((result.out / "recordings").iterdir())):
        meta, inner = _read_recording(path)
        assert meta["viserVersion"] == viser.__version__
        assert meta["durationSeconds"] == pytest.approx(SECONDS)
        times = [t for t, _ in meta["messages"]]
        assert times == sorted(times) and times[-1] < meta["durationSeconds"]
        types = [m["type"] for _, m in meta["messages"]]
        assert "SkinnedMeshMessage" in types and "MeshMessage" in types
        # The camera travels as the initial camera, in the snapshot at t = 0.
        cameras = {m["type"]: m for t, m in meta["messages"] if m["type"].startswith("SetCamera")}
        assert cameras["SetCameraPositionMessage"]["initial"] is True
        assert cameras["SetCameraPositionMessage"]["position"] == pytest.approx(
            step["camera"]["position"], abs=1e-3
        )
        assert cameras["SetCameraLookAtMessage"]["look_at"] == pytest.approx(
            step["camera"]["look_at"], abs=1e-3
        )
        assert cameras["SetCameraFovMessage"]["fov"] == pytest.approx(np.radians(step["camera"]["fov_deg"]))
        # The breath moves bones and ribs after the snapshot.
        moving = {m["type"] for t, m in meta["messages"] if t > 0}
        assert {"SetBonePositionMessage", "SetOrientationMessage"} <= moving
        # Every array placeholder points at a buffer, and the buffers hold plausible positions.
        lengths = meta["binaryBufferLengths"]
        placeholders = _placeholders([m for _, m in meta["messages"]], [])
        assert placeholders and all(0 <= p["__binary_index"] < len(lengths) for p in placeholders)
        buffers = _buffers(inner, lengths)
        mesh = next(m for _, m in meta["messages"] if m["type"] == "MeshMessage")
        vertices = np.frombuffer(buffers[mesh["props"]["vertices"]["__binary_index"]], dtype="<f4")
        assert np.isfinite(vertices).all() and np.abs(vertices).max() < 1.0  # metres


def _snapshot_visibility(meta: dict) -> dict[str, bool]:
    return {
        m["name"]: m["visible"]
        for t, m in meta["messages"]
        if t == 0 and m["type"] == "SetSceneNodeVisibilityMessage"
    }


def test_each_recording_shows_its_own_steps_view_and_annotations(exported):
    result, _ = exported
    first, _ = _read_recording(result.out / "recordings" / "01-quiet-breathing.viser")
    second, _ = _read_recording(result.out / "recordings" / "02-the-diaphragm-descends.viser")
    assert _snapshot_visibility(first).get("/thorax/ribs/left/05", True) is True
    assert _snapshot_visibility(second)["/thorax/ribs/left/05"] is False

    def annotations(meta: dict) -> dict[str, str]:
        made: dict[str, str] = {}
        for _, m in meta["messages"]:
            name = m.get("name", "")
            if name.startswith("/lesson/") and m["type"] in ("LabelMessage", "ArrowMessage"):
                made[name] = m["type"]
            elif name in made and m["type"] == "RemoveSceneNodeMessage":
                del made[name]
        return made

    assert annotations(first) == {
        "/lesson/annotations/00/label": "LabelMessage",
        "/lesson/annotations/00/arrow": "ArrowMessage",
    }
    label = next(m for _, m in first["messages"] if m.get("name") == "/lesson/annotations/00/label")
    assert label["props"]["text"] == "Fifth rib"
    # The first step's annotation does not survive into the second step.
    assert annotations(second) == {}


# --- the pages ---------------------------------------------------------------------------------

_REMOTE_REFERENCES = re.compile(
    r"""(?:src|href|action|poster|data)\s*=\s*["']?\s*(?:https?:)?//|url\(\s*["']?\s*(?:https?:)?//|@import""",
    re.IGNORECASE,
)


def _embedded_client(page: str) -> str:
    match = re.search(r'<script type="application/json" id="viewer-client">(.*?)</script>', page, re.DOTALL)
    return json.loads(match.group(1))


def test_the_single_file_references_nothing_outside_itself(exported):
    result, _ = exported
    page = (result.out / "breath-probe.html").read_text()
    assert not _REMOTE_REFERENCES.search(page), _REMOTE_REFERENCES.search(page)
    client = _embedded_client(page)
    assert client == offline_client_html()
    bundle = unpack_bundle(client)
    for text in (bundle.css, client):
        assert not _REMOTE_REFERENCES.search(text)
    assert REMOTE_DRACO_DECODERS not in bundle.js and "gstatic" not in bundle.js


def _pack_in_page(page: str) -> Pack:
    def block(name: str) -> bytes:
        return base64.b64decode(
            re.search(rf'<script type="text/plain" id="{name}">([^<]*)</script>', page).group(1)
        )

    data = json.loads(re.search(r'id="lesson-data">(.*?)</script>', page, re.DOTALL).group(1))["pack"]
    steps = tuple(PackedStep(step["metadata"], tuple(step["buffers"])) for step in data["steps"])
    metadata = tuple(block(f"pack-metadata-{i}") for i in range(1 + max(step.metadata for step in steps)))
    return Pack(block("pack-buffers"), tuple(data["lengths"]), metadata, steps)


def _inner_of(path: Path) -> bytes:
    data = path.read_bytes()
    return zstandard.ZstdDecompressor().decompress(
        data[8:], max_output_size=int.from_bytes(data[:8], "little")
    )


def test_the_single_file_carries_every_recording_with_shared_arrays_stored_once(exported):
    result, _ = exported
    page = (result.out / "breath-probe.html").read_text()
    pack = _pack_in_page(page)
    paths = sorted((result.out / "recordings").iterdir())
    for index, path in enumerate(paths):
        assert unpack_inner(pack, index) == _inner_of(path)
    # The second step's snapshot repeats the first step's meshes; the page stores them once.
    first, second = (set(step.buffers) for step in pack.steps)
    assert len(first & second) > 50
    assert len(page) < 0.9 * sum(path.stat().st_size for path in paths) * 4 / 3 + len(offline_client_html())


def test_a_pack_of_one_recording_twice_stores_its_arrays_once(exported):
    result, _ = exported
    recording = (result.out / "recordings" / "01-quiet-breathing.viser").read_bytes()
    _, buffers = split_recording(recording)
    pack = pack_recordings([recording, recording])
    assert pack.steps[0] == pack.steps[1] and len(pack.metadata) == 1
    assert len(pack.lengths) == len({bytes(b) for b in buffers})
    assert unpack_inner(pack, 1) == _inner_of(result.out / "recordings" / "01-quiet-breathing.viser")
    with pytest.raises(ValueError, match="not a .viser recording"):
        split_recording(len(b"junk").to_bytes(8, "little") + zstandard.ZstdCompressor().compress(b"junk!"))


def test_the_client_cannot_reach_the_network():
    original, patched = unpack_bundle(client_html()), unpack_bundle(offline_client_html())
    # Only the Draco decoder address (three.js fetches it for Draco-compressed GLBs) is changed.
    assert REMOTE_DRACO_DECODERS in original.js
    assert patched.css == original.css
    assert patched.js.replace("draco-decoders-not-included/", REMOTE_DRACO_DECODERS) == original.js


def test_lesson_text_is_escaped_never_markup(exported):
    result, _ = exported
    for name in ("index.html", "breath-probe.html"):
        page = (result.out / name).read_text()
        assert "<script>alert" not in page and "<img src=x" not in page and "<b>probe" not in page
        assert "&lt;script&gt;alert(&#x27;lesson&#x27;)&lt;/script&gt;" in page
        assert "&lt;img src=x onerror=alert(2)&gt;" in page
        assert "Breathing &lt;b&gt;probe&lt;/b&gt;" in page
        assert "<strong>ribs</strong>" in page and "<li>pump handle</li>" in page
        data = re.search(
            r'<script type="application/json" id="lesson-data">(.*?)</script>', page, re.DOTALL
        ).group(1)
        assert "<" not in data
        # The only scripts are the page's own and inert data blocks.
        scripts = re.findall(r"<script([^>]*)>", page)
        assert all(
            attrs == "" or 'type="application/json"' in attrs or 'type="text/plain"' in attrs
            for attrs in scripts
        )


def test_quizzes_become_self_checks_with_the_answer_behind_a_click(exported):
    result, _ = exported
    page = (result.out / "index.html").read_text()
    assert "<details><summary>Show the answer</summary>" in page
    assert "<li>Up and forward</li>" in page
    assert "clicking the structure in the 3-D view" in page
    assert "<strong>Answer:</strong> Diaphragm" in page


def test_what_the_offline_copy_cannot_do_is_said_on_the_page(exported):
    result, _ = exported
    page = (result.out / "index.html").read_text()
    assert "the haptic stylus presses the Left lung 10 mm deep here" in page
    assert "shows readouts here (volume)" in page


def test_markdown_subset_renders_and_anything_else_stays_text():
    html = render_markdown(
        "# Heading\nSome *emphasis*, **strong**, `<code>` and [a link](https://example.org/x).\n\n"
        "1. first\n2. second\n\n> quoted\n\n```\n<b>not bold</b>\n```\n<a href='javascript:alert(1)'>x</a>"
    )
    assert "<h3>Heading</h3>" in html
    assert "<em>emphasis</em>" in html and "<strong>strong</strong>" in html
    assert "<code>&lt;code&gt;</code>" in html
    assert "a link (https://example.org/x)" in html and "<a " not in html
    assert "<ol><li>first</li><li>second</li></ol>" in html
    assert "<blockquote><p>quoted</p></blockquote>" in html
    assert "<pre><code>&lt;b&gt;not bold&lt;/b&gt;</code></pre>" in html
    assert "&lt;a href=&#x27;javascript:alert(1)&#x27;&gt;" in html
    tags = set(re.findall(r"</?([a-z0-9]+)", html))
    assert tags <= {"h3", "p", "em", "strong", "code", "ol", "li", "blockquote", "pre"}


# --- lessons in the real format ----------------------------------------------------------------

PROBE_TOML = """
title = "Probe"
audience = "students"
language = "en-GB"
sources = ["a source"]

[[step]]
title = "Front"
text = "The **cage**."
camera = { preset = "anterior", fov_deg = 60 }
breathing = { pattern = "quiet" }

[[step]]
title = "Side, faster"
text = "Faster."
view = { hide = ["ribs"], highlight = ["diaphragm"] }
breathing = { pattern = "deep", exaggeration = 3, speed = 2 }
advance = { after_s = 12 }
stylus = { organ = "lung_L", depth_mm = 10, duration_s = 2 }
readouts = { charts = ["volume"], numbers = ["lung_volume_ml"] }

[step.quiz]
kind = "click"
question = "Click the diaphragm."
answers = ["diaphragm"]
explanation = "That one."

[[step]]
title = "Held"
camera = { position = [0.5, 0.6, 0.2], look_at = "heart" }
breathing = { inspiration = 0.8 }
"""


def test_a_loaded_lesson_becomes_whole_steps():
    from server.lessons import parse_lesson

    lesson = from_lesson(parse_lesson(PROBE_TOML, "probe.toml"))
    assert lesson.name == "probe" and lesson.language == "en-GB" and lesson.sources == ("a source",)
    front, side, held = lesson.steps
    assert front.camera.preset == "anterior" and front.camera.fov_deg == 60
    # A step without a camera keeps the previous one.
    assert side.camera == front.camera
    assert side.breathing.pattern == "deep" and side.breathing.speed == 2 and side.breathing.exaggeration == 3
    assert "ribs" in side.view.hidden_groups and side.view.highlights == ("diaphragm",)
    assert side.duration_s == 12 and side.quiz.kind == "click"
    assert side.stylus.organ == "lung_L" and side.readouts == ("volume", "lung_volume_ml")
    assert held.camera.position == (0.5, 0.6, 0.2) and held.camera.look_at == "heart"
    assert held.camera.fov_deg == 60  # carried over: a step without a field of view keeps it
    assert held.breathing.inspiration == 0.8 and held.breathing.still
    assert held.title == "Held" and held.text == ""


def test_a_step_that_repeats_an_earlier_scene_shares_its_recording(tmp_path):
    explain = ExportStep("Explain", "Watch.", breathing=Breathing.with_params("tachypnoea"))
    ask = ExportStep(
        "Ask", "Which pattern?", breathing=Breathing.with_params("tachypnoea"), quiz=LESSON.steps[0].quiz
    )
    turn = ExportStep(
        "Turn", "From the side.", camera=camera_move("left"), breathing=Breathing.with_params("tachypnoea")
    )
    lesson = ExportLesson("repeat", "Repeat", (explain, ask, turn))
    lines: list[str] = []
    result = export_lesson(
        lesson, tmp_path / "out", fps=4.0, thorax=build_thorax_double(), report=lines.append
    )
    steps = json.loads((result.out / "lesson.json").read_text())["steps"]
    assert [s["recording"] for s in steps] == [
        "recordings/01-explain.viser",
        "recordings/01-explain.viser",
        "recordings/03-turn.viser",
    ]
    assert sorted(p.name for p in (result.out / "recordings").iterdir()) == [
        "01-explain.viser",
        "03-turn.viser",
    ]
    assert any("step 2/3 Ask: the same scene as 01-explain.viser" in line for line in lines)
    pack = _pack_in_page((result.out / "repeat.html").read_text())
    assert pack.steps[0] == pack.steps[1] and len(pack.metadata) == 2


# --- bad input ---------------------------------------------------------------------------------


def test_an_unknown_lesson_is_refused_naming_the_argument(tmp_path, capsys):
    assert run_export("no-such-lesson-anywhere", str(tmp_path / "out")) == 2
    error = capsys.readouterr().err
    assert "ribcage export: LESSON" in error and "no-such-lesson-anywhere" in error
    assert not (tmp_path / "out").exists()
    assert main(["export", "no-such-lesson-anywhere", "--out", str(tmp_path / "out")]) == 2


def test_a_lesson_that_fails_validation_is_refused_with_its_problems(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('title = "Bad"\n[[step]]\ntitle = "x"\nbreathing = { pattern = "quite" }\n')
    assert run_export(str(bad), str(tmp_path / "out")) == 2
    error = capsys.readouterr().err
    assert f"LESSON {bad} cannot be used" in error and "breathing.pattern" in error and "quiet" in error


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"fps": 0.0}, "--fps"),
        ({"fps": 500.0}, "--fps"),
        ({"max_seconds_per_step": -1.0}, "--max-seconds-per-step"),
    ],
)
def test_bad_numbers_are_refused_naming_the_option(tmp_path, options, named):
    with pytest.raises(ExportError, match=re.escape(named)):
        export_lesson(LESSON, tmp_path / "out", thorax=object(), report=lambda line: None, **options)


def test_an_unwritable_out_folder_is_refused_before_anything_is_built(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ExportError, match=r"--out .*a-file.* is a file"):
        export_lesson(LESSON, blocker / "out", thorax=object(), report=lambda line: None)
    with pytest.raises(ExportError, match=r"--out .*is a file"):
        export_lesson(LESSON, blocker, thorax=object(), report=lambda line: None)


def test_a_folder_with_other_files_is_not_overwritten(tmp_path):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "thesis.docx").write_text("precious")
    with pytest.raises(ExportError, match="not empty"):
        export_lesson(LESSON, out, thorax=object(), report=lambda line: None)
    assert (out / "thesis.docx").read_text() == "precious"


def test_an_earlier_export_is_replaced_and_a_failed_one_leaves_nothing_behind(tmp_path):
    small = ExportLesson("tiny", "Tiny", (ExportStep("Only step", "Text."),))
    out = tmp_path / "tiny"
    quiet = {"fps": 4.0, "max_seconds_per_step": 0.5, "report": lambda line: None}
    export_lesson(small, out, thorax=build_thorax_double(), **quiet)
    (out / "recordings" / "stale.viser").write_bytes(b"old")
    renamed = ExportLesson("tiny", "Tiny again", (ExportStep("Renamed step", "Text."),))
    export_lesson(renamed, out, thorax=build_thorax_double(), **quiet)
    assert sorted(p.name for p in (out / "recordings").iterdir()) == ["01-renamed-step.viser"]
    assert json.loads((out / "lesson.json").read_text())["lesson"]["title"] == "Tiny again"
    broken = ExportLesson("tiny", "Broken", (ExportStep("x", view=ViewState(highlights=("no_such_organ",))),))
    with pytest.raises(ExportError, match="no_such_organ"):
        export_lesson(broken, out, thorax=build_thorax_double(), **quiet)
    assert json.loads((out / "lesson.json").read_text())["lesson"]["title"] == "Tiny again"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny"]


# --- in a browser ------------------------------------------------------------------------------

@pytest.fixture
def browser_page():
    with open_page({"width": 1200, "height": 850}) as page:
        yield page


@contextlib.contextmanager
def _static_server(folder: Path):
    """Python's own static file server on 127.0.0.1 (any static host would do)."""

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Quiet, directory=str(folder))
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


@contextlib.contextmanager
def _screenshot_on_failure(page, name: str):
    try:
        yield
    except BaseException:
        ARTIFACTS.mkdir(exist_ok=True)
        with contextlib.suppress(Exception):
            page.screenshot(path=str(ARTIFACTS / f"{name}-failure.png"), full_page=True, timeout=SLOW_MS)
        raise


def _record_requests(page) -> list[str]:
    requests: list[str] = []
    page.on("request", lambda request: requests.append(request.url))
    return requests


# viser's playback bar: its first input shows the recording's current time (one decimal). Sampled
# inside the page, so one round trip waits for a change: under software WebGL every call into the
# page waits for a frame of a few seconds.
_SAMPLE_PLAYBACK_TIME = """(input) => new Promise((resolve) => {
  const seen = [input.value];
  const timer = setInterval(() => {
    if (!seen.includes(input.value)) seen.push(input.value);
    if (seen.length >= 2) { clearInterval(timer); resolve(seen); }
  }, 50);
  setTimeout(() => { clearInterval(timer); resolve(seen); }, 60000);
})"""


def _assert_playback_runs(frame) -> None:
    frame.locator("canvas").first.wait_for(state="attached")
    time_input = frame.locator("input").first
    time_input.wait_for(state="visible")
    seen = [float(value) for value in time_input.evaluate(_SAMPLE_PLAYBACK_TIME)]
    assert len(seen) >= 2, f"the playback time did not advance from {seen[0]} s"
    assert all(0.0 <= t <= SECONDS + 0.05 for t in seen), seen


def _assert_scene_drawn(page) -> None:
    from PIL import Image

    # The middle of the view (viser's notices sit in its corners); the thorax is drawn on white.
    box = page.locator("#viewer").bounding_box()
    clip = {
        "x": box["x"] + box["width"] * 0.3,
        "y": box["y"] + box["height"] * 0.2,
        "width": box["width"] * 0.4,
        "height": box["height"] * 0.6,
    }
    pixels = np.asarray(Image.open(io.BytesIO(page.screenshot(clip=clip))).convert("RGB"), dtype=np.int16)
    drawn = (np.abs(pixels - 255).max(axis=2) > 40).mean()
    assert drawn > 0.02, f"only {100 * drawn:.1f} % of the view's middle is drawn"


_FNV_OF_REBUILT_RECORDING = """async (index) => {
  const bytes = await window.ribcageExport.recording(index);
  let hash = 2166136261;
  for (let i = 0; i < bytes.length; i++) { hash ^= bytes[i]; hash = Math.imul(hash, 16777619) >>> 0; }
  return [bytes.length, hash];
}"""


def _fnv1a(data: bytes) -> int:
    value = 2166136261
    for byte in data:
        value = ((value ^ byte) * 16777619) & 0xFFFFFFFF
    return value


def _local(url: str, origin: str) -> bool:
    return url.startswith((origin, "data:", "blob:", "about:"))


@pytest.mark.browser
def test_the_exported_folder_plays_from_a_static_server_and_steps_through(exported, browser_page):
    result, _ = exported
    page = browser_page
    requests = _record_requests(page)
    with _static_server(result.out) as origin, _screenshot_on_failure(page, "export-folder"):
        page.goto(origin + "index.html")
        frame = page.frame_locator("#viewer")
        _assert_playback_runs(frame)
        _assert_scene_drawn(page)
        assert page.locator("#step-1").is_visible() and not page.locator("#step-2").is_visible()
        assert "01-quiet-breathing.viser" in page.locator("#viewer").get_attribute("src")

        page.get_by_role("link", name="2. The diaphragm descends").click()
        page.wait_for_function("document.body.dataset.step === '2'")
        assert page.locator("#step-2").is_visible() and not page.locator("#step-1").is_visible()
        assert page.url.endswith("#step-2")
        assert "02-the-diaphragm-descends.viser" in page.locator("#viewer").get_attribute("src")
        _assert_playback_runs(page.frame_locator("#viewer"))

        page.locator("body").press("ArrowLeft")
        page.wait_for_function("document.body.dataset.step === '1'")
        assert page.locator("#previous").is_disabled()
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "export-folder.png"), timeout=SLOW_MS)
    fetched = [url for url in requests if not _local(url, origin)]
    assert not fetched, f"the page reached outside its folder: {fetched}"
    assert any(url.endswith("recordings/02-the-diaphragm-descends.viser") for url in requests)


@pytest.mark.browser
def test_the_single_file_opens_from_a_file_url_and_plays(exported, browser_page, tmp_path):
    result, _ = exported
    # Alone in a folder, as on a USB stick: nothing else from the export is there to be found.
    alone = tmp_path / "stick" / "breath-probe.html"
    alone.parent.mkdir()
    shutil.copy(result.out / "breath-probe.html", alone)
    page = browser_page
    requests = _record_requests(page)
    with _screenshot_on_failure(page, "export-single-file"):
        page.goto(alone.as_uri())
        _assert_playback_runs(page.frame_locator("#viewer"))
        # The page's own reassembly of the second step is byte for byte viser's file.
        rebuilt = page.evaluate(_FNV_OF_REBUILT_RECORDING, 1)
        expected = _inner_of(result.out / "recordings" / "02-the-diaphragm-descends.viser")
        assert rebuilt == [len(expected), _fnv1a(expected)]
        page.locator("#next").click()
        page.wait_for_function("document.body.dataset.step === '2'")
        assert page.locator("#step-2").is_visible()
        _assert_playback_runs(page.frame_locator("#viewer"))
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "export-single-file.png"), timeout=SLOW_MS)
    assert requests == [alone.as_uri()], f"the single file fetched more than itself: {requests}"


@pytest.mark.browser
def test_the_folder_page_opened_as_a_file_says_to_use_the_single_file(exported, browser_page):
    result, _ = exported
    page = browser_page
    with _screenshot_on_failure(page, "export-folder-as-file"):
        page.goto((result.out / "index.html").as_uri())
        note = page.locator("#viewer-note")
        note.wait_for(state="visible")
        assert "breath-probe.html" in note.inner_text()

"""The exported lesson page: the steps and their text beside viser's recorded playback.

One template, two ways of feeding the viewer:

* ``folder``: the viewer frame loads ``viewer.html?playbackPath=recordings/NN-name.viser`` (viser's
  own file-playback route), so it needs a web server, any static one;
* ``single``: the page carries viser's client page and every step's recording inside itself
  (packed so the arrays the steps share are stored once, ``server.export_pack``), rebuilds the
  step's file and gives the frame the client with it injected (``srcdoc``), the way viser's
  ``as_html`` does; nothing is fetched, so it opens from ``file://`` (a USB stick).

Safety: every string from the lesson is escaped here or rendered by ``server.export_markdown``;
data for the script travels as JSON inside ``<script type="application/json">`` with ``<``, ``>``
and ``&`` written as ``\\u`` escapes, and the script only toggles ``hidden`` and sets the frame's
source, never ``innerHTML``. Without JavaScript every step is shown, one after another.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass

from .export_markdown import render_markdown
from .export_pack import Pack

__all__ = ["PageQuiz", "PageStep", "render_page"]


@dataclass(frozen=True)
class PageQuiz:
    """A quiz as a self-check: no scoring offline, the answer is behind a click."""

    question: str
    """Markdown."""
    choices: tuple[str, ...]
    answer: str
    """Plain text: the correct choices, or the names of the structures to click."""
    explanation: str
    """Markdown."""
    note: str = ""


@dataclass(frozen=True)
class PageStep:
    title: str
    text: str
    """Markdown from the lesson."""
    facts: tuple[str, ...]
    """Plain sentences about what the step shows (breathing, what is hidden, ...)."""
    quiz: PageQuiz | None
    recording: str
    """Path of the step's ``.viser`` file relative to the page (folder mode)."""
    seconds: float
    camera: dict


_STYLE = """
:root { color-scheme: light; --accent: #0072b2; --line: #d8dde3; --muted: #5b6570; }
* { box-sizing: border-box; }
body { margin: 0; font: 16px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1d232a;
       background: #f6f7f9; }
header { padding: 0.75rem 1.25rem; background: #fff; border-bottom: 1px solid var(--line); }
header h1 { margin: 0; font-size: 1.35rem; }
header p { margin: 0.15rem 0 0; color: var(--muted); font-size: 0.9rem; }
.layout { display: grid; grid-template-columns: minmax(12rem, 17rem) 1fr; gap: 1rem; padding: 1rem 1.25rem; }
nav ol { list-style: none; margin: 0; padding: 0; }
nav a { display: block; padding: 0.45rem 0.6rem; border-radius: 6px; color: inherit; text-decoration: none; }
nav a:hover, nav a:focus-visible { background: #e8eef5; }
nav a[aria-current="step"] { background: var(--accent); color: #fff; }
main { min-width: 0; }
.viewer { position: relative; background: #fff; border: 1px solid var(--line); border-radius: 8px; overflow: hidden; }
.viewer iframe { display: block; width: 100%; height: min(62vh, 640px); border: 0; }
.note { margin: 0; padding: 0.75rem 1rem; background: #fff4d6; border-top: 1px solid #e8d18a; }
.controls { display: flex; align-items: center; gap: 0.75rem; margin: 0.75rem 0; }
.controls button { font: inherit; padding: 0.35rem 0.9rem; border: 1px solid var(--line); border-radius: 6px;
                   background: #fff; cursor: pointer; }
.controls button:disabled { opacity: 0.45; cursor: default; }
.step { background: #fff; border: 1px solid var(--line); border-radius: 8px; padding: 0.25rem 1.25rem 1rem;
        margin-bottom: 1rem; }
.step h2 { font-size: 1.2rem; }
.facts { color: var(--muted); font-size: 0.92rem; padding-left: 1.1rem; }
.quiz { border-top: 1px solid var(--line); margin-top: 1rem; }
.quiz details { margin-top: 0.5rem; }
.quiz summary { cursor: pointer; color: var(--accent); }
.quiz-note { color: var(--muted); font-style: italic; }
pre { background: #f0f2f5; padding: 0.6rem; overflow-x: auto; }
footer { padding: 0 1.25rem 1.5rem; color: var(--muted); font-size: 0.85rem; }
@media (max-width: 760px) { .layout { grid-template-columns: 1fr; } }
"""

# Static: data comes from the JSON element, never from string interpolation into code.
_SCRIPT = r"""
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("lesson-data").textContent);
  var sections = Array.prototype.slice.call(document.querySelectorAll("section.step"));
  var links = Array.prototype.slice.call(document.querySelectorAll("#step-list a"));
  var frame = document.getElementById("viewer");
  var position = document.getElementById("position");
  var previous = document.getElementById("previous");
  var next = document.getElementById("next");
  var note = document.getElementById("viewer-note");
  var current = -1;

  // --- single file: rebuild a step's .viser file from the pack (see server/export_pack.py) ---
  var client = null;
  var shared = null;
  var starts = null;
  // zstd's largest block; a raw block holds this many bytes uncompressed.
  var BLOCK = 131072;

  function text(id) { return document.getElementById(id).textContent.trim(); }

  function fromBase64(encoded) {
    if (Uint8Array.fromBase64) return Uint8Array.fromBase64(encoded);
    var binary = atob(encoded);
    var bytes = new Uint8Array(binary.length);
    for (var i = 0; i < binary.length; i++) bytes[i] = binary.charCodeAt(i);
    return bytes;
  }

  function toBase64(bytes) {
    if (bytes.toBase64) return bytes.toBase64();
    var parts = [];
    for (var i = 0; i < bytes.length; i += 32768) {
      parts.push(String.fromCharCode.apply(null, bytes.subarray(i, i + 32768)));
    }
    return btoa(parts.join(""));
  }

  function gunzip(encoded) {
    var stream = new Blob([fromBase64(encoded)]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new Response(stream).arrayBuffer().then(function (buffer) { return new Uint8Array(buffer); });
  }

  // [u64 metadata size][metadata][each buffer at the next multiple of 8], as viser writes it.
  function inner(index) {
    var ready = shared ? Promise.resolve(shared) : gunzip(text("pack-buffers")).then(function (bytes) {
      shared = bytes;
      starts = [0];
      data.pack.lengths.forEach(function (length, k) { starts.push(starts[k] + length); });
      return bytes;
    });
    var step = data.pack.steps[index];
    return ready.then(function () { return gunzip(text("pack-metadata-" + step.metadata)); }).then(function (meta) {
      var ids = step.buffers;
      var size = 8 + meta.length;
      ids.forEach(function (id) { size += (8 - size % 8) % 8 + data.pack.lengths[id]; });
      var out = new Uint8Array(size);
      new DataView(out.buffer).setBigUint64(0, BigInt(meta.length), true);
      out.set(meta, 8);
      var at = 8 + meta.length;
      ids.forEach(function (id) {
        at += (8 - at % 8) % 8;
        out.set(shared.subarray(starts[id], starts[id + 1]), at);
        at += data.pack.lengths[id];
      });
      return out;
    });
  }

  // A .viser file: [u64 inner size] then one zstd frame; here of raw (stored) blocks.
  function viserFile(bytes) {
    var blocks = Math.max(1, Math.ceil(bytes.length / BLOCK));
    var out = new Uint8Array(21 + 3 * blocks + bytes.length);
    var view = new DataView(out.buffer);
    view.setBigUint64(0, BigInt(bytes.length), true);
    view.setUint32(8, 0xFD2FB528, true);  // zstd magic number
    out[12] = 0xE0;  // frame header: single segment, 8-byte content size, no checksum
    view.setBigUint64(13, BigInt(bytes.length), true);
    var at = 21;
    for (var b = 0; b < blocks; b++) {
      var start = b * BLOCK;
      var length = Math.min(BLOCK, bytes.length - start);
      var header = length * 8 + (b === blocks - 1 ? 1 : 0);  // block type 0: raw
      out[at] = header & 255;
      out[at + 1] = (header >> 8) & 255;
      out[at + 2] = (header >> 16) & 255;
      out.set(bytes.subarray(start, start + length), at + 3);
      at += 3 + length;
    }
    return out;
  }

  function embedded(index) {
    if (client === null) client = JSON.parse(text("viewer-client"));
    return inner(index).then(function (bytes) {
      var at = client.indexOf("</head>");
      return client.slice(0, at) + '<script>window.__VISER_EMBED_DATA__="' + toBase64(viserFile(bytes)) +
        '";window.__VISER_EMBED_CONFIG__={darkMode:false};<\/script>' + client.slice(at);
    });
  }

  // For checking an export: step i's recording as the page rebuilds it (decompressed).
  window.ribcageExport = { recording: inner };

  // --- navigation ---
  function show(index, initial) {
    index = Math.max(0, Math.min(data.steps.length - 1, index));
    if (index === current) return;
    current = index;
    sections.forEach(function (section, k) { section.hidden = k !== index; });
    links.forEach(function (link, k) {
      if (k === index) link.setAttribute("aria-current", "step"); else link.removeAttribute("aria-current");
    });
    position.textContent = "Step " + (index + 1) + " of " + data.steps.length;
    previous.disabled = index === 0;
    next.disabled = index === data.steps.length - 1;
    frame.title = "3-D view for step " + (index + 1) + ": " + data.steps[index].title;
    if (data.mode === "single") {
      embedded(index).then(function (page) {
        if (current === index) frame.srcdoc = page;  // a later click may have moved on
      }, function (error) {
        note.textContent = "This browser could not unpack the 3-D view (" + error + "). " +
          "Use a current Chrome, Edge, Firefox or Safari.";
        note.hidden = false;
      });
    } else {
      frame.src = data.viewer + "?playbackPath=" + encodeURIComponent(data.steps[index].recording);
    }
    document.body.setAttribute("data-step", String(index + 1));
    // Not on the first call: a fragment set while the page loads makes the browser scroll to it.
    if (!initial && location.hash !== "#step-" + (index + 1)) {
      history.replaceState(null, "", "#step-" + (index + 1));
    }
  }

  function fromHash() {
    var match = /^#step-(\d+)$/.exec(location.hash);
    return match ? parseInt(match[1], 10) - 1 : 0;
  }

  links.forEach(function (link, k) {
    link.addEventListener("click", function (event) { event.preventDefault(); show(k); });
  });
  previous.addEventListener("click", function () { show(current - 1); });
  next.addEventListener("click", function () { show(current + 1); });
  window.addEventListener("hashchange", function () { show(fromHash()); });
  document.addEventListener("keydown", function (event) {
    var tag = (event.target && event.target.tagName) || "";
    if (tag === "INPUT" || tag === "TEXTAREA" || tag === "SELECT") return;
    if (event.key === "ArrowRight" || event.key === "PageDown") show(current + 1);
    if (event.key === "ArrowLeft" || event.key === "PageUp") show(current - 1);
  });
  document.getElementById("controls").hidden = false;
  if (data.mode === "folder" && location.protocol === "file:") note.hidden = false;
  show(fromHash(), true);
})();
"""


def _json_for_html(value) -> str:
    # Inside <script type="application/json"> only "</" could end the element; escaping <, > and &
    # as \u sequences keeps the JSON identical to JSON.parse and inert to the HTML parser.
    text = json.dumps(value, ensure_ascii=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _base64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _escape(text: object) -> str:
    return html.escape(str(text), quote=True)


def _quiz_html(quiz: PageQuiz) -> str:
    parts = ['<div class="quiz">', "<h3>Check yourself</h3>", render_markdown(quiz.question)]
    if quiz.note:
        parts.append(f'<p class="quiz-note">{_escape(quiz.note)}</p>')
    if quiz.choices:
        parts.append('<ol type="A">' + "".join(f"<li>{_escape(c)}</li>" for c in quiz.choices) + "</ol>")
    if quiz.answer or quiz.explanation:
        parts.append("<details><summary>Show the answer</summary>")
        if quiz.answer:
            parts.append(f"<p><strong>Answer:</strong> {_escape(quiz.answer)}</p>")
        if quiz.explanation:
            parts.append(render_markdown(quiz.explanation))
        parts.append("</details>")
    parts.append("</div>")
    return "\n".join(parts)


def _step_html(number: int, step: PageStep) -> str:
    parts = [
        f'<section class="step" id="step-{number}" aria-labelledby="step-{number}-title">',
        f'<h2 id="step-{number}-title">{number}. {_escape(step.title)}</h2>',
        render_markdown(step.text),
    ]
    if step.facts:
        parts.append('<ul class="facts">' + "".join(f"<li>{_escape(f)}</li>" for f in step.facts) + "</ul>")
    if step.quiz is not None:
        parts.append(_quiz_html(step.quiz))
    parts.append("</section>")
    return "\n".join(parts)


def render_page(
    *,
    title: str,
    steps: list[PageStep],
    mode: str,
    single_file: str,
    audience: str = "",
    language: str = "en",
    sources: tuple[str, ...] = (),
    client_page: str | None = None,
    pack: Pack | None = None,
) -> str:
    """The lesson page. ``mode`` "folder" plays files next to it; "single" needs ``client_page``
    (viser's client HTML) and ``pack`` (the steps' recordings, ``server.export_pack``) and is
    self-contained."""
    if mode not in ("folder", "single"):
        raise ValueError(f"mode={mode!r} is not one of ('folder', 'single')")
    if mode == "single" and (client_page is None or pack is None or len(pack.steps) != len(steps)):
        raise ValueError("a single-file page needs client_page and a pack with one recording per step")
    data = {
        "mode": mode,
        "viewer": "viewer.html",
        "pack": None
        if pack is None
        else {
            "lengths": list(pack.lengths),
            "steps": [{"metadata": st.metadata, "buffers": list(st.buffers)} for st in pack.steps],
        },
        "steps": [
            {"title": s.title, "recording": s.recording, "seconds": s.seconds, "camera": s.camera}
            for s in steps
        ],
    }
    navigation = "".join(
        f'<li><a href="#step-{i}" data-step="{i}">{i}. {_escape(s.title)}</a></li>'
        for i, s in enumerate(steps, start=1)
    )
    subtitle = " · ".join(
        part for part in (f"For {audience}" if audience else "", f"{len(steps)} steps") if part
    )
    note = (
        "This page was opened as a file, so it cannot load its recordings. Open "
        f'<a href="{_escape(single_file)}">{_escape(single_file)}</a> instead (it works from a file), or '
        "serve this folder with any web server, e.g. <code>python3 -m http.server</code>."
    )
    body = [
        "<!doctype html>",
        f'<html lang="{_escape(language)}">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        # Without an icon of its own the browser asks the server for /favicon.ico.
        '<link rel="icon" href="data:,">',
        f"<title>{_escape(title)} · Ribcage</title>",
        f"<style>{_STYLE}</style>",
        "</head>",
        "<body>",
        f"<header><h1>{_escape(title)}</h1><p>{_escape(subtitle)}</p></header>",
        '<div class="layout">',
        f'<nav aria-label="Steps"><ol id="step-list">{navigation}</ol></nav>',
        "<main>",
        '<div class="viewer"><iframe id="viewer" title="3-D view of the thorax"></iframe>',
        f'<p class="note" id="viewer-note" hidden>{note}</p></div>',
        (
            '<div class="controls" id="controls" hidden><button type="button" id="previous">← Previous</button>'
            '<span id="position" aria-live="polite"></span><button type="button" id="next">Next →</button></div>'
        ),
        *(_step_html(i, s) for i, s in enumerate(steps, start=1)),
        "</main>",
        "</div>",
        (
            "<footer><p>Drag the view to turn the thorax, scroll to zoom; the bar under it pauses, scrubs "
            "and changes the speed of the breath. Keys ← and → change step.</p>"
        ),
    ]
    if sources:
        body.append("<p>Sources: " + "; ".join(_escape(s) for s in sources) + "</p>")
    if mode == "folder":
        body.append(
            f"<p>A single-file copy of this lesson, for opening without a web server: "
            f'<a href="{_escape(single_file)}">{_escape(single_file)}</a>.</p>'
        )
    body.append("<p>Exported from Ribcage; the 3-D view is viser's recorded-scene player.</p></footer>")
    body.append(f'<script type="application/json" id="lesson-data">{_json_for_html(data)}</script>')
    if mode == "single":
        body.append(
            f'<script type="application/json" id="viewer-client">{_json_for_html(client_page)}</script>'
        )
        # Base64 has no "<": these blocks are inert text the script reads.
        body.append(f'<script type="text/plain" id="pack-buffers">{_base64(pack.buffers)}</script>')
        for i, metadata in enumerate(pack.metadata):
            body.append(f'<script type="text/plain" id="pack-metadata-{i}">{_base64(metadata)}</script>')
    body.append(f"<script>{_SCRIPT}</script>")
    body.append("</body>")
    body.append("</html>")
    return "\n".join(body) + "\n"

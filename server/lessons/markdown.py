"""Lesson text is markdown and nothing else: make any HTML, entity, image or script link in it inert.

viser's markdown widget renders raw HTML unsanitised (react-markdown with ``rehypeRawDom``, see
viser/client/src/Markdown.tsx) and, on the server, replaces every ``![alt](path)`` whose path does
not start with "http" by the file at that path read from disk (``_parse_markdown`` in
viser/_gui_handles.py). So before any lesson string reaches ``add_markdown`` it goes through
:func:`markdown_safe`, which keeps markdown formatting but:

* turns every ``<`` into ``&lt;`` and every ``&`` into ``&amp;``, so tags and entities are shown
  as typed (no tag can open without a raw ``<``);
* breaks every image (``![alt](...)``, wherever it points) by escaping its bracket, so it shows as
  text: the page must fetch nothing from the internet (issue 7), and viser's image pass, which would
  read the named file from the server's disk, no longer matches it;
* breaks every link and link definition whose destination is not ``http://``, ``https://`` or
  ``mailto:`` (``javascript:``, ``data:``, a file path) the same way. A web link stays: it fetches
  nothing until a reader chooses to follow it.

Code spans and code blocks are escaped like everything else: lessons have no use for code, and
telling code from prose exactly as the browser's parser does is where escapers go wrong. (A ``<``
in code therefore shows as ``&lt;``.)

:func:`markdown_problems` finds the same things for the validator, so an author hears about them
from ``ribcage lesson check`` instead of seeing them shown as text.
"""

from __future__ import annotations

import re

__all__ = ["SAFE_LINK_PREFIXES", "markdown_problems", "markdown_safe"]

SAFE_LINK_PREFIXES: tuple[str, ...] = ("http://", "https://", "mailto:")
_SAFE = "|".join(re.escape(prefix) for prefix in SAFE_LINK_PREFIXES)

# CommonMark allows spaces and one line break between "(" or "]:" and the destination.
_UNSAFE_INLINE = re.compile(rf"\]\((?!\s*(?:{_SAFE}))", re.IGNORECASE)
_UNSAFE_DEFINITION = re.compile(rf"\]:(?![ \t]*\n?[ \t]*(?:{_SAFE}))", re.IGNORECASE)

# "![" opens an image whatever follows; escaping the bracket leaves a literal "![".
_IMAGE_OPENER = "!["
# For messages: the image as written, up to a sensible length (inline or reference form).
_IMAGE = re.compile(r"!\[[^\]\n]{0,60}\](?:\([^)\n]{0,80}\)?|\[[^\]\n]{0,40}\])?")
_TAG = re.compile(r"<[A-Za-z!?/][^<>\n]{0,40}>?")
_ENTITY = re.compile(r"&(?:#[0-9]{1,7}|#[xX][0-9A-Fa-f]{1,6}|[A-Za-z][A-Za-z0-9]{1,31});")
_INLINE_DESTINATION = re.compile(r"\]\(\s*(\S{0,60})")
# For messages only a line that starts like a definition counts ("[label]: destination"), so prose
# such as "ratio [FEV1/FVC]: 0.8" is not reported (markdown_safe still escapes it, harmlessly).
_DEFINITION_LINE = re.compile(r"^[ \t>]{0,6}\[[^\]\n^][^\]\n]*\]:[ \t]*\n?[ \t]*(\S{0,60})", re.MULTILINE)


def markdown_safe(text: str) -> str:
    """``text`` with its markdown formatting kept and all HTML, entities, images and non-web links
    inert.

    Apply it once, to the text exactly as written (a second pass would show "&amp;amp;").
    """
    text = text.replace(_IMAGE_OPENER, "!\\[")
    text = _UNSAFE_INLINE.sub(r"]\\(", text)
    text = _UNSAFE_DEFINITION.sub(r"\\]:", text)
    return text.replace("&", "&amp;").replace("<", "&lt;")


def markdown_problems(text: str) -> list[str]:
    """Why parts of ``text`` would not show as the author meant, one message per finding."""
    problems = []
    images = [match.span() for match in _IMAGE.finditer(text)]
    for start, end in images:
        problems.append(
            f"image {text[start:end]!r} is not shown: the viewer shows no pictures, so that the page "
            f"fetches nothing from the internet and reads no files; describe it in words or show it "
            f"in the 3-D view"
        )
    for match in _TAG.finditer(text):
        problems.append(
            f"HTML {match.group(0)!r} is not rendered, the viewer shows it as text; write markdown instead "
            f"(**bold**, *italic*, - lists)"
        )
    for match in _ENTITY.finditer(text):
        problems.append(f"entity {match.group(0)!r} is shown as typed; write the character itself")
    destinations = [
        _without_closing_paren(_INLINE_DESTINATION.match(text, m.start()).group(1))
        for m in _UNSAFE_INLINE.finditer(text)
        if not any(start <= m.start() < end for start, end in images)  # reported as an image
    ]
    destinations += [
        m.group(1)
        for m in _DEFINITION_LINE.finditer(text)
        if not m.group(1).lower().startswith(SAFE_LINK_PREFIXES)
    ]
    for destination in destinations:
        problems.append(
            f"link to {destination!r} is shown as text; only links starting "
            f"{', '.join(SAFE_LINK_PREFIXES[:-1])} or {SAFE_LINK_PREFIXES[-1]} work"
        )
    return problems


def _without_closing_paren(destination: str) -> str:
    """'javascript:alert(1))' -> 'javascript:alert(1)': the link's own ")" is not part of it."""
    while destination.endswith(")") and destination.count(")") > destination.count("("):
        destination = destination[:-1]
    return destination

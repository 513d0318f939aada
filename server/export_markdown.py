"""A small markdown-to-HTML renderer for lesson text in exported pages, safe by construction.

Every character of the source is HTML-escaped before any markdown is recognised, and the only tags
in the output are the fixed ones written here (``p``, ``h3``-``h6``, ``ul``/``ol``/``li``,
``blockquote``, ``pre``/``code``, ``strong``, ``em``), none with attributes. So no HTML, script or
URL in a lesson can reach the page as markup: ``<script>`` comes out as the text ``<script>``.
Links are shown as their text followed by the address in brackets, never as anchors: an exported
lesson must not send a reader off the page it was saved with.

The subset: paragraphs, ATX headings (demoted below the step's own heading), ``-``/``*``/``+``
and numbered lists (one level), ``>`` quotes, fenced code blocks, inline code, bold and italics.
"""

from __future__ import annotations

import html
import re

__all__ = ["render_markdown"]

_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_BULLET = re.compile(r"^\s{0,3}[-*+]\s+(.*)$")
_NUMBERED = re.compile(r"^\s{0,3}\d{1,9}[.)]\s+(.*)$")
_QUOTE = re.compile(r"^\s{0,3}>\s?(.*)$")
_FENCE = re.compile(r"^\s{0,3}(```|~~~)")
# Inline patterns run on already-escaped text, so their captures can hold no markup.
_LINK = re.compile(r"\[([^\]\n]+)\]\(([^()\s]+)\)")
_STRONG = re.compile(r"\*\*(?=\S)(.+?)(?<=\S)\*\*|__(?=\S)(.+?)(?<=\S)__")
_EMPHASIS = re.compile(r"\*(?=\S)(.+?)(?<=\S)\*|(?<![A-Za-z0-9])_(?=\S)(.+?)(?<=\S)_(?![A-Za-z0-9])")
# The step title is the page's h2, so a lesson's "#" becomes h3.
_HEADING_OFFSET = 2


def _inline(text: str) -> str:
    parts = text.split("`")
    if len(parts) % 2 == 0:
        # An unmatched backtick is a literal one, not the start of code.
        tail = parts.pop()
        parts[-1] += "`" + tail
    out = []
    for index, part in enumerate(parts):
        escaped = html.escape(part, quote=True)
        if index % 2:
            out.append(f"<code>{escaped}</code>")
            continue
        escaped = _LINK.sub(lambda m: f"{m.group(1)} ({m.group(2)})", escaped)
        escaped = _STRONG.sub(lambda m: f"<strong>{m.group(1) or m.group(2)}</strong>", escaped)
        escaped = _EMPHASIS.sub(lambda m: f"<em>{m.group(1) or m.group(2)}</em>", escaped)
        out.append(escaped)
    return "".join(out)


def render_markdown(source: str) -> str:
    """HTML for ``source``; see the module docstring for the subset and the safety argument."""
    lines = str(source).replace("\r\n", "\n").replace("\r", "\n").split("\n")
    blocks: list[str] = []
    paragraph: list[str] = []
    items: list[str] = []
    list_tag = ""
    quote: list[str] = []

    def close_paragraph() -> None:
        if paragraph:
            blocks.append("<p>" + _inline(" ".join(line.strip() for line in paragraph)) + "</p>")
            paragraph.clear()

    def close_list() -> None:
        nonlocal list_tag
        if items:
            body = "".join(f"<li>{_inline(item)}</li>" for item in items)
            blocks.append(f"<{list_tag}>{body}</{list_tag}>")
            items.clear()
        list_tag = ""

    def close_quote() -> None:
        if quote:
            inner = render_markdown("\n".join(quote))
            blocks.append(f"<blockquote>{inner}</blockquote>")
            quote.clear()

    def close_all() -> None:
        close_paragraph()
        close_list()
        close_quote()

    index = 0
    while index < len(lines):
        line = lines[index]
        index += 1
        fence = _FENCE.match(line)
        if fence:
            close_all()
            code = []
            while index < len(lines) and not lines[index].lstrip().startswith(fence.group(1)):
                code.append(lines[index])
                index += 1
            index += 1  # the closing fence (or the end of the text)
            blocks.append("<pre><code>" + html.escape("\n".join(code), quote=True) + "</code></pre>")
            continue
        quoted = _QUOTE.match(line)
        if quoted:
            close_paragraph()
            close_list()
            quote.append(quoted.group(1))
            continue
        close_quote()
        if not line.strip():
            close_paragraph()
            close_list()
            continue
        heading = _HEADING.match(line)
        if heading:
            close_all()
            level = min(len(heading.group(1)) + _HEADING_OFFSET, 6)
            blocks.append(f"<h{level}>{_inline(heading.group(2))}</h{level}>")
            continue
        for pattern, tag in ((_BULLET, "ul"), (_NUMBERED, "ol")):
            item = pattern.match(line)
            if item:
                close_paragraph()
                if list_tag and list_tag != tag:
                    close_list()
                list_tag = tag
                items.append(item.group(1))
                break
        else:
            if items and line.startswith((" ", "\t")):
                items[-1] += " " + line.strip()  # a wrapped list item
                continue
            close_list()
            paragraph.append(line)
    close_all()
    return "\n".join(blocks)

"""markdown_safe: lesson markdown keeps its formatting, but HTML, entities, images and non-web links
come out inert, checked against exact strings, a CommonMark renderer and viser's own server-side image
pass."""

from __future__ import annotations

from html.parser import HTMLParser

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from markdown_it import MarkdownIt
from viser._gui_handles import _parse_markdown

from server.lessons import markdown_problems, markdown_safe


@pytest.mark.parametrize(
    ("text", "safe"),
    [
        ("<script>alert(1)</script>", "&lt;script>alert(1)&lt;/script>"),
        ('<img src=x onerror="alert(1)">', '&lt;img src=x onerror="alert(1)">'),
        ("[click](javascript:alert(1))", "[click]\\(javascript:alert(1))"),
        ("[click](JavaScript:alert(1))", "[click]\\(JavaScript:alert(1))"),
        ("[click](\njavascript:alert(1))", "[click]\\(\njavascript:alert(1))"),
        ("[click](<javascript:alert(1)>)", "[click]\\(&lt;javascript:alert(1)>)"),
        ("[click](data:text/html,hi)", "[click]\\(data:text/html,hi)"),
        ("<javascript:alert(1)>", "&lt;javascript:alert(1)>"),
        ("[x]: javascript:alert(1)\n\n[y][x]", "[x\\]: javascript:alert(1)\n\n[y][x]"),
        ("![x](/etc/passwd.png)", "!\\[x]\\(/etc/passwd.png)"),
        # A web image would make the page fetch from the internet (issue 7): no image is shown.
        ("![figure](https://example.org/spirogram.png)", "!\\[figure](https://example.org/spirogram.png)"),
        (
            "![figure][s]\n\n[s]: https://example.org/s.png",
            "!\\[figure][s]\n\n[s]: https://example.org/s.png",
        ),
        ("&lt;b&gt; &#60;", "&amp;lt;b&amp;gt; &amp;#60;"),
        ("`<b>`", "`&lt;b>`"),
    ],
)
def test_html_entities_and_script_links_become_text(text, safe):
    assert markdown_safe(text) == safe


@pytest.mark.parametrize(
    "text",
    [
        "**Bold**, *italic* and a list:\n\n- one\n- two\n\n| a | b |\n|---|---|\n| 1 | 2 |",
        "[West](https://example.org/west) and [mail](mailto:teacher@example.org)",
        "> A quotation, and a pressure > 5 cmH2O.",
    ],
)
def test_markdown_and_web_links_are_kept(text):
    assert markdown_safe(text) == text


def _renderer() -> MarkdownIt:
    # Raw HTML on and every link allowed, as in viser's client (rehypeRawDom, data: passed through),
    # so only markdown_safe stands between the text and the page.
    renderer = MarkdownIt("commonmark", {"html": True}).enable(["table", "strikethrough"])
    renderer.validateLink = lambda url: True
    return renderer


_MARKDOWN_TAGS = {
    "p",
    "em",
    "strong",
    "a",
    "code",
    "pre",
    "ul",
    "ol",
    "li",
    "blockquote",
    "hr",
    "br",
    "s",
    "h1",
    "h2",
    "h3",
    "h4",
    "h5",
    "h6",
    "table",
    "thead",
    "tbody",
    "tr",
    "th",
    "td",
}
_SAFE_URL_STARTS = ("http://", "https://", "mailto:")


class _TagCollector(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def _rendered_tags(text: str) -> list[tuple[str, dict]]:
    collector = _TagCollector()
    collector.feed(_renderer().render(text))
    return collector.tags


def test_the_renderer_would_run_the_unescaped_script():
    # The property below is only meaningful if the renderer passes raw HTML and script links through.
    assert ("script", {}) in _rendered_tags("<script>alert(1)</script>")
    assert ("a", {"href": "javascript:alert(1)"}) in _rendered_tags("[x](javascript:alert(1))")


_TOKENS = st.sampled_from(
    [
        "<",
        ">",
        "&",
        "[",
        "]",
        "(",
        ")",
        "!",
        ":",
        "\\",
        "`",
        "\n",
        " ",
        "\t",
        '"',
        "'",
        "=",
        "#",
        ";",
        "*",
        "x",
        "script",
        "img",
        "a href=",
        "onerror=",
        "javascript:",
        "data:",
        "https://",
        "mailto:",
        "lt",
        "amp",
        "/etc/passwd",
        "-",
        "|",
    ]
)


@settings(max_examples=400, deadline=None)
@given(st.lists(_TOKENS, max_size=40).map("".join))
def test_no_text_renders_to_html_beyond_markdown_or_a_non_web_link(text):
    # "img" is not among the allowed tags: no text may render a picture, wherever it points.
    for tag, attrs in _rendered_tags(markdown_safe(text)):
        assert tag in _MARKDOWN_TAGS, (text, tag)
        assert not any(name.startswith("on") for name in attrs), (text, attrs)
        for name in ("href", "src"):
            if name in attrs:
                assert attrs[name].lower().startswith(_SAFE_URL_STARTS), (text, attrs)


def test_viser_reads_no_file_named_in_safe_markdown(tmp_path):
    # viser's add_markdown replaces ![..](path) by the image file at that path, read on the server.
    import numpy as np
    from PIL import Image

    picture = tmp_path / "secret.png"
    Image.fromarray(np.zeros((2, 2, 3), dtype=np.uint8)).save(picture)
    text = f"![leak]({picture})"
    assert "data:image/png;base64," in _parse_markdown(text, tmp_path)  # what would happen unescaped
    assert _parse_markdown(markdown_safe(text), tmp_path) == markdown_safe(text)


def test_problems_name_each_tag_entity_and_link():
    assert markdown_problems("Fine **text** with a < b and [a link](https://example.org).") == []
    assert markdown_problems("<b>x</b> &amp; [y](file.html)\n[z]: javascript:go()") == [
        (
            "HTML '<b>' is not rendered, the viewer shows it as text; write markdown instead "
            "(**bold**, *italic*, - lists)"
        ),
        (
            "HTML '</b>' is not rendered, the viewer shows it as text; write markdown instead "
            "(**bold**, *italic*, - lists)"
        ),
        "entity '&amp;' is shown as typed; write the character itself",
        "link to 'file.html' is shown as text; only links starting http://, https:// or mailto: work",
        "link to 'javascript:go()' is shown as text; only links starting http://, https:// or mailto: work",
    ]


def test_problems_name_each_image_once():
    message = (
        "is not shown: the viewer shows no pictures, so that the page fetches nothing from the "
        "internet and reads no files; describe it in words or show it in the 3-D view"
    )
    assert markdown_problems("A figure: ![spirogram](https://example.org/s.png) and ![x](local.png)") == [
        f"image '![spirogram](https://example.org/s.png)' {message}",
        f"image '![x](local.png)' {message}",
    ]


def test_the_image_renderer_would_show_a_web_image_unescaped():
    assert ("img", {"src": "https://example.org/s.png", "alt": "s"}) in _rendered_tags(
        "![s](https://example.org/s.png)"
    )
    safe = markdown_safe("![s](https://example.org/s.png)")
    assert not any(tag == "img" for tag, _ in _rendered_tags(safe))


def test_prose_with_a_bracket_and_colon_is_not_reported():
    assert markdown_problems("The ratio [FEV1/FVC]: about 0.8.") == []

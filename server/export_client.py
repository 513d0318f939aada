"""viser's prebuilt browser client, taken from the installed wheel and made safe to use offline.

The wheel ships the whole client as one page, ``viser/client/build/index.html``: a small loader
script whose ``data-p`` attribute holds the stylesheet and the application, zstd-compressed and
written in an 88-character alphabet (``data-ss``/``data-cs`` are the two parts' sizes). The page is
copied, never rebuilt and never downloaded.

One thing in it would reach the network: three.js's Draco loader is configured to fetch its decoder
from ``https://www.gstatic.com/draco/``. It runs only for Draco-compressed GLB files, which Ribcage
never sends, but an offline page should not be able to fetch anything at all, so
:func:`offline_client_html` rewrites that address to a relative one (which simply does not exist in
an export). The page keeps working otherwise byte for byte; ``tests/test_export.py`` unpacks it and
checks that no remote address a browser could fetch is left.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

import zstandard

__all__ = [
    "REMOTE_DRACO_DECODERS",
    "ClientBundle",
    "client_html",
    "offline_client_html",
    "unpack_bundle",
]

REMOTE_DRACO_DECODERS = "https://www.gstatic.com/draco/v1/decoders/"
LOCAL_DRACO_DECODERS = "draco-decoders-not-included/"
_ALPHABET = "!#$%()*+,-./0123456789:;=?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_abcdefghijklmnopqrstuvwxyz{|}~"
_DIGIT = {character: value for value, character in enumerate(_ALPHABET)}
_LOADER = re.compile(r'<script data-p="([^"]*)" data-ss="(\d+)" data-cs="(\d+)">')


class ClientBundle:
    """The stylesheet and the application inside the client page."""

    def __init__(self, css: str, js: str) -> None:
        self.css, self.js = css, js


def client_html() -> str:
    """The client page exactly as the installed viser wheel ships it."""
    import viser

    path = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
    if not path.is_file():
        raise FileNotFoundError(
            f"viser's prebuilt client is missing ({path}); reinstall viser==1.1.1 from its wheel"
        )
    return path.read_text(encoding="utf-8")


def _decode(text: str) -> bytes:
    whole, rest = divmod(len(text), 5)
    out = bytearray()
    for start in range(0, whole * 5, 5):
        value = 0
        for character in text[start : start + 5]:
            value = value * 88 + _DIGIT[character]
        out += value.to_bytes(4, "big")
    if rest:
        value = 0
        for character in text[whole * 5 :]:
            value = value * 88 + _DIGIT[character]
        out += value.to_bytes(rest - 1, "big")
    return bytes(out)


def _encode(data: bytes) -> str:
    # The inverse of the loader's decoder: 4 bytes per 5 digits, a short tail of n bytes in n + 1.
    out = []
    whole, rest = divmod(len(data), 4)
    for start in range(0, whole * 4, 4):
        out.append(_digits(int.from_bytes(data[start : start + 4], "big"), 5))
    if rest:
        out.append(_digits(int.from_bytes(data[whole * 4 :], "big"), rest + 1))
    return "".join(out)


def _digits(value: int, count: int) -> str:
    digits = []
    for _ in range(count):
        value, digit = divmod(value, 88)
        digits.append(_ALPHABET[digit])
    return "".join(reversed(digits))


def unpack_bundle(page: str) -> ClientBundle:
    """The stylesheet and application code packed into a client page."""
    match = _LOADER.search(page)
    if match is None:
        raise ValueError("this is not viser 1.1.1's packed client page (no data-p loader script)")
    css_size, js_size = int(match.group(2)), int(match.group(3))
    payload = zstandard.ZstdDecompressor().decompress(
        _decode(match.group(1)), max_output_size=css_size + js_size
    )
    if len(payload) != css_size + js_size:
        raise ValueError("the client page's packed payload does not match its declared sizes")
    return ClientBundle(payload[:css_size].decode("utf-8"), payload[css_size:].decode("utf-8"))


def _repack(page: str, bundle: ClientBundle) -> str:
    match = _LOADER.search(page)
    css, js = bundle.css.encode("utf-8"), bundle.js.encode("utf-8")
    packed = _encode(zstandard.ZstdCompressor(level=19).compress(css + js))
    loader = f'<script data-p="{packed}" data-ss="{len(css)}" data-cs="{len(js)}">'
    return page[: match.start()] + loader + page[match.end() :]


@lru_cache(maxsize=1)
def offline_client_html() -> str:
    """The client page with its one remote fetch address made local (see the module docstring)."""
    page = client_html()
    bundle = unpack_bundle(page)
    if REMOTE_DRACO_DECODERS not in bundle.js:
        return page  # a client without the Draco default needs no change
    patched = ClientBundle(bundle.css, bundle.js.replace(REMOTE_DRACO_DECODERS, LOCAL_DRACO_DECODERS))
    return _repack(page, patched)

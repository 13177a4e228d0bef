"""Text from a log, made safe where it leaves pcavoid: for a terminal, and for a spreadsheet;
and the few text helpers every layer shares (one-line errors, listings, a terminal table).

Topic, frame, schema and type names, and file paths, are whatever the log (or the file system)
holds. :func:`printable` is applied where such text is printed (tables, summary headers,
warnings, notes and errors), never in the readers: the data stay as recorded.
:func:`spreadsheet_safe` is applied to the text cells of the CSV files only.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Final

#: Characters a terminal may act on, or that change how a line reads: C0 controls, DEL and C1
#: controls (escape sequences, carriage return, newline, bell); the line and paragraph
#: separators U+2028 and U+2029; the bidirectional controls (U+061C, U+200E, U+200F,
#: U+202A-U+202E, U+2066-U+2069), which reorder what follows; and lone surrogates (a file name
#: that is not UTF-8), which cannot be written to a UTF-8 terminal at all.
UNSAFE: Final = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028-\u202e\u2066-\u2069\ud800-\udfff]")

_SHORT: Final = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape(match: re.Match[str]) -> str:
    ch = match.group()
    short = _SHORT.get(ch)
    if short is not None:
        return short
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object) -> str:
    """``text`` with every character of :data:`UNSAFE` written as an escape (``\\x1b``, ``\\n``,
    ``\\u2028``), so that it prints as one inert line; any other text is returned unchanged."""
    s = str(text)
    return UNSAFE.sub(_escape, s) if UNSAFE.search(s) else s


#: A text cell starting with one of these is a formula to Excel, LibreOffice and Google Sheets
#: (OWASP, "CSV Injection").
FORMULA_START: Final = ("=", "+", "-", "@", "\t", "\r")


def spreadsheet_safe(text: str) -> str:
    """A text cell for a CSV file: one starting like a formula gets a leading ``'``, which
    spreadsheets show as text (OWASP's advice); any other text is returned unchanged."""
    return "'" + text if text.startswith(FORMULA_START) else text


#: Characters that ``str.splitlines`` (and JavaScript before ES2019) take for line breaks but
#: JSON lets a string hold raw; JSON Lines files write them as escapes (the value is the same).
_JSON_BREAKS: Final = {"\x85": "\\u0085", "\u2028": "\\u2028", "\u2029": "\\u2029"}


def json_lines_safe(text: str) -> str:
    """JSON text with U+0085, U+2028 and U+2029 escaped: every record stays on one line for any
    line splitter, and decodes to exactly the same value."""
    for ch, escape in _JSON_BREAKS.items():
        if ch in text:
            text = text.replace(ch, escape)
    return text


#: The longest error, warning or note line the command line prints, in characters: what a log,
#: a list or a library quotes is clipped (:func:`clip`) to fit (docs/bad-inputs.md).
MAX_LINE: Final = 1000


def clip(text: str, limit: int = 60) -> str:
    """``text`` cut to ``limit`` characters (``...`` at the end when cut)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def listing(names: list[str], limit: int = 10, width: int = 200) -> str:
    """``a, b, c`` of at most ``limit`` names, each cut at ``width`` characters, then ``and N
    more``: a message that names candidates stays short whatever the log holds."""
    shown = [n if len(n) <= width else n[: width - 3] + "..." for n in names[:limit]]
    more = len(names) - len(shown)
    return ", ".join(shown) + (f" and {more} more" if more > 0 else "")


def one_line(
    err: BaseException, lines: int | None = 1, limit: int | None = None, *, typed: bool = False
) -> str:
    """The first ``lines`` non-blank lines of an exception's text (``None``: all of them),
    stripped and joined by a space: a library's (often multi-line) error as part of one line;
    its type name when the text is blank. With ``limit``, cut to that many characters (``...``
    at the end when cut): a library may quote whatever a damaged file holds. ``typed`` puts the
    type's name first (``ValueError: ...``), as a failed task reports it."""
    found = [x.strip() for x in str(err).splitlines() if x.strip()]
    if not found:
        return type(err).__name__
    text = " ".join(found[:lines])
    text = text if limit is None or len(text) <= limit else text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if typed else text


def table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool] | None = None) -> str:
    """A space-aligned table for a terminal (no colour codes: output is often piped or logged),
    every header and cell :func:`printable`; ``right`` marks columns aligned right (numbers)."""
    right = list(right) if right is not None else [False] * len(headers)
    headers = [printable(h) for h in headers]
    rows = [[printable(c) for c in r] for r in rows]
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        pairs = zip(cells, widths, strict=True)
        out = [c.rjust(w) if right[i] else c.ljust(w) for i, (c, w) in enumerate(pairs)]
        return "  ".join(out).rstrip()

    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])

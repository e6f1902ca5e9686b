"""The one line model of the front end: where a line ends, so positions agree everywhere.

A position is reported by the parser (lark counts ``\\n`` only), rendered by the caret
frame (``str.splitlines``), used by the formatter to place comments and by the checker to
quote source text. If these disagreed — a file with ``\\r`` line endings is one line to
lark and many to ``splitlines`` — a diagnostic would point at the wrong text, and the
formatter would drop code (a comment ran to the end of the *file*).

The rule: a line ends at every break ``str.splitlines`` knows — ``\\n``, ``\\r\\n``
(one break), a lone ``\\r``, ``\\v``, ``\\f``, ``\\x1c``–``\\x1e``, U+0085, U+2028 and
U+2029. ``normalize_newlines`` turns each into ``\\n`` before anything is parsed, which
keeps every line number and column unchanged (a break only ever ends a line), so a
``line:col`` computed on the normalised text points at the same character in the text
as the user's editor splits it. A string literal cannot contain a raw line break of any
kind; ``\\n`` inside quotes is the escape.
"""

from __future__ import annotations

import re

LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
"""Every character ``str.splitlines`` ends a line at (``\\r\\n`` counts once)."""

_NOT_LF = re.compile("\r\n?|[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def normalize_newlines(text: str) -> str:
    """``text`` with every line break (see ``LINE_BREAKS``) written as ``\\n``.

    Idempotent, and the identity (the same object, no copy) on text that only uses ``\\n``,
    which is every file the formatter wrote."""
    if _NOT_LF.search(text) is None:
        return text
    return _NOT_LF.sub("\n", text)


def line_col(text: str, index: int) -> tuple[int, int]:
    """The 1-based (line, column) of ``text[index]`` under the line model above; ``text``
    need not be normalised. (Used for positions found before parsing, e.g. a NUL.)"""
    if 0 < index < len(text) and text[index] == "\n" and text[index - 1] == "\r":
        line, col = line_col(text, index - 1)  # the "\n" of a "\r\n" ends the same line
        return line, col + 1
    line = normalize_newlines(text[:index]).count("\n") + 1
    start = index
    while start > 0 and text[start - 1] not in LINE_BREAKS:
        start -= 1
    return line, index - start + 1

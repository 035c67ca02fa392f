"""Text reports fitted to a terminal of 100 columns: a longer line is wrapped at its spaces,
its continuation indented under the line's last column (a table's free-text column such as
"design", "notes"), or 4 columns under its own text when that column starts too far right."""

from __future__ import annotations

import re
import textwrap

WIDTH = 100
#: a continuation is indented under the last column only when that column starts this early
MAX_HANGING_INDENT = 48
_COLUMN_GAP = re.compile(r"\S( {2,})(?=\S)")


def fit_line(line: str, width: int = WIDTH) -> list[str]:
    """`line` as lines of at most `width` characters (a word longer than that stays whole)."""
    if len(line) <= width:
        return [line]
    own = len(line) - len(line.lstrip(" "))
    gaps = [m.end(1) for m in _COLUMN_GAP.finditer(line)]
    last = gaps[-1] if gaps else 0
    indent = last if 0 < last <= MAX_HANGING_INDENT else min(own + 4, MAX_HANGING_INDENT)
    return textwrap.wrap(
        line,
        width,
        subsequent_indent=" " * indent,
        break_long_words=False,
        break_on_hyphens=False,
    )


def fit(text: str, width: int = WIDTH) -> str:
    """Every line of `text` fitted to `width` columns (`fit_line`)."""
    return "\n".join(part for line in text.split("\n") for part in fit_line(line, width))

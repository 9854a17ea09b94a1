"""Reading the operator's text files line by line, in bounded memory.

A mission or parameter file is read one line at a time (never whole), each line at most
:data:`MAX_LINE_CHARS` characters, so that a huge or binary file costs no more memory than
one line and its reader can stop as soon as it has seen enough (a WPL file stops at the
vehicle's capacity + 1 items).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

MAX_LINE_CHARS = 4096
"""No line of a mission or parameter file is longer (a WPL item is ~100 characters)."""


def file_lines(
    path: Path | str, error: Callable[[str], Exception], max_line_chars: int = MAX_LINE_CHARS
) -> Iterator[tuple[int, str]]:
    """``(line number, line)`` of the UTF-8 text file ``path`` (1-based, newline removed).

    Raises ``error(message)`` naming the file (and the line) when it cannot be opened or
    decoded, or a line is longer than ``max_line_chars``."""
    try:
        handle = open(path, encoding="utf-8", newline=None)  # noqa: SIM115 - closed below
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    with handle:
        number = 0
        while True:
            number += 1
            try:
                line = handle.readline(max_line_chars + 1)
            except UnicodeDecodeError as exc:
                raise error(f"{path}:{number}: not UTF-8 text ({exc.reason})") from None
            except OSError as exc:
                raise error(f"{path}:{number}: cannot read: {exc.strerror or exc}") from None
            if not line:
                return
            if len(line) > max_line_chars and not line.endswith("\n"):
                raise error(f"{path}:{number}: line longer than {max_line_chars} characters")
            yield number, line.rstrip("\n")


def text_lines(text: str) -> Iterator[tuple[int, str]]:
    """``(line number, line)`` of ``text`` (1-based), as :func:`file_lines` gives them."""
    return enumerate(text.splitlines(), start=1)

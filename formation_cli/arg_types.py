"""Range-checked argparse types: every number on the command line is checked where it
enters, and a bad one is a usage error naming the flag (exit 2), never a traceback or a
silently accepted NaN, infinity or negative duration.

``argparse`` turns the ``ArgumentTypeError`` of these into
``formation sitl: error: argument --duration: -1 must be a finite number in (0, 1e+07]``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

MAX_DURATION_S = 1e7
"""Longest run (simulated or wall seconds, about 116 days)."""
MAX_SPEED = 1000.0
"""Fastest simulated/wall time factor asked of the SITL or a replay."""
MAX_SYSID = 254
"""Vehicle system ids are 1..254 (255 is the ground station's)."""
MAX_SEED = 2**63 - 1


def number(low: float, high: float, *, low_open: bool = False) -> Callable[[str], float]:
    """A finite float in [low, high] ((low, high] with ``low_open``)."""
    allowed = f"a finite number in {'(' if low_open else '['}{low:g}, {high:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        inside = low < value if low_open else low <= value
        if not (math.isfinite(value) and inside and value <= high):
            raise argparse.ArgumentTypeError(f"{text} must be {allowed}")
        return value

    parse.__name__ = "number"
    return parse


def integer(low: int, high: int) -> Callable[[str], int]:
    """A decimal integer in [low, high]."""

    def parse(text: str) -> int:
        stripped = text.strip()
        digits = stripped[1:] if stripped[:1] in "+-" else stripped
        if not (digits.isdecimal() and len(digits) <= 20):
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer")
        value = int(stripped)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} must be an integer in {low}..{high}")
        return value

    parse.__name__ = "integer"
    return parse


PORT = integer(1, 65535)
"""A UDP port."""
PORT_OR_OFF = integer(0, 65535)
"""A UDP port, 0 = off (or: any free one, as the flag says)."""
SYSID = integer(1, MAX_SYSID)
SEED = integer(0, MAX_SEED)
DURATION_S = number(0.0, MAX_DURATION_S, low_open=True)
"""A run's length, s: > 0."""
TIME_S = number(0.0, MAX_DURATION_S)
"""A moment of a run, s: >= 0."""
SPEED = number(0.0, MAX_SPEED, low_open=True)

"""What a number may hold: one :class:`Range` type for every bound the project checks.

The same type bounds the fields of inbound MAVLink messages (``firmware_model.mavlink.
envelope``), the ellipse (``firmware_model.ellipse``) and every number of a configuration
file (``firmware_model.config``), so a limit is written once and every reader of it
agrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """Finite values in [lo, hi] ((lo, hi] with ``low_open``), integral if ``integer``, one
    of ``choices`` when given, NaN too if ``nan_ok``; ``unit`` for the messages."""

    lo: float
    hi: float
    integer: bool = False
    nan_ok: bool = False
    choices: frozenset[float] = frozenset()
    low_open: bool = False
    unit: str = ""

    def admits(self, value: float) -> bool:
        if not self.lo <= value <= self.hi:  # (False for NaN)
            return self.nan_ok and value != value
        if self.low_open and value == self.lo:
            return False
        if self.integer and value != int(value):
            return False
        return not self.choices or value in self.choices

    def describe(self) -> str:
        """The allowed values, for a log line: ``finite in [-10, 10]``, ``one of 0, 1``."""
        if self.choices:
            text = "one of " + ", ".join(f"{c:g}" for c in sorted(self.choices))
        else:
            kind = "an integer" if self.integer else "finite"
            text = f"{kind} in {self.span()}"
        return text + (" or NaN" if self.nan_ok else "")

    def span(self) -> str:
        """``[lo, hi]`` or ``(lo, hi]``."""
        return f"{'(' if self.low_open else '['}{self.lo:g}, {self.hi:g}]"

    def problem(self, value: float) -> str | None:
        """Why ``value`` is not admitted (a sentence without the key), or None."""
        if self.admits(value):
            return None
        span = self.span() + (f" {self.unit}" if self.unit else "")
        if self.nan_ok and value != value:
            return None
        if not math.isfinite(value):
            return f"must be finite, got {value} (range {span})"
        if self.choices:
            allowed = ", ".join(f"{c:g}" for c in sorted(self.choices))
            return f"must be one of {allowed}, got {value:.6g}"
        if value < self.lo or (self.low_open and value == self.lo):
            bound = f"> {self.lo:g}" if self.low_open else f">= {self.lo:g}"
            bound = "positive" if bound == "> 0" else bound
            return f"must be {bound}, got {value:.6g} (range {span})"
        if value > self.hi:
            return f"must be <= {self.hi:g}, got {value:.6g} (range {span})"
        return f"must be an integer, got {value:.6g} (range {span})"

    def check(self, key: str, value: float) -> None:
        """Raise ``ValueError("<key>: <problem>")`` unless ``value`` is admitted."""
        problem = self.problem(value)
        if problem is not None:
            raise ValueError(f"{key}: {problem}")

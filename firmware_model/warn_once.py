"""Log a warning about one kind of dropped input once, then only count it.

Input that is dropped (a message type with no handler, a packet outside its envelope, an
unknown peer) is logged the first time each *kind* is seen, with what was wrong, and counted
afterwards, so the log names what is ignored without flooding (skybrush-server's dispatch
table does the same). Pure: no clock, no I/O beyond the ``logging`` call.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Hashable


class WarnOnce:
    """Per-kind counter that logs each kind's first occurrence.

    ``warn(kind, message, *args)`` logs ``message % args`` at WARNING the first time ``kind``
    is seen and counts every call; ``counts`` says how often each kind happened. The set of
    kinds remembered is bounded (``max_kinds``, ``"other"`` included): past it, new kinds
    are counted under ``"other"`` so an attacker cannot grow it.
    """

    def __init__(self, logger: logging.Logger, max_kinds: int = 256) -> None:
        self._log = logger
        self._max_kinds = max_kinds
        self.counts: Counter[Hashable] = Counter()

    def warn(self, kind: Hashable, message: str, *args: object) -> None:
        if kind not in self.counts and len(self.counts) >= self._max_kinds - 1:
            kind = "other"
        first = kind not in self.counts
        self.counts[kind] += 1
        if first:
            self._log.warning(message + " (logged once; later ones are counted)", *args)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

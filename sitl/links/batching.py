"""The bridge's batching: serial messages from the FC into datagrams (FC -> network only).

A :class:`Batcher` collects the messages that finished arriving over the UART and hands a
datagram of them to the radio when ``batch_max_messages`` are queued, when the next one
would make it exceed ``batch_max_bytes`` (it then goes first, alone), or when the timer of
``batch_flush_mode`` runs out: ``since_flush`` (mavesp8266: ``batch_timeout_ms`` after
the previous flush, so a message after an idle gap goes out at once), ``age`` (after the
batch's first message) or ``idle`` (DroneBridge: after its last message).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.links.profile import LinkProfile

Radio = Callable[[float, bytes, list[float]], None]
"""Where a datagram goes: (time it reaches the radio, payload, its messages' send times)."""


class Batcher:
    """The batching stage of one FC -> network link (module docstring)."""

    def __init__(self, profile: LinkProfile, radio: Radio) -> None:
        self._radio = radio
        self._max_messages = profile.batch_max_messages
        self._max_bytes = profile.batch_max_bytes
        self._timeout_s = profile.batch_timeout_ms * 1e-3
        self._mode = profile.batch_flush_mode
        self.parts: list[bytes] = []
        """The messages of the batch being built."""
        self._sent: list[float] = []
        self._bytes = 0
        self.deadline_s = math.inf
        """When the batch's timer runs out (inf while empty)."""
        self._last_flush = -math.inf

    def add(self, t: float, payload: bytes, sent_s: float) -> None:
        """Add a message that finished arriving over the UART at ``t``."""
        size = len(payload)
        if self.parts:
            if self.deadline_s <= t:
                self.flush(self.deadline_s)
            elif self._max_bytes and self._bytes + size > self._max_bytes:
                self.flush(t)
        if not self.parts:
            if self._mode == "since_flush":
                self.deadline_s = max(t, self._last_flush + self._timeout_s)
            else:
                self.deadline_s = t + self._timeout_s
        elif self._mode == "idle":
            self.deadline_s = t + self._timeout_s
        self.parts.append(payload)
        self._sent.append(sent_s)
        self._bytes += size
        if (
            len(self.parts) >= self._max_messages
            or (self._max_bytes and self._bytes >= self._max_bytes)
            or self.deadline_s <= t
        ):
            self.flush(t)

    def flush(self, t: float) -> None:
        """The batch as one datagram to the radio at ``t``."""
        payload = b"".join(self.parts)
        sent = self._sent
        self.parts = []
        self._sent = []
        self._bytes = 0
        self.deadline_s = math.inf
        self._last_flush = t
        self._radio(t, payload, sent)

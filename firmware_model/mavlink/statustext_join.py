"""Receiving STATUSTEXT: the chunks of a long text joined by ``id`` (MAVLink 2 extension).

A sender splits a text longer than 50 bytes into 50-byte chunks that share a non-zero
``id`` and count up in ``chunk_seq``; the chunk holding the terminating NUL (on the wire:
shorter than 50 bytes, possibly empty) is the last (``firmware_model.fc.statustext`` is the
FC's side). ``id`` 0 is a text of its own. :class:`StatusTextJoiner` returns each text once
it is complete; a lost chunk is left out of the joined text (as MAVProxy does), a text
whose last chunk never comes is forgotten after ``max_pending`` newer ones.
"""

from __future__ import annotations

from collections import OrderedDict

from . import Message

CHUNK_BYTES = 50


def _text(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    return raw.split("\x00", 1)[0]


class StatusTextJoiner:
    """Joins STATUSTEXT chunks per sender (system, component) and ``id``."""

    def __init__(self, max_pending: int = 8) -> None:
        self.max_pending = max_pending
        self._pending: OrderedDict[tuple[int, int, int], dict[int, str]] = OrderedDict()

    def add(self, msg: Message) -> str | None:
        """The whole text if ``msg`` completes one (a lone message always does), else None."""
        text = _text(msg.text)
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            return text
        key = (msg.get_srcSystem(), msg.get_srcComponent(), text_id)
        chunks = self._pending.setdefault(key, {})
        self._pending.move_to_end(key)
        chunks[int(getattr(msg, "chunk_seq", 0) or 0)] = text
        if len(text.encode("utf-8")) >= CHUNK_BYTES:
            while len(self._pending) > self.max_pending:
                self._pending.popitem(last=False)
            return None
        del self._pending[key]
        return "".join(chunks[seq] for seq in sorted(chunks))

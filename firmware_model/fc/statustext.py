"""STATUSTEXT with the MAVLink 2 chunking extension (``id``, ``chunk_seq``).

A text of at most 50 bytes (UTF-8) is one message with ``id`` 0. A longer one is split into
50-byte chunks sharing a non-zero ``id`` and numbered by ``chunk_seq``; receivers (MAVSDK,
MAVProxy, QGroundControl) join them until a chunk that holds a NUL, so when the text is a
multiple of 50 bytes an empty chunk ends it. At most ``MAX_CHUNKS`` chunks (200 bytes) are
sent; longer texts are cut. The ``id`` is derived from the text (CRC-32 mapped to 1..65535)
so the function stays pure and a seeded run's bytes stay reproducible.
"""

from __future__ import annotations

import zlib

from firmware_model.mavlink import Message, dialect

CHUNK_BYTES = 50
MAX_CHUNKS = 4


def statustext(text: str, severity: int = dialect.MAV_SEVERITY_WARNING) -> tuple[Message, ...]:
    """The STATUSTEXT message(s) that carry ``text`` at ``severity``."""
    data = text.encode("utf-8", "replace")[: CHUNK_BYTES * MAX_CHUNKS]
    if len(data) <= CHUNK_BYTES:
        return (dialect.MAVLink_statustext_message(severity, data, 0, 0),)
    text_id = zlib.crc32(data) % 0xFFFF + 1
    chunks = [data[i : i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)]
    if len(chunks[-1]) == CHUNK_BYTES:
        chunks.append(b"")  # the terminating NUL has to be in a chunk of its own
    return tuple(
        dialect.MAVLink_statustext_message(severity, chunk, text_id, seq)
        for seq, chunk in enumerate(chunks)
    )

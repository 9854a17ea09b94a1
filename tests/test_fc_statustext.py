"""STATUSTEXT chunking: one message up to 50 bytes, chunks with a shared id above."""

import pytest

from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram


def _joined(msgs: tuple) -> bytes:
    return b"".join(m.text.encode() if isinstance(m.text, str) else m.text for m in msgs)


@pytest.mark.parametrize(
    ("length", "chunks"),
    [(1, 1), (49, 1), (50, 1), (51, 2), (100, 3), (120, 3), (200, 5), (400, 5)],
)
def test_chunk_count_and_text(length: int, chunks: int) -> None:
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    msgs = statustext(text, dialect.MAV_SEVERITY_NOTICE)
    assert len(msgs) == chunks
    assert {m.severity for m in msgs} == {dialect.MAV_SEVERITY_NOTICE}
    assert [m.chunk_seq for m in msgs] == list(range(chunks))
    ids = {m.id for m in msgs}
    assert len(ids) == 1 and (ids == {0}) == (chunks == 1)
    assert _joined(msgs).rstrip(b"\0") == text.encode()[:200]


def test_chunks_round_trip_through_the_wire_and_end_with_a_short_chunk() -> None:
    mav = make_mav(1, 1)
    parser = make_mav(255, 190)
    msgs = statustext("x" * 100)
    decoded = [m for msg in msgs for m in parse_datagram(parser, encode(msg, mav))[0]]
    assert [len(m.text) for m in decoded] == [50, 50, 0]  # the empty chunk carries the NUL
    assert len({m.id for m in decoded}) == 1


def test_same_text_same_id_different_text_other_id() -> None:
    a, b = statustext("a" * 60), statustext("b" * 60)
    assert a[0].id == statustext("a" * 60)[0].id != b[0].id

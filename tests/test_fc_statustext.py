"""STATUSTEXT chunking: one message up to 50 bytes, chunks with a shared id above."""

import pytest

from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram
from firmware_model.mavlink.statustext_join import StatusTextJoiner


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


def _wire(msgs, sysid: int = 1) -> list:
    """``msgs`` sent by system ``sysid`` and parsed back, as a client sees them."""
    mav, parser = make_mav(sysid, 1), make_mav(255, 190)
    return [m for msg in msgs for m in parse_datagram(parser, encode(msg, mav))[0]]


@pytest.mark.parametrize("length", [1, 49, 50, 51, 100, 120, 200])
def test_joiner_returns_the_whole_text_at_its_last_chunk(length: int) -> None:
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    joiner = StatusTextJoiner()
    results = [joiner.add(m) for m in _wire(statustext(text))]
    assert results[-1] == text
    assert all(r is None for r in results[:-1])


def test_joiner_keeps_senders_and_ids_apart_and_leaves_out_a_lost_chunk() -> None:
    joiner = StatusTextJoiner()
    a, b = _wire(statustext("a" * 120), 1), _wire(statustext("b" * 70), 2)
    assert [joiner.add(m) for m in (a[0], b[0], a[1], b[1], a[2])] == [
        None, None, None, "b" * 70, "a" * 120,
    ]  # fmt: skip
    lost = _wire(statustext("c" * 60 + "d" * 60))
    assert joiner.add(lost[0]) is None and joiner.add(lost[2]) == "c" * 50 + "d" * 20


def test_joiner_forgets_texts_whose_end_never_came() -> None:
    joiner = StatusTextJoiner(max_pending=2)
    for k in range(5):
        joiner.add(_wire(statustext(f"{k}" * 80))[0])
    assert len(joiner._pending) == 2

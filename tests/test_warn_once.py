"""WarnOnce logs each kind once, counts every occurrence, and bounds its memory."""

from __future__ import annotations

import logging

from firmware_model.warn_once import WarnOnce


def test_each_kind_is_logged_once_and_counted(caplog) -> None:
    warner = WarnOnce(logging.getLogger("test.warn_once"))
    with caplog.at_level(logging.WARNING, logger="test.warn_once"):
        for _ in range(5):
            warner.warn("nan", "dropped %s", "NaN")
        warner.warn("inf", "dropped %s", "inf")
    assert [r.getMessage().split(" (")[0] for r in caplog.records] == [
        "dropped NaN",
        "dropped inf",
    ]
    assert warner.counts["nan"] == 5 and warner.total == 6


def test_kinds_past_the_bound_are_counted_as_other() -> None:
    warner = WarnOnce(logging.getLogger("test.warn_once"), max_kinds=3)
    for port in range(1000):
        warner.warn(("peer", port), "unknown peer %d", port)
    assert len(warner.counts) == 3
    assert warner.counts["other"] == 998

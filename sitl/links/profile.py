"""Link profiles: the parameters of one ESP32 bridge link direction, from TOML files.

A :class:`LinkProfile` is a flat table of numbers (docs/links.md lists every field and its
meaning); the shipped ones are ``sitl/profiles/*.toml`` (``ideal``, ``esp32``,
``esp32-powersave``, ``degraded``), loaded by name or by path with the project's
configuration loader (``firmware_model.config``): an unknown key (with the closest known
one), a value of the wrong type or out of its range raises ``ValueError`` naming the file
and the key. Every field has a range (a probability in [0, 1], any delay at most a minute,
rates and sizes capped), and the cross-field rules are checked on construction.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from firmware_model.config import (
    ConfigError,
    bounded,
    check_fields,
    choice,
    from_table,
    parse_toml,
    to_toml,
)

__all__ = [
    "LinkProfile",
    "jitter_quantile_ms",
    "load_profile",
    "override_profile",
    "profile_from_mapping",
    "profile_to_toml",
    "shipped_profiles",
]

MAX_DELAY_MS = 60_000.0
"""Any delay or timer of a profile: at most a minute."""
MAX_PROFILE_BYTES = 100_000
"""A profile is a flat table of ~35 keys; a larger file is refused unread."""
_LOW_IF_ON: dict[str, float] = {"radio_rate_mbps": 1e-3, "uart_baud": 300}
"""Rates that are 0 (off/unlimited) or at least this."""


@dataclass(frozen=True)
class LinkProfile:
    """Parameters of one link direction (times in ms or us, rates in Mbit/s or baud).

    Defaults are the neutral values (no delay, no loss, no cap); a field that a TOML
    profile omits takes its default.  Zero means "off/unlimited" where noted.
    """

    name: str = "custom"
    """Profile name (informational)."""
    description: str = ""
    """One-line human description (informational)."""

    base_latency_ms: float = bounded(0.0, MAX_DELAY_MS, 0.0)
    """Fixed one-way propagation/processing delay added to every datagram, ms."""
    jitter_median_ms: float = bounded(0.0, MAX_DELAY_MS, 0.0)
    """Median of the lognormal jitter body, ms (0 = no body jitter)."""
    jitter_log_sigma: float = bounded(0.0, 10.0, 0.0)
    """Shape of the lognormal jitter body: std-dev of ln(jitter), dimensionless."""
    tail_prob: float = bounded(0.0, 1.0, 0.0)
    """Probability that a datagram's jitter is drawn from the Pareto tail instead."""
    tail_scale_ms: float = bounded(0.0, MAX_DELAY_MS, 0.0)
    """Pareto tail scale x_m (its minimum value), ms."""
    tail_alpha: float = bounded(0.0, 100.0, 2.0, low_open=True)
    """Pareto tail shape alpha (smaller = heavier tail), dimensionless."""
    jitter_max_ms: float = bounded(0.0, MAX_DELAY_MS, 1000.0)
    """Jitter cap (MAC retry limit / AP buffer timeout), ms."""
    in_order: bool = True
    """If true, jitter never reorders: a datagram is not delivered before the
    previous one (head-of-line blocking, like a FIFO MAC).  Reordering then only
    comes from ``reorder_prob``."""

    powersave_dtim_interval_ms: float = bounded(0.0, 10_000.0, 0.0)
    """Modem power-save DTIM wake interval, ms (102.4 = 100 TU beacons, DTIM 1;
    0 = power save off)."""
    powersave_awake_window_ms: float = bounded(0.0, 10_000.0, 0.0)
    """How long the modem stays awake after each DTIM wake, ms."""
    powersave_miss_prob: float = bounded(0.0, 1.0, 0.0)
    """Probability the dozing station misses a DTIM wake and waits one more
    interval (applied repeatedly: geometric number of missed wakes)."""
    powersave_direction: str = choice("net_to_fc", "fc_to_net", "both", default="net_to_fc")
    """Which direction power save delays: ``net_to_fc`` (AP buffers frames for the
    dozing station; the usual case), ``fc_to_net`` or ``both``."""

    ge_p_good_to_bad: float = bounded(0.0, 1.0, 0.0)
    """Gilbert-Elliott probability of a good->bad transition, per datagram."""
    ge_r_bad_to_good: float = bounded(0.0, 1.0, 1.0)
    """Gilbert-Elliott probability of a bad->good transition, per datagram."""
    ge_loss_good: float = bounded(0.0, 1.0, 0.0)
    """Loss probability of a datagram in the good state."""
    ge_loss_bad: float = bounded(0.0, 1.0, 1.0)
    """Loss probability of a datagram in the bad state."""

    radio_rate_mbps: float = bounded(0.0, 100_000.0, 0.0)
    """Radio serialisation rate, Mbit/s (0 = infinite)."""
    airtime_overhead_us: float = bounded(0.0, 1e6, 0.0)
    """Per-frame airtime overhead (DIFS, backoff, preamble, SIFS, ACK), us."""
    queue_limit_bytes: int = bounded(0, 10**9, 0, integer=True)
    """Radio FIFO limit in bytes; a datagram that does not fit is tail-dropped
    (0 = unlimited)."""
    queue_limit_packets: int = bounded(0, 10**7, 0, integer=True)
    """Radio FIFO limit in datagrams (0 = unlimited)."""

    reorder_prob: float = bounded(0.0, 1.0, 0.0)
    """Probability that a datagram gets ``reorder_delay_ms`` of extra delay (so
    later datagrams overtake it)."""
    reorder_delay_ms: float = bounded(0.0, MAX_DELAY_MS, 0.0)
    """Extra delay of a reordered datagram, ms."""
    duplicate_prob: float = bounded(0.0, 1.0, 0.0)
    """Probability that a delivered datagram is delivered twice."""
    duplicate_delay_ms: float = bounded(0.0, MAX_DELAY_MS, 0.0)
    """Delay of the duplicate copy after the original, ms."""

    batch_max_messages: int = bounded(1, 10_000, 1, integer=True)
    """Bridge batching (FC->network only): flush when this many messages are
    queued (1 = no batching; mavesp8266: 20)."""
    batch_max_bytes: int = bounded(0, 65_507, 0, integer=True)
    """Flush when the datagram reaches this many bytes; a message that would
    overflow it flushes the pending batch first (0 = unlimited; DroneBridge: 576)."""
    batch_timeout_ms: float = bounded(0.0, MAX_DELAY_MS, 0.0)
    """Batching timer, ms (mavesp8266: 5, DroneBridge: 20); meaning per
    ``batch_flush_mode``."""
    batch_flush_mode: str = choice("since_flush", "age", "idle", default="since_flush")
    """Timer semantics: ``since_flush`` (mavesp8266: flush once ``batch_timeout_ms``
    has passed since the previous flush, so a message after an idle gap goes out at
    once), ``age`` (timeout after the batch's first message) or ``idle``
    (DroneBridge: timeout after the batch's last message)."""

    uart_baud: int = bounded(0, 100_000_000, 0, integer=True)
    """FC<->bridge UART rate, baud (0 = no UART stage)."""
    uart_bits_per_byte: int = bounded(1, 16, 10, integer=True)
    """UART bits per byte on the wire (8N1 = 10)."""
    uart_buffer_bytes: int = bounded(0, 10**9, 0, integer=True)
    """UART transmit buffer before the wire; tail drop beyond it (0 = unlimited)."""

    def __post_init__(self) -> None:
        check_fields(self)
        for key, low in _LOW_IF_ON.items():
            value = getattr(self, key)
            if 0 < value < low:
                raise ConfigError(key, f"must be 0 (off) or at least {low:g}, got {value!r}")
        _rule(self, "tail_scale_ms", self.tail_prob == 0.0 or self.tail_scale_ms > 0.0,
              "must be > 0 when tail_prob > 0")  # fmt: skip
        _rule(
            self,
            "ge_r_bad_to_good",
            self.ge_p_good_to_bad == 0.0 or self.ge_r_bad_to_good > 0.0,
            "must be > 0 when ge_p_good_to_bad > 0 (else the bad state absorbs)",
        )
        _rule(self, "powersave_miss_prob", self.powersave_miss_prob < 1.0, "must be < 1")
        _rule(
            self,
            "powersave_awake_window_ms",
            self.powersave_dtim_interval_ms == 0.0
            or self.powersave_awake_window_ms < self.powersave_dtim_interval_ms,
            "must be < powersave_dtim_interval_ms",
        )

    @property
    def delays_every_datagram(self) -> bool:
        """Nothing crosses the link in zero time: a UART stage, airtime or a base latency
        puts every delivery after its send (the ``ideal`` profile delivers at once)."""
        return (
            self.uart_baud > 0
            or self.radio_rate_mbps > 0
            or self.airtime_overhead_us > 0
            or self.base_latency_ms > 0
        )


def _rule(profile: LinkProfile, key: str, ok: bool, why: str) -> None:
    if not ok:
        raise ConfigError(key, f"{why} (got {getattr(profile, key)!r})")


def profile_from_mapping(data: Mapping[str, Any], source: str = "<mapping>") -> LinkProfile:
    """Build a validated profile from a flat mapping; errors name ``source`` and the key."""
    try:
        return from_table(LinkProfile, data)
    except ConfigError as exc:
        raise ValueError(f"{source}: {exc}") from None


def apply_overrides(profile: LinkProfile, overrides: Mapping[str, Any]) -> LinkProfile:
    """``profile`` with ``overrides`` applied; ConfigError naming the overridden key."""
    return from_table(LinkProfile, {**asdict(profile), **overrides})


def override_profile(
    profile: LinkProfile, overrides: Mapping[str, Any], source: str = "overrides"
) -> LinkProfile:
    """Return ``profile`` with ``overrides`` (e.g. a scenario's per-vehicle settings) applied."""
    try:
        return apply_overrides(profile, overrides)
    except ConfigError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _profiles_dir() -> Any:
    return resources.files("sitl").joinpath("profiles")


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped as package data (``sitl/profiles/*.toml``)."""
    names = [p.name[:-5] for p in _profiles_dir().iterdir() if p.name.endswith(".toml")]
    return sorted(names)


def load_profile(
    name_or_path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None
) -> LinkProfile:
    """Load a shipped profile by name (``"esp32"``) or a TOML file by path.

    The TOML file is a flat table of :class:`LinkProfile` fields.  An unknown key, a
    value of the wrong type or out of range raises ``ValueError`` naming the file and
    the key.  ``overrides`` are applied (and validated) on top.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, os.PathLike) or text.endswith(".toml") or os.sep in text:
        path = Path(name_or_path)
        source = str(path)
        with open(path, "rb") as handle:
            raw = handle.read(MAX_PROFILE_BYTES + 1)
        if len(raw) > MAX_PROFILE_BYTES:
            raise ValueError(f"{source}: larger than {MAX_PROFILE_BYTES} bytes: not a profile")
    else:
        res = _profiles_dir().joinpath(f"{text}.toml")
        if not res.is_file():
            raise ValueError(
                f"unknown link profile {text!r}; shipped: {', '.join(shipped_profiles())}"
            )
        source = f"sitl/profiles/{text}.toml"
        raw = res.read_bytes()
    try:
        data = parse_toml(raw.decode("utf-8"), source)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{source}: invalid TOML: {exc}") from None
    except ConfigError as exc:
        raise ValueError(f"{source}: invalid TOML: {exc.problem}") from None
    profile = profile_from_mapping(data, source)
    if overrides:
        profile = override_profile(profile, overrides, f"{source} overrides")
    return profile


def profile_to_toml(profile: LinkProfile) -> str:
    """Serialise a profile as a flat TOML table (round-trips through :func:`load_profile`)."""
    return to_toml(profile)


def jitter_quantile_ms(profile: LinkProfile, q: float) -> float:
    """Quantile ``q`` of the configured one-way delay ``base + jitter``, ms.

    This is the radio latency distribution alone (no serialisation, queueing,
    power-save wait, batching or UART time).
    """
    if not 0.0 < q < 1.0:
        raise ValueError(f"quantile must be in (0, 1), got {q}")
    m, s = profile.jitter_median_ms, profile.jitter_log_sigma
    tp, xm, a = profile.tail_prob, profile.tail_scale_ms, profile.tail_alpha
    cap = profile.jitter_max_ms

    def cdf(x: float) -> float:
        if x >= cap:
            return 1.0
        if m == 0.0 or s == 0.0:
            body = 1.0 if x >= m else 0.0
        else:
            body = 0.0 if x <= 0.0 else 0.5 * math.erfc(-math.log(x / m) / (s * math.sqrt(2)))
        tail = 0.0 if tp == 0.0 or x < xm else 1.0 - (xm / x) ** a
        return (1.0 - tp) * body + tp * tail

    lo, hi = 0.0, cap
    if cdf(0.0) >= q:
        return profile.base_latency_ms
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) >= q:
            hi = mid
        else:
            lo = mid
    return profile.base_latency_ms + hi

"""Pure, seeded, simulated-time model of one ESP32 Wi-Fi bridge link direction.

A :class:`Link` models ONE station and ONE direction of the path between a flight
controller (FC) and the network, as seen through an ESP32 UART<->UDP bridge
(mavesp8266 / DroneBridge class).  The stages, in order, are::

    FC -> network:  send -> UART (921600 baud) -> bridge batching -> radio -> poll
    network -> FC:  send -> radio -> UART -> poll

The radio stage is: link-down/partition check, bounded FIFO (tail drop), modem
power-save wait (DTIM wake-ups), serialisation (bytes*8/rate + per-frame airtime),
Gilbert-Elliott bursty loss, base latency plus heavy-tailed jitter, optional
reordering and duplication.

The model owns no clock, socket or thread: every call passes the simulated time
``now_s`` (non-decreasing), and all randomness comes from the ``numpy`` Generator
given to the constructor, drawn in blocks.  Same profile + same seed + same call
sequence gives bit-identical results.  See ``docs/links.md``.
"""

from __future__ import annotations

import difflib
import heapq
import math
import os
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = [
    "Direction",
    "Link",
    "LinkProfile",
    "LinkStats",
    "Channel",
    "duplex_links",
    "jitter_quantile_ms",
    "load_profile",
    "override_profile",
    "profile_from_mapping",
    "profile_to_toml",
    "shipped_profiles",
]


class Direction(str, Enum):
    """Which way a :class:`Link` carries data."""

    FC_TO_NET = "fc_to_net"
    """Flight controller -> UART -> bridge (batching) -> radio -> network."""
    NET_TO_FC = "net_to_fc"
    """Network -> radio -> bridge -> UART -> flight controller."""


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

    base_latency_ms: float = 0.0
    """Fixed one-way propagation/processing delay added to every datagram, ms."""
    jitter_median_ms: float = 0.0
    """Median of the lognormal jitter body, ms (0 = no body jitter)."""
    jitter_log_sigma: float = 0.0
    """Shape of the lognormal jitter body: std-dev of ln(jitter), dimensionless."""
    tail_prob: float = 0.0
    """Probability that a datagram's jitter is drawn from the Pareto tail instead."""
    tail_scale_ms: float = 0.0
    """Pareto tail scale x_m (its minimum value), ms."""
    tail_alpha: float = 2.0
    """Pareto tail shape alpha (smaller = heavier tail), dimensionless."""
    jitter_max_ms: float = 1000.0
    """Jitter cap (MAC retry limit / AP buffer timeout), ms."""
    in_order: bool = True
    """If true, jitter never reorders: a datagram is not delivered before the
    previous one (head-of-line blocking, like a FIFO MAC).  Reordering then only
    comes from ``reorder_prob``."""

    powersave_dtim_interval_ms: float = 0.0
    """Modem power-save DTIM wake interval, ms (102.4 = 100 TU beacons, DTIM 1;
    0 = power save off)."""
    powersave_awake_window_ms: float = 0.0
    """How long the modem stays awake after each DTIM wake, ms."""
    powersave_miss_prob: float = 0.0
    """Probability the dozing station misses a DTIM wake and waits one more
    interval (applied repeatedly: geometric number of missed wakes)."""
    powersave_direction: str = "net_to_fc"
    """Which direction power save delays: ``net_to_fc`` (AP buffers frames for the
    dozing station; the usual case), ``fc_to_net`` or ``both``."""

    ge_p_good_to_bad: float = 0.0
    """Gilbert-Elliott probability of a good->bad transition, per datagram."""
    ge_r_bad_to_good: float = 1.0
    """Gilbert-Elliott probability of a bad->good transition, per datagram."""
    ge_loss_good: float = 0.0
    """Loss probability of a datagram in the good state."""
    ge_loss_bad: float = 1.0
    """Loss probability of a datagram in the bad state."""

    radio_rate_mbps: float = 0.0
    """Radio serialisation rate, Mbit/s (0 = infinite)."""
    airtime_overhead_us: float = 0.0
    """Per-frame airtime overhead (DIFS, backoff, preamble, SIFS, ACK), us."""
    queue_limit_bytes: int = 0
    """Radio FIFO limit in bytes; a datagram that does not fit is tail-dropped
    (0 = unlimited)."""
    queue_limit_packets: int = 0
    """Radio FIFO limit in datagrams (0 = unlimited)."""

    reorder_prob: float = 0.0
    """Probability that a datagram gets ``reorder_delay_ms`` of extra delay (so
    later datagrams overtake it)."""
    reorder_delay_ms: float = 0.0
    """Extra delay of a reordered datagram, ms."""
    duplicate_prob: float = 0.0
    """Probability that a delivered datagram is delivered twice."""
    duplicate_delay_ms: float = 0.0
    """Delay of the duplicate copy after the original, ms."""

    batch_max_messages: int = 1
    """Bridge batching (FC->network only): flush when this many messages are
    queued (1 = no batching; mavesp8266: 20)."""
    batch_max_bytes: int = 0
    """Flush when the datagram reaches this many bytes; a message that would
    overflow it flushes the pending batch first (0 = unlimited; DroneBridge: 576)."""
    batch_timeout_ms: float = 0.0
    """Batching timer, ms (mavesp8266: 5, DroneBridge: 20); meaning per
    ``batch_flush_mode``."""
    batch_flush_mode: str = "since_flush"
    """Timer semantics: ``since_flush`` (mavesp8266: flush once ``batch_timeout_ms``
    has passed since the previous flush, so a message after an idle gap goes out at
    once), ``age`` (timeout after the batch's first message) or ``idle``
    (DroneBridge: timeout after the batch's last message)."""

    uart_baud: int = 0
    """FC<->bridge UART rate, baud (0 = no UART stage)."""
    uart_bits_per_byte: int = 10
    """UART bits per byte on the wire (8N1 = 10)."""
    uart_buffer_bytes: int = 0
    """UART transmit buffer before the wire; tail drop beyond it (0 = unlimited)."""

    def __post_init__(self) -> None:
        _check_profile(_as_dict(self), "LinkProfile")


def _as_dict(profile: LinkProfile) -> dict[str, Any]:
    return {f.name: getattr(profile, f.name) for f in fields(profile)}


_KIND: dict[str, str] = {f.name: str(f.type) for f in fields(LinkProfile)}
_CHOICES: dict[str, tuple[str, ...]] = {
    "powersave_direction": ("net_to_fc", "fc_to_net", "both"),
    "batch_flush_mode": ("since_flush", "age", "idle"),
}
_PROBS = {
    "tail_prob",
    "powersave_miss_prob",
    "ge_p_good_to_bad",
    "ge_r_bad_to_good",
    "ge_loss_good",
    "ge_loss_bad",
    "reorder_prob",
    "duplicate_prob",
}
_MIN_ONE = {"batch_max_messages", "uart_bits_per_byte"}
MAX_DELAY_MS = 60_000.0
"""Any delay or timer of a profile: at most a minute."""
_HIGH: dict[str, float] = {
    "base_latency_ms": MAX_DELAY_MS,
    "jitter_median_ms": MAX_DELAY_MS,
    "jitter_log_sigma": 10.0,
    "tail_scale_ms": MAX_DELAY_MS,
    "tail_alpha": 100.0,
    "jitter_max_ms": MAX_DELAY_MS,
    "powersave_dtim_interval_ms": 10_000.0,
    "powersave_awake_window_ms": 10_000.0,
    "radio_rate_mbps": 100_000.0,
    "airtime_overhead_us": 1e6,
    "queue_limit_bytes": 10**9,
    "queue_limit_packets": 10**7,
    "reorder_delay_ms": MAX_DELAY_MS,
    "duplicate_delay_ms": MAX_DELAY_MS,
    "batch_max_messages": 10_000,
    "batch_max_bytes": 65_507,
    "batch_timeout_ms": MAX_DELAY_MS,
    "uart_baud": 100_000_000,
    "uart_bits_per_byte": 16,
    "uart_buffer_bytes": 10**9,
}
"""Upper bound of every numeric field that is not a probability."""
_LOW_IF_ON: dict[str, float] = {"radio_rate_mbps": 1e-3, "uart_baud": 300}
"""Rates that are 0 (off/unlimited) or at least this."""
MAX_PROFILE_BYTES = 100_000
"""A profile is a flat table of ~35 keys; a larger file is refused unread."""


def _check_value(key: str, value: Any, source: str) -> Any:
    """Type- and range-check one field value; return it normalised (int -> float)."""
    kind = _KIND[key]

    def bad(expect: str) -> ValueError:
        return ValueError(f"{source}: key {key!r}: expected {expect}, got {value!r}")

    if kind == "str":
        if not isinstance(value, str):
            raise bad("a string")
        if key in _CHOICES and value not in _CHOICES[key]:
            raise bad("one of " + ", ".join(repr(c) for c in _CHOICES[key]))
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(value, int) and not -(2**63) <= value < 2**63:
        raise ValueError(f"{source}: key {key!r}: {str(value)[:12]}... is out of range")
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        low = 1 if key in _MIN_ONE else 0
        if value < low:
            raise bad(f"an integer >= {low}")
        _check_high(key, value, bad)
        return value
    # float
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise bad("a number")
    value = float(value)
    if not math.isfinite(value):
        raise bad("a finite number")
    if key in _PROBS:
        if not 0.0 <= value <= 1.0:
            raise bad("a probability in [0, 1]")
    elif key == "tail_alpha":
        if value <= 0.0:
            raise bad("a number > 0")
    elif value < 0.0:
        raise bad("a number >= 0")
    _check_high(key, value, bad)
    return value


def _check_high(key: str, value: float, bad: Callable[[str], ValueError]) -> None:
    high = _HIGH.get(key)
    if high is not None and value > high:
        raise bad(f"at most {high:g}")
    low = _LOW_IF_ON.get(key)
    if low is not None and 0 < value < low:
        raise bad(f"0 (off) or at least {low:g}")


def _check_profile(
    values: Mapping[str, Any], source: str, base: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Check keys, values and cross-field rules of ``base`` updated by ``values``.

    Returns the normalised ``values``; errors name ``source`` and the key.
    """
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key not in _KIND:
            close = difflib.get_close_matches(str(key), list(_KIND), n=1)
            hint = f"did you mean {close[0]!r}?" if close else "known: " + ", ".join(_KIND)
            raise ValueError(f"{source}: unknown key {key!r} ({hint})")
        out[key] = _check_value(key, value, source)
    defaults = {f.name: f.default for f in fields(LinkProfile)}
    merged = defaults | dict(base or {}) | out

    def rule(key: str, ok: bool, why: str) -> None:
        if not ok:
            raise ValueError(f"{source}: key {key!r}: {why} (got {merged[key]!r})")

    rule(
        "tail_scale_ms",
        merged["tail_prob"] == 0.0 or merged["tail_scale_ms"] > 0.0,
        "must be > 0 when tail_prob > 0",
    )
    rule(
        "ge_r_bad_to_good",
        merged["ge_p_good_to_bad"] == 0.0 or merged["ge_r_bad_to_good"] > 0.0,
        "must be > 0 when ge_p_good_to_bad > 0 (else the bad state absorbs)",
    )
    rule("powersave_miss_prob", merged["powersave_miss_prob"] < 1.0, "must be < 1")
    rule(
        "powersave_awake_window_ms",
        merged["powersave_dtim_interval_ms"] == 0.0
        or merged["powersave_awake_window_ms"] < merged["powersave_dtim_interval_ms"],
        "must be < powersave_dtim_interval_ms",
    )
    return out


def profile_from_mapping(data: Mapping[str, Any], source: str = "<mapping>") -> LinkProfile:
    """Build a validated profile from a flat mapping; errors name ``source`` and the key."""
    return LinkProfile(**_check_profile(data, source))


def override_profile(
    profile: LinkProfile, overrides: Mapping[str, Any], source: str = "overrides"
) -> LinkProfile:
    """Return ``profile`` with ``overrides`` (e.g. a scenario's per-vehicle settings) applied."""
    return replace(profile, **_check_profile(overrides, source, _as_dict(profile)))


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
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ValueError(f"{source}: invalid TOML: {exc}") from None
    profile = profile_from_mapping(data, source)
    if overrides:
        profile = override_profile(profile, overrides, f"{source} overrides")
    return profile


def profile_to_toml(profile: LinkProfile) -> str:
    """Serialise a profile as a flat TOML table (round-trips through :func:`load_profile`)."""
    lines = []
    for f in fields(profile):
        value = getattr(profile, f.name)
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, str):
            text = '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
        else:
            text = repr(value)
        lines.append(f"{f.name} = {text}")
    return "\n".join(lines) + "\n"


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


@dataclass(frozen=True)
class LinkStats:
    """Counters and latency percentiles of one :class:`Link` (a snapshot)."""

    messages_sent: int
    """Messages passed to :meth:`Link.send`."""
    bytes_sent: int
    """Payload bytes passed to :meth:`Link.send`."""
    datagrams_sent: int
    """Datagrams offered to the radio (after batching, before queue/loss)."""
    transmitted: int
    """Datagrams that got airtime (subject to Gilbert-Elliott loss)."""
    lost: int
    """Datagrams lost on the air (Gilbert-Elliott)."""
    queue_drops: int
    """Datagrams tail-dropped by the radio FIFO."""
    uart_drops: int
    """Messages (FC->net) or datagrams (net->FC) tail-dropped by the UART buffer."""
    down_drops: int
    """Messages sent while :meth:`Link.set_down` was on, plus datagrams that
    entered the radio inside a :meth:`Link.partition` window."""
    datagrams_delivered: int
    """Original datagrams delivered (duplicates not counted)."""
    messages_delivered: int
    """Messages delivered inside original datagrams."""
    bytes_delivered: int
    """Payload bytes of original datagrams delivered."""
    duplicated: int
    """Duplicate copies delivered."""
    reordered: int
    """Original datagrams delivered after a datagram transmitted later."""
    latency_p50_ms: float
    """Median message latency (send -> delivery), ms; from a 0.5 %-wide log histogram."""
    latency_p95_ms: float
    """95th-percentile message latency, ms."""
    latency_p99_ms: float
    """99th-percentile message latency, ms."""
    latency_max_ms: float
    """Largest message latency, ms (exact)."""
    loss_rate: float
    """``lost / transmitted`` (0 when nothing was transmitted)."""
    mean_burst_len: float
    """Mean length of runs of consecutive lost datagrams (0 when none lost)."""


_HIST_FLOOR_S = 1e-6
_HIST_RATIO = 1.005
_HIST_INV_LN = 1.0 / math.log(_HIST_RATIO)
_HIST_BINS = int(math.log(1e3 / _HIST_FLOOR_S) * _HIST_INV_LN) + 2


@dataclass
class Channel:
    """The airtime of one Wi-Fi channel, shared by every radio on it (the stations' uplinks
    and the access point's downlinks): a frame starts when its own radio *and* the channel
    are free, so stations contend for airtime. A link without a shared channel gets its own.

    Frames are scheduled in the order the links are called, not by carrier sense: a frame
    handed to the radio a little later in simulated time but earlier in program order goes
    first (the same as a lost backoff race)."""

    free_s: float = -math.inf
    """When the current frame on the air ends."""
    busy_s: float = 0.0
    """Airtime used so far."""


class Link:
    """One station, one direction: see the module docstring for the stages.

    Call :meth:`send` and :meth:`poll` with non-decreasing simulated times.  A
    scheduler can call :meth:`poll` at :meth:`next_event_s` (and query again: an
    event may move a datagram to the next stage without delivering it yet).
    """

    def __init__(
        self,
        profile: LinkProfile,
        direction: Direction | str,
        rng: np.random.Generator,
        *,
        block_size: int = 1024,
        channel: Channel | None = None,
    ) -> None:
        """Create the link; ``rng`` should be this link's own Generator (see ``duplex_links``);
        ``channel``: the Wi-Fi channel whose airtime it shares (default: its own)."""
        self.profile = profile
        self.channel = channel if channel is not None else Channel()
        self.direction = Direction(direction)
        self._rng = rng
        self._block = int(block_size)
        p = profile
        up = self.direction is Direction.FC_TO_NET
        self._up = up
        self._now = -math.inf
        self._down = False
        self._partitions: list[tuple[float, float]] = []

        # UART stage.
        self._uart_spb = p.uart_bits_per_byte / p.uart_baud if p.uart_baud > 0 else 0.0
        self._uart_limit_s = p.uart_buffer_bytes * self._uart_spb
        self._uart_free = -math.inf
        # Batching stage (FC->net only).
        self._batching = up and p.batch_max_messages > 1
        self._batch_parts: list[bytes] = []
        self._batch_sent: list[float] = []
        self._batch_bytes = 0
        self._batch_deadline = math.inf
        self._last_flush = -math.inf
        self._batch_timeout_s = p.batch_timeout_ms * 1e-3
        self._batch_mode = p.batch_flush_mode
        # Radio stage.
        self._radio_spb = 8.0 / (p.radio_rate_mbps * 1e6) if p.radio_rate_mbps > 0 else 0.0
        self._overhead_s = p.airtime_overhead_us * 1e-6
        self._radio_free = -math.inf
        self._track_queue = p.queue_limit_bytes > 0 or p.queue_limit_packets > 0
        self._txq: deque[tuple[float, int]] = deque()
        self._txq_bytes = 0
        self._last_inorder = -math.inf
        self._dup_s = p.duplicate_delay_ms * 1e-3
        ps_dir = p.powersave_direction
        self._ps = p.powersave_dtim_interval_ms > 0 and (
            ps_dir == "both" or ps_dir == self.direction.value
        )
        self._ps_T = p.powersave_dtim_interval_ms * 1e-3
        self._ps_W = p.powersave_awake_window_ms * 1e-3
        # DTIM wakes happen at powersave_phase_s + k * interval (public for tests/tools).
        self.powersave_phase_s = float(rng.uniform(0.0, self._ps_T)) if self._ps else 0.0
        self._ps_wake = -math.inf  # the wake that ends the current doze
        pi_bad = (
            p.ge_p_good_to_bad / (p.ge_p_good_to_bad + p.ge_r_bad_to_good)
            if p.ge_p_good_to_bad > 0
            else 0.0
        )
        self._ge_bad = bool(rng.random() < pi_bad)

        # Pre-drawn per-datagram randomness (one row per transmitted datagram).
        self._bi = self._block
        self._b_lost: list[bool] = []
        self._b_lat: list[float] = []
        self._b_reorder: list[float] = []
        self._b_dup: list[bool] = []
        self._b_miss: list[float] = []

        # Outputs: heap of (deliver_s, order, payload, sent_times, seq, is_dup); for
        # net->FC with a UART, radio arrivals go through the UART into a FIFO.
        self._heap: list[tuple[float, int, bytes, list[float], int, bool]] = []
        self._order = 0
        self._seq = 0
        self._uart_after = (not up) and self._uart_spb > 0
        self._out: deque[tuple[float, bytes, list[float], int, bool]] = deque()

        # Counters.
        self._n_msgs = 0
        self._n_bytes = 0
        self._n_dgrams = 0
        self._n_tx = 0
        self._n_lost = 0
        self._n_bursts = 0
        self._prev_lost = False
        self._n_qdrop = 0
        self._n_udrop = 0
        self._n_down = 0
        self._n_deliv = 0
        self._n_msg_deliv = 0
        self._n_bytes_deliv = 0
        self._n_dup = 0
        self._n_reord = 0
        self._max_seq = -1
        self._hist = np.zeros(_HIST_BINS, dtype=np.int64)
        self._hist_lo = _HIST_BINS  # the non-empty bins of ``_hist`` lie in [lo, hi]
        self._hist_hi = -1
        self._lat_max = 0.0

    # ----------------------------------------------------------------- public API
    def send(self, now_s: float, payload: bytes) -> None:
        """Offer one message (FC->net) or one datagram (net->FC) at time ``now_s``."""
        if now_s < self._now:
            raise ValueError(f"time went backwards: {now_s} < {self._now}")
        self._now = now_s
        self._n_msgs += 1
        size = len(payload)
        self._n_bytes += size
        if self._down:
            self._n_down += 1
            return
        if not self._up:
            self._radio(now_s, payload, [now_s])
            return
        t = now_s
        spb = self._uart_spb
        if spb:
            free = self._uart_free
            if free > t:
                if self._uart_limit_s and free - t + size * spb > self._uart_limit_s + 1e-12:
                    self._n_udrop += 1
                    return
                t = free
            t += size * spb
            self._uart_free = t
        if self._batching:
            self._batch_add(t, payload, now_s)
        else:
            self._radio(t, payload, [now_s])

    def poll(self, now_s: float) -> list[tuple[float, bytes]]:
        """Return ``(delivery_time_s, datagram)`` for all deliveries due by ``now_s``, in order."""
        if now_s < self._now:
            raise ValueError(f"time went backwards: {now_s} < {self._now}")
        self._now = now_s
        if self._batch_parts and self._batch_deadline <= now_s:
            self._flush(self._batch_deadline)
        heap = self._heap
        out: list[tuple[float, bytes]] = []
        if self._uart_after:
            fifo = self._out
            while heap and heap[0][0] <= now_s:
                d, _, payload, sent, seq, dup = heapq.heappop(heap)
                self._uart_in(d, payload, sent, seq, dup)
            while fifo and fifo[0][0] <= now_s:
                d, payload, sent, seq, dup = fifo.popleft()
                self._deliver(d, payload, sent, seq, dup, out)
        else:
            while heap and heap[0][0] <= now_s:
                d, _, payload, sent, seq, dup = heapq.heappop(heap)
                self._deliver(d, payload, sent, seq, dup, out)
        return out

    def next_event_s(self) -> float | None:
        """Earliest time at which :meth:`poll` can deliver or advance a stage, or None."""
        t = math.inf
        if self._heap:
            t = self._heap[0][0]
        if self._batch_parts and self._batch_deadline < t:
            t = self._batch_deadline
        if self._out and self._out[0][0] < t:
            t = self._out[0][0]
        return None if t == math.inf else t

    def set_down(self, down: bool) -> None:
        """Drop every message sent from now on while ``down`` (datagrams in flight still land)."""
        self._down = bool(down)

    def partition(self, start_s: float, end_s: float) -> None:
        """Drop every datagram that reaches the radio in ``[start_s, end_s)``."""
        if end_s < start_s:
            raise ValueError(f"partition end {end_s} before start {start_s}")
        self._partitions.append((float(start_s), float(end_s)))
        self._partitions.sort()

    @property
    def in_flight(self) -> int:
        """Datagrams/messages inside the link (batch, air, UART) not yet delivered."""
        return len(self._batch_parts) + len(self._heap) + len(self._out)

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the counters and latency percentiles."""
        p50, p95, p99 = self._percentiles_ms((0.50, 0.95, 0.99))
        return LinkStats(
            messages_sent=self._n_msgs,
            bytes_sent=self._n_bytes,
            datagrams_sent=self._n_dgrams,
            transmitted=self._n_tx,
            lost=self._n_lost,
            queue_drops=self._n_qdrop,
            uart_drops=self._n_udrop,
            down_drops=self._n_down,
            datagrams_delivered=self._n_deliv,
            messages_delivered=self._n_msg_deliv,
            bytes_delivered=self._n_bytes_deliv,
            duplicated=self._n_dup,
            reordered=self._n_reord,
            latency_p50_ms=p50,
            latency_p95_ms=p95,
            latency_p99_ms=p99,
            latency_max_ms=self._lat_max * 1e3,
            loss_rate=self._n_lost / self._n_tx if self._n_tx else 0.0,
            mean_burst_len=self._n_lost / self._n_bursts if self._n_bursts else 0.0,
        )

    # ------------------------------------------------------------------- stages
    def _batch_add(self, t: float, payload: bytes, sent_s: float) -> None:
        """Add a message that finished arriving over the UART at ``t``."""
        p = self.profile
        size = len(payload)
        if self._batch_parts:
            if self._batch_deadline <= t:
                self._flush(self._batch_deadline)
            elif p.batch_max_bytes and self._batch_bytes + size > p.batch_max_bytes:
                self._flush(t)
        if not self._batch_parts:
            if self._batch_mode == "since_flush":
                self._batch_deadline = max(t, self._last_flush + self._batch_timeout_s)
            else:
                self._batch_deadline = t + self._batch_timeout_s
        elif self._batch_mode == "idle":
            self._batch_deadline = t + self._batch_timeout_s
        self._batch_parts.append(payload)
        self._batch_sent.append(sent_s)
        self._batch_bytes += size
        if (
            len(self._batch_parts) >= p.batch_max_messages
            or (p.batch_max_bytes and self._batch_bytes >= p.batch_max_bytes)
            or self._batch_deadline <= t
        ):
            self._flush(t)

    def _flush(self, t: float) -> None:
        payload = b"".join(self._batch_parts)
        sent = self._batch_sent
        self._batch_parts = []
        self._batch_sent = []
        self._batch_bytes = 0
        self._batch_deadline = math.inf
        self._last_flush = t
        self._radio(t, payload, sent)

    def _radio(self, t: float, payload: bytes, sent: list[float]) -> None:
        """Radio stage for a datagram reaching the radio at ``t`` (the hot path)."""
        self._n_dgrams += 1
        if self._partitions and self._partitioned(t):
            self._n_down += 1
            return
        size = len(payload)
        if self._track_queue:
            q = self._txq
            while q and q[0][0] <= t:
                self._txq_bytes -= q.popleft()[1]
            p = self.profile
            if (p.queue_limit_packets and len(q) >= p.queue_limit_packets) or (
                p.queue_limit_bytes and self._txq_bytes + size > p.queue_limit_bytes
            ):
                self._n_qdrop += 1
                return
        i = self._bi
        if i >= self._block:
            self._refill()
            i = 0
        self._bi = i + 1
        start = t
        if self._ps:
            if t < self._ps_wake:  # still dozing: wait for the wake already decided
                start = self._ps_wake
            else:
                phase = (t - self.powersave_phase_s) % self._ps_T
                if phase >= self._ps_W:  # dozing: next DTIM wake, maybe missed
                    start = t + (self._ps_T - phase) + self._b_miss[i]
                    self._ps_wake = start
        if self._radio_free > start:
            start = self._radio_free
        channel = self.channel
        if channel.free_s > start:
            start = channel.free_s
        airtime = size * self._radio_spb + self._overhead_s
        done = start + airtime
        self._radio_free = done
        channel.free_s = done
        channel.busy_s += airtime
        if self._track_queue:
            self._txq.append((done, size))
            self._txq_bytes += size
        self._n_tx += 1
        if self._b_lost[i]:
            self._n_lost += 1
            if not self._prev_lost:
                self._n_bursts += 1
            self._prev_lost = True
            return
        self._prev_lost = False
        d = done + self._b_lat[i]
        if self.profile.in_order:
            if d < self._last_inorder:
                d = self._last_inorder
            self._last_inorder = d
        d += self._b_reorder[i]
        seq = self._seq
        self._seq = seq + 1
        order = self._order
        heapq.heappush(self._heap, (d, order, payload, sent, seq, False))
        if self._b_dup[i]:
            heapq.heappush(self._heap, (d + self._dup_s, order + 1, payload, sent, seq, True))
            self._order = order + 2
        else:
            self._order = order + 1

    def _uart_in(self, d: float, payload: bytes, sent: list[float], seq: int, dup: bool) -> None:
        """Net->FC: a datagram off the air at ``d`` is written to the FC UART."""
        spb = self._uart_spb
        size = len(payload)
        t = d
        free = self._uart_free
        if free > t:
            if self._uart_limit_s and free - t + size * spb > self._uart_limit_s + 1e-12:
                self._n_udrop += 1
                return
            t = free
        t += size * spb
        self._uart_free = t
        self._out.append((t, payload, sent, seq, dup))

    def _deliver(
        self,
        d: float,
        payload: bytes,
        sent: list[float],
        seq: int,
        dup: bool,
        out: list[tuple[float, bytes]],
    ) -> None:
        out.append((d, payload))
        if dup:
            self._n_dup += 1
            return
        self._n_deliv += 1
        self._n_msg_deliv += len(sent)
        self._n_bytes_deliv += len(payload)
        if seq < self._max_seq:
            self._n_reord += 1
        else:
            self._max_seq = seq
        hist = self._hist
        top = _HIST_BINS - 1
        for s in sent:
            lat = d - s
            if lat > self._lat_max:
                self._lat_max = lat
            if lat < _HIST_FLOOR_S:
                k = 0
            else:
                k = int(math.log(lat / _HIST_FLOOR_S) * _HIST_INV_LN) + 1
                if k > top:
                    k = top
            hist[k] += 1
            if k < self._hist_lo:
                self._hist_lo = k
            if k > self._hist_hi:
                self._hist_hi = k

    # ------------------------------------------------------------------ helpers
    def _partitioned(self, t: float) -> bool:
        parts = self._partitions
        while parts and parts[0][1] <= t:  # radio entry times are non-decreasing
            parts.pop(0)
        return any(s <= t < e for s, e in parts)

    def _refill(self) -> None:
        """Draw the randomness of the next ``block_size`` transmitted datagrams."""
        p = self.profile
        n = self._block
        rng = self._rng
        u = rng.random((5, n))
        z = rng.standard_normal(n)
        tail_u = rng.random(n)
        jit = p.jitter_median_ms * np.exp(p.jitter_log_sigma * z)
        if p.tail_prob > 0.0:
            pareto = p.tail_scale_ms * (1.0 - tail_u) ** (-1.0 / p.tail_alpha)
            jit = np.where(u[4] < p.tail_prob, pareto, jit)
        lat = (p.base_latency_ms + np.minimum(jit, p.jitter_max_ms)) * 1e-3
        self._b_lat = lat.tolist()
        self._b_reorder = np.where(u[2] < p.reorder_prob, p.reorder_delay_ms * 1e-3, 0.0).tolist()
        self._b_dup = (u[3] < p.duplicate_prob).tolist()
        if p.powersave_miss_prob > 0.0:
            misses = rng.geometric(1.0 - p.powersave_miss_prob, n) - 1
            self._b_miss = (misses * self._ps_T).tolist()
        else:
            self._b_miss = [0.0] * n
        # Gilbert-Elliott chain: transition first, then the loss draw of the new state.
        pgb, rbg = p.ge_p_good_to_bad, p.ge_r_bad_to_good
        lg, lb = p.ge_loss_good, p.ge_loss_bad
        bad = self._ge_bad
        lost: list[bool] = []
        append = lost.append
        for ug, ul in zip(u[0].tolist(), u[1].tolist(), strict=True):
            if bad:
                if ug < rbg:
                    bad = False
            elif ug < pgb:
                bad = True
            append(ul < (lb if bad else lg))
        self._ge_bad = bad
        self._b_lost = lost
        self._bi = 0

    def _percentiles_ms(self, qs: tuple[float, ...]) -> list[float]:
        """Latency percentiles from the histogram (bin geometric centres), ascending ``qs``."""
        lo, hi = self._hist_lo, self._hist_hi
        if hi < 0:
            return [0.0] * len(qs)
        cumulative = self._hist[lo : hi + 1].cumsum()  # (the bins outside are empty)
        total = int(cumulative[-1])
        # the first bin whose cumulative count reaches q of the total (at least the first
        # non-empty bin, which a target of half a count finds)
        targets = np.maximum(np.asarray(qs) * total, 0.5)
        bins = (np.searchsorted(cumulative, targets) + lo).tolist()
        return [0.0 if k == 0 else _HIST_FLOOR_S * _HIST_RATIO ** (k - 0.5) * 1e3 for k in bins]


def duplex_links(
    profile: LinkProfile, rng: np.random.Generator, channel: Channel | None = None
) -> tuple[Link, Link]:
    """Both directions of one station, each with its own child Generator of ``rng``, on
    ``channel`` (shared) or each on its own."""
    up_rng, down_rng = rng.spawn(2)
    return (
        Link(profile, Direction.FC_TO_NET, up_rng, channel=channel),
        Link(profile, Direction.NET_TO_FC, down_rng, channel=channel),
    )

"""Statistical and behavioural tests of ``sitl.links.link``.

Every random test uses a fixed seed, so it is deterministic; the tolerances are still
derived from the theoretical sampling error (5 standard deviations) so that a change of
seed or of the block-drawing order would not make them fail either.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.links.link import Channel, Link, duplex_links
from sitl.links.profile import (
    LinkProfile,
    jitter_quantile_ms,
    load_profile,
    override_profile,
    profile_from_mapping,
    profile_to_toml,
    shipped_profiles,
)

SHIPPED = ("ideal", "esp32", "esp32-powersave", "degraded")
DOCS = Path(__file__).resolve().parents[1] / "docs" / "links.md"

# Isolate the radio jitter of a profile: no caps, no power save, no batching, no loss.
JITTER_ONLY = {
    "powersave_dtim_interval_ms": 0.0,
    "uart_baud": 0,
    "radio_rate_mbps": 0.0,
    "airtime_overhead_us": 0.0,
    "batch_max_messages": 1,
    "reorder_prob": 0.0,
    "duplicate_prob": 0.0,
    "ge_p_good_to_bad": 0.0,
    "ge_loss_good": 0.0,
    "queue_limit_packets": 0,
}


def msg(seq: int, size: int = 16) -> bytes:
    """A payload carrying its sequence number."""
    return struct.pack("<I", seq) + bytes(size - 4)


def seq_of(payload: bytes) -> int:
    return struct.unpack_from("<I", payload)[0]


def drive(link: Link, times: np.ndarray | list[float], size: int = 16) -> list[tuple[float, bytes]]:
    """Send one numbered message per time, polling after each send, then drain."""
    out: list[tuple[float, bytes]] = []
    t = 0.0
    for k, t in enumerate(times):
        link.send(float(t), msg(k, size))
        out += link.poll(float(t))
    out += link.poll(float(t) + 1e4)
    return out


def five_sigma(p: float, n: float) -> float:
    return 5.0 * math.sqrt(p * (1.0 - p) / n)


# --------------------------------------------------------------------- profiles
@pytest.mark.parametrize("name", SHIPPED)
def test_load_all_shipped_profiles(name: str) -> None:
    profile = load_profile(name)
    assert isinstance(profile, LinkProfile)
    assert profile.name == name
    assert name in shipped_profiles()


def test_shipped_profiles_match_design_facts() -> None:
    esp = load_profile("esp32")
    assert esp.uart_baud == 921600 and esp.uart_bits_per_byte == 10
    assert (esp.batch_max_messages, esp.batch_timeout_ms) == (20, 5.0)
    assert 0.005 <= esp.ge_p_good_to_bad <= 0.02 and 0.3 <= esp.ge_r_bad_to_good <= 0.5
    # ~30 Mbit/s for a full 1472-byte UDP payload.
    t_frame_s = 1472 * 8 / (esp.radio_rate_mbps * 1e6) + esp.airtime_overhead_us * 1e-6
    assert 1472 * 8 / t_frame_s / 1e6 == pytest.approx(30.0, rel=0.05)
    assert 1.0 <= jitter_quantile_ms(esp, 0.5) <= 5.0
    ps = load_profile("esp32-powersave")
    assert ps.powersave_dtim_interval_ms == pytest.approx(102.4)
    deg = load_profile("degraded")
    pi_bad = deg.ge_p_good_to_bad / (deg.ge_p_good_to_bad + deg.ge_r_bad_to_good)
    loss = pi_bad * deg.ge_loss_bad + (1 - pi_bad) * deg.ge_loss_good
    assert loss == pytest.approx(0.20, abs=0.02)


def test_profile_toml_round_trip(tmp_path: Path) -> None:
    for name in SHIPPED:
        path = tmp_path / f"{name}-copy.toml"
        path.write_text(profile_to_toml(load_profile(name)))
        assert load_profile(path) == load_profile(name)


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("ge_p_good_to_bda = 0.1", "ge_p_good_to_bda"),  # unknown key
        ("ge_loss_bad = 1.5", "ge_loss_bad"),  # probability out of range
        ("base_latency_ms = -1.0", "base_latency_ms"),  # negative
        ("in_order = 1", "in_order"),  # wrong type
        ("uart_baud = 921600.0", "uart_baud"),  # float for an int
        ("batch_max_messages = 0", "batch_max_messages"),  # below minimum
        ('batch_flush_mode = "sometimes"', "batch_flush_mode"),  # bad choice
        ("tail_prob = 0.1\ntail_scale_ms = 0.0", "tail_scale_ms"),  # cross-field
        ("[latency]\nbase_ms = 1.0", "latency"),  # nested table
    ],
)
def test_bad_profile_file_names_file_and_key(tmp_path: Path, line: str, key: str) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('name = "broken"\n' + line + "\n")
    with pytest.raises(ValueError) as err:
        load_profile(path)
    assert str(path) in str(err.value)
    assert f"{key}: " in str(err.value)


def test_invalid_toml_and_unknown_name(tmp_path: Path) -> None:
    path = tmp_path / "garbage.toml"
    path.write_text("name = \n")
    with pytest.raises(ValueError, match="garbage.toml"):
        load_profile(path)
    with pytest.raises(ValueError, match="esp32"):  # lists the shipped names
        load_profile("no-such-profile")


def test_override_profile() -> None:
    base = load_profile("esp32")
    over = override_profile(base, {"ge_p_good_to_bad": 0.02, "uart_baud": 460800})
    assert over.ge_p_good_to_bad == 0.02 and over.uart_baud == 460800
    assert over.base_latency_ms == base.base_latency_ms
    assert load_profile("esp32", overrides={"ge_p_good_to_bad": 0.02}) == override_profile(
        base, {"ge_p_good_to_bad": 0.02}
    )
    with pytest.raises(
        ValueError,
        match=r"vehicle 3: reorder_probability: unknown key \(did you mean 'reorder_prob'",
    ):
        override_profile(base, {"reorder_probability": 0.1}, source="vehicle 3")
    # Cross-field rules see the base profile: awake window must stay below the interval.
    ps = load_profile("esp32-powersave")
    with pytest.raises(ValueError, match="powersave_awake_window_ms"):
        override_profile(ps, {"powersave_dtim_interval_ms": 5.0})
    with pytest.raises(ValueError, match=r"duplicate_prob: must be <= 1, got 2 \(range \[0, 1\]\)"):
        LinkProfile(duplicate_prob=2.0)
    assert profile_from_mapping({"base_latency_ms": 3}).base_latency_ms == 3.0


def test_docs_describe_every_field() -> None:
    text = DOCS.read_text()
    for f in dataclasses.fields(LinkProfile):
        assert f"`{f.name}`" in text, f.name


# ------------------------------------------------------------------------- loss
@pytest.mark.parametrize(("p", "r"), [(0.01, 0.4), (0.005, 0.3), (0.02, 0.5)])
def test_gilbert_elliott_loss_rate_and_burst_length(p: float, r: float) -> None:
    n = 200_000
    link = Link(LinkProfile(ge_p_good_to_bad=p, ge_r_bad_to_good=r), "net_to_fc", rng(11))
    out = drive(link, np.arange(n) * 1e-3)
    st_ = link.stats
    # Losses seen from the receiver agree with the counters.
    got = np.zeros(n, dtype=bool)
    got[[seq_of(d) for _, d in out]] = True
    lost = ~got
    starts = int(np.count_nonzero(lost[1:] & ~lost[:-1]) + lost[0])
    assert st_.lost == int(lost.sum()) and st_.transmitted == n
    assert st_.mean_burst_len == pytest.approx(lost.sum() / starts)

    # Stationary loss p/(p+r); the chain's lag-k autocorrelation is lam**k.
    pi = p / (p + r)
    lam = 1.0 - p - r
    sd_loss = math.sqrt(pi * (1 - pi) * (1 + lam) / (1 - lam) / n)
    assert abs(st_.loss_rate - pi) < 5 * sd_loss
    # Burst lengths are geometric(r): mean 1/r, sd sqrt(1-r)/r.
    bursts = 0.8 * n * pi * r  # conservative count
    sd_burst = math.sqrt(1 - r) / r / math.sqrt(bursts)
    assert abs(st_.mean_burst_len - 1 / r) < 5 * sd_burst


def test_degraded_profile_loss_rate() -> None:
    prof = load_profile("degraded")
    n = 100_000
    link = Link(prof, "net_to_fc", rng(5))
    drive(link, np.arange(n) * 0.01)  # sparse: no queue drops
    st_ = link.stats
    assert st_.queue_drops == 0 and st_.transmitted == n
    p, r = prof.ge_p_good_to_bad, prof.ge_r_bad_to_good
    lg, lb = prof.ge_loss_good, prof.ge_loss_bad
    pi, lam = p / (p + r), 1.0 - p - r
    loss = pi * lb + (1 - pi) * lg
    var = loss * (1 - loss) + 2 * (lb - lg) ** 2 * pi * (1 - pi) * lam / (1 - lam)
    assert abs(st_.loss_rate - loss) < 5 * math.sqrt(var / n)
    assert st_.mean_burst_len > 1.5  # bursty, not independent losses


# ---------------------------------------------------------------------- latency
@pytest.mark.parametrize("name", ["esp32", "esp32-powersave", "degraded"])
def test_latency_quantiles_match_profile(name: str) -> None:
    prof = load_profile(name, overrides=JITTER_ONLY)
    n = 20_000
    link = Link(prof, "net_to_fc", rng(3))
    spacing = 2.0 * prof.jitter_max_ms * 1e-3 + 1.0  # > any latency: no head-of-line effect
    times = np.arange(n) * spacing
    out = drive(link, times)
    assert len(out) == n
    lat_ms = np.array([(d - times[seq_of(p)]) * 1e3 for d, p in out])
    assert lat_ms.min() >= prof.base_latency_ms - 1e-9
    assert lat_ms.max() <= prof.base_latency_ms + prof.jitter_max_ms + 1e-6
    for q in (0.5, 0.99):
        x_q = jitter_quantile_ms(prof, q)
        ecdf = float(np.mean(lat_ms <= x_q))
        assert abs(ecdf - q) < five_sigma(q, n), (q, x_q, ecdf)
    # The stats' histogram percentiles agree with the raw samples (0.5 % bins).
    st_ = link.stats
    for q, got in ((0.5, st_.latency_p50_ms), (0.95, st_.latency_p95_ms)):
        want = float(np.quantile(lat_ms, q, method="inverted_cdf"))
        assert got == pytest.approx(want, rel=0.006)
    assert st_.latency_p99_ms == pytest.approx(
        float(np.quantile(lat_ms, 0.99, method="inverted_cdf")), rel=0.006
    )
    assert st_.latency_max_ms == pytest.approx(lat_ms.max())


def rtt_ms(name: str, n: int, seed: int) -> np.ndarray:
    """Sparse ping: network->FC request, FC->network reply; RTTs of the survivors."""
    up, down = duplex_links(load_profile(name), rng(seed))
    out = []
    for k in range(n):
        t0 = 2.0 * k
        down.send(t0, bytes(40))
        got = down.poll(t0 + 1.5)
        if not got:
            continue
        up.send(got[0][0], bytes(40))
        back = up.poll(t0 + 1.99)
        if back:
            out.append((back[0][0] - t0) * 1e3)
    return np.array(out)


def test_esp32_rtt_in_measured_range() -> None:
    rtt = rtt_ms("esp32", 4000, 1)
    assert 2.0 <= float(np.median(rtt)) <= 10.0  # DESIGN.md: RTT 2-10 ms, power save off
    assert float(np.quantile(rtt, 0.95)) <= 10.0


def test_esp32_powersave_rtt_has_dtim_spikes_and_1s_tails() -> None:
    rtt = rtt_ms("esp32-powersave", 4000, 1)
    assert float(np.median(rtt)) > 30.0  # most requests wait for a DTIM wake
    assert 200.0 < float(np.quantile(rtt, 0.99)) < 1500.0
    assert rtt.max() < 2500.0


# -------------------------------------------------------------------- powersave
def powersave_profile(**extra: object) -> LinkProfile:
    return LinkProfile(powersave_dtim_interval_ms=102.4, powersave_awake_window_ms=10.0, **extra)


def expected_wait_s(t: np.ndarray, phase: float, period: float, window: float) -> np.ndarray:
    u = np.mod(t - phase, period)
    return np.where(u < window, 0.0, period - u)


def test_powersave_adds_dtim_wait() -> None:
    n = 10_000
    times = np.cumsum(rng(99).exponential(0.037, n))
    link = Link(powersave_profile(), "net_to_fc", rng(4))
    out = drive(link, times)
    assert len(out) == n
    lat = np.array([d - times[seq_of(p)] for d, p in out])
    period, window = 0.1024, 0.010
    want = expected_wait_s(times, link.powersave_phase_s, period, window)
    order = [seq_of(p) for _, p in out]
    np.testing.assert_allclose(lat, want[order], atol=1e-9)
    # Against the uniform-phase theory: E[w] = (T-W)^2/(2T), E[w^2] = (T-W)^3/(3T).
    mean = (period - window) ** 2 / (2 * period)
    var = (period - window) ** 3 / (3 * period) - mean**2
    assert abs(lat.mean() - mean) < 5 * math.sqrt(var / n)
    dozed = float(np.mean(lat > 0))
    assert abs(dozed - (period - window) / period) < five_sigma(0.9, n)
    # Power save defaults to the AP->station direction only.
    up = Link(powersave_profile(), "fc_to_net", rng(4))
    assert all(d == times[seq_of(p)] for d, p in drive(up, times))
    both = Link(powersave_profile(powersave_direction="both"), "fc_to_net", rng(4))
    assert max(d - times[seq_of(p)] for d, p in drive(both, times)) > 0.05


def test_powersave_missed_beacons_are_geometric() -> None:
    n, miss, period, window = 10_000, 0.3, 0.1024, 0.010
    times = np.cumsum(rng(98).exponential(0.037, n))
    link = Link(powersave_profile(powersave_miss_prob=miss), "net_to_fc", rng(6))
    out = drive(link, times)
    assert [seq_of(p) for _, p in out] == list(range(n))
    d = np.array([t for t, _ in out])
    nominal = expected_wait_s(times, link.powersave_phase_s, period, window)
    assert np.all(d >= times + nominal - 1e-9)
    # A delayed datagram is delivered exactly at a DTIM wake (on the beacon grid).
    late = d > times + 1e-9
    grid = (d[late] - link.powersave_phase_s) / period
    np.testing.assert_allclose(grid, np.round(grid), atol=1e-6)
    # One miss count per wake event, drawn when the first datagram of a doze arrives;
    # later datagrams of the same doze share that wake.
    wakes, first = np.unique(d[late], return_index=True)
    idx = np.flatnonzero(late)[first]
    assert np.all(nominal[idx] > 0)
    k = np.round((d[idx] - times[idx] - nominal[idx]) / period)
    mean, var = miss / (1 - miss), miss / (1 - miss) ** 2
    assert abs(k.mean() - mean) < 5 * math.sqrt(var / len(wakes))
    assert len(wakes) > 2000


# -------------------------------------------------------------------- bandwidth
def test_radio_rate_cap_and_tail_drop() -> None:
    prof = LinkProfile(
        base_latency_ms=1.0, radio_rate_mbps=10.0, airtime_overhead_us=50.0, queue_limit_packets=16
    )
    size = 1000
    t_pkt = size * 8 / 10e6 + 50e-6  # 850 us of airtime per datagram
    times = np.arange(5000) * 400e-6  # offered 2.1x the capacity
    link = Link(prof, "net_to_fc", rng(0))
    out = drive(link, times, size=size)
    st_ = link.stats
    assert st_.queue_drops > 0
    assert st_.datagrams_delivered + st_.queue_drops == len(times)
    d = np.array([t for t, _ in out])
    assert np.all(np.diff(d) >= t_pkt - 1e-12)  # never faster than the airtime
    window = 0.1
    counts = np.searchsorted(d, d + window) - np.arange(len(d))
    assert counts.max() * size <= (window / t_pkt + 1) * size
    throughput = (len(d) - 1) * size / (d[-1] - d[0])
    assert throughput == pytest.approx(size / t_pkt, rel=1e-6)
    # Queueing delay bounded by the FIFO depth.
    lat = d - times[[seq_of(p) for _, p in out]]
    assert lat.max() <= 1e-3 + 17 * t_pkt + 1e-9


def test_radio_byte_queue_limit() -> None:
    prof = LinkProfile(radio_rate_mbps=1.0, queue_limit_bytes=4000)
    link = Link(prof, "net_to_fc", rng(0))
    for _ in range(10):
        link.send(0.0, bytes(1000))
    assert link.stats.queue_drops == 6  # 4 x 1000 bytes fit
    assert len(link.poll(1.0)) == 4


@pytest.mark.parametrize("direction", ["fc_to_net", "net_to_fc"])
def test_uart_cap(direction: str) -> None:
    prof = LinkProfile(uart_baud=921600, uart_buffer_bytes=4096)
    size = 100
    times = np.arange(4000) * 0.5e-3  # 200 kB/s offered, UART carries 92.16 kB/s
    link = Link(prof, direction, rng(0))
    out = drive(link, times, size=size)
    st_ = link.stats
    assert st_.uart_drops > 0
    assert st_.messages_delivered + st_.uart_drops == len(times)
    d = np.array([t for t, _ in out])
    t_msg = size * 10 / 921600
    assert np.all(np.diff(d) >= t_msg - 1e-12)
    assert (len(d) - 1) * size / (d[-1] - d[0]) == pytest.approx(92160, rel=1e-6)
    lat = d - times[[seq_of(p) for _, p in out]]
    assert lat.max() <= (4096 + size) * 10 / 921600 + 1e-9


# --------------------------------------------------------------------- batching
def split(datagram: bytes, size: int = 16) -> list[int]:
    return [seq_of(datagram[i : i + size]) for i in range(0, len(datagram), size)]


def test_batching_flushes_on_count_and_time_since_flush() -> None:
    prof = LinkProfile(batch_max_messages=20, batch_timeout_ms=5.0)  # mavesp8266
    link = Link(prof, "fc_to_net", rng(0))
    link.send(1.0, msg(0))  # after an idle gap: goes out at once, alone
    assert [split(p) for _, p in link.poll(1.0)] == [[0]]
    for k in range(1, 46):
        link.send(1.0, msg(k))
    first = link.poll(1.0)
    assert [split(p) for _, p in first] == [list(range(1, 21)), list(range(21, 41))]
    assert link.next_event_s() == pytest.approx(1.005)
    assert link.poll(1.0049) == []
    last = link.poll(1.005)
    assert [split(p) for _, p in last] == [list(range(41, 46))]
    assert last[0][0] == pytest.approx(1.005)
    assert link.stats.datagrams_sent == 4 and link.stats.messages_delivered == 46


def test_batching_age_and_idle_modes() -> None:
    prof = LinkProfile(batch_max_messages=20, batch_timeout_ms=5.0, batch_flush_mode="age")
    age = Link(prof, "fc_to_net", rng(0))
    for k, t in enumerate([0.0, 0.002, 0.004, 0.006]):
        age.send(t, msg(k))
    out = age.poll(0.1)
    assert [(round(d, 9), split(p)) for d, p in out] == [(0.005, [0, 1, 2]), (0.011, [3])]

    # DroneBridge: 576-byte datagrams or 20 ms without new serial data.
    idle = Link(
        LinkProfile(
            batch_max_messages=1000,
            batch_max_bytes=576,
            batch_timeout_ms=20.0,
            batch_flush_mode="idle",
        ),
        "fc_to_net",
        rng(0),
    )
    for k in range(8):
        idle.send(0.01 * k, msg(k, 100))
    out = idle.poll(1.0)
    # Six 100-byte messages would exceed 576: five go at the sixth's arrival;
    # the last three flush 20 ms after the last one.
    assert [(round(d, 9), split(p, 100)) for d, p in out] == [
        (0.05, [0, 1, 2, 3, 4]),
        (0.09, [5, 6, 7]),
    ]


def test_batching_only_on_fc_to_net() -> None:
    prof = LinkProfile(batch_max_messages=20, batch_timeout_ms=5.0, batch_flush_mode="age")
    link = Link(prof, "net_to_fc", rng(0))
    for k in range(5):
        link.send(0.0, msg(k))
    assert len(link.poll(0.0)) == 5


# --------------------------------------------------------- duplication/reorder
def test_duplication_and_reordering_rates() -> None:
    n, p_dup, p_re = 50_000, 0.05, 0.03
    prof = LinkProfile(
        duplicate_prob=p_dup, duplicate_delay_ms=0.1, reorder_prob=p_re, reorder_delay_ms=50.0
    )
    link = Link(prof, "net_to_fc", rng(8))
    out = drive(link, np.arange(n) * 1e-3)
    seqs = [seq_of(p) for _, p in out]
    seen: set[int] = set()
    dups = reordered = 0
    top = -1
    for s in seqs:
        if s in seen:
            dups += 1
            continue
        seen.add(s)
        if s < top:
            reordered += 1
        top = max(top, s)
    assert len(seen) == n
    st_ = link.stats
    assert (st_.duplicated, st_.reordered) == (dups, reordered)
    assert abs(dups / n - p_dup) < five_sigma(p_dup, n)
    assert abs(reordered / n - p_re) < five_sigma(p_re, n)
    assert [d for d, _ in out] == sorted(d for d, _ in out)


# ------------------------------------------------------------- ideal and seeds
@pytest.mark.parametrize("direction", ["fc_to_net", "net_to_fc"])
def test_ideal_delivers_everything_in_order(direction: str) -> None:
    g = rng(21)
    n = 10_000
    times = np.cumsum(g.exponential(1e-3, n) * (g.random(n) < 0.7))  # with ties
    sizes = g.integers(4, 300, n)
    link = Link(load_profile("ideal"), direction, rng(1))
    out: list[tuple[float, bytes]] = []
    sent = []
    for k, (t, size) in enumerate(zip(times, sizes, strict=True)):
        payload = msg(k, int(size))
        sent.append((float(t), payload))
        link.send(float(t), payload)
        out += link.poll(float(t))
    assert out == sent
    st_ = link.stats
    assert st_.lost == st_.queue_drops == st_.duplicated == st_.reordered == 0
    assert st_.latency_max_ms == 0.0


def run_mixed(seed: int) -> tuple[list, list, object, object]:
    up, down = duplex_links(load_profile("esp32-powersave"), rng(seed))
    times = np.cumsum(rng(1000 + seed).exponential(2e-3, 5000))
    return drive(up, times), drive(down, times), up.stats, down.stats


def test_same_seed_identical_results() -> None:
    a, b = run_mixed(7), run_mixed(7)
    assert a == b
    assert run_mixed(8)[:2] != a[:2]


def test_poll_schedule_does_not_change_results() -> None:
    prof = load_profile("degraded")
    times = np.cumsum(rng(31).exponential(1e-3, 3000))
    for direction in ("fc_to_net", "net_to_fc"):
        every = drive(Link(prof, direction, rng(2)), times)
        lazy = Link(prof, direction, rng(2))
        for k, t in enumerate(times):
            lazy.send(float(t), msg(k))
        at_end = lazy.poll(times[-1] + 1e4)
        sched = Link(prof, direction, rng(2))
        by_event: list[tuple[float, bytes]] = []
        for k, t in enumerate(times):
            while (nxt := sched.next_event_s()) is not None and nxt <= t:
                by_event += sched.poll(nxt)
            sched.send(float(t), msg(k))
        while (nxt := sched.next_event_s()) is not None:
            by_event += sched.poll(nxt)
        assert every == at_end == by_event
        assert all(d[0] <= nxt_d[0] for d, nxt_d in zip(every, every[1:], strict=False))


# ------------------------------------------------------------ down, partitions
def test_set_down_and_partition() -> None:
    link = Link(LinkProfile(base_latency_ms=10.0), "net_to_fc", rng(0))
    link.send(0.0, msg(0))
    link.set_down(True)
    link.send(0.001, msg(1))  # dropped
    link.set_down(False)
    link.partition(0.5, 1.0)
    link.send(0.5, msg(2))  # dropped
    link.send(0.999, msg(3))  # dropped
    link.send(1.0, msg(4))
    out = link.poll(2.0)
    assert [seq_of(p) for _, p in out] == [0, 4]
    assert out[0][0] == pytest.approx(0.010)  # sent before going down, still lands
    assert link.stats.down_drops == 3
    with pytest.raises(ValueError):
        link.partition(2.0, 1.0)


def test_time_must_not_go_backwards() -> None:
    link = Link(LinkProfile(), "fc_to_net", rng(0))
    link.send(1.0, b"x")
    with pytest.raises(ValueError, match="backwards"):
        link.poll(0.5)


# ---------------------------------------------------------------- properties
@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    direction=st.sampled_from(["fc_to_net", "net_to_fc"]),
    loss=st.floats(0.0, 0.5),
    batch=st.integers(1, 30),
    mode=st.sampled_from(["since_flush", "age", "idle"]),
    rate=st.sampled_from([0.0, 1.0, 30.0]),
    qlim=st.integers(0, 8),
    uart=st.sampled_from([0, 115200, 921600]),
    gaps=st.lists(st.floats(0.0, 0.01), min_size=1, max_size=200),
)
def test_conservation_and_causality(
    seed: int,
    direction: str,
    loss: float,
    batch: int,
    mode: str,
    rate: float,
    qlim: int,
    uart: int,
    gaps: list[float],
) -> None:
    prof = LinkProfile(
        base_latency_ms=1.0,
        jitter_median_ms=1.0,
        jitter_log_sigma=1.0,
        tail_prob=0.05,
        tail_scale_ms=5.0,
        tail_alpha=1.1,
        in_order=bool(seed % 2),
        powersave_dtim_interval_ms=50.0 if seed % 3 == 0 else 0.0,
        powersave_awake_window_ms=5.0,
        powersave_direction="both",
        ge_p_good_to_bad=loss,
        ge_r_bad_to_good=0.5,
        radio_rate_mbps=rate,
        queue_limit_packets=qlim,
        reorder_prob=0.1,
        reorder_delay_ms=3.0,
        duplicate_prob=0.1,
        batch_max_messages=batch,
        batch_max_bytes=200,
        batch_timeout_ms=5.0,
        batch_flush_mode=mode,
        uart_baud=uart,
        uart_buffer_bytes=500,
    )
    link = Link(prof, direction, rng(seed))
    times = np.cumsum(gaps)
    out = drive(link, times, size=40)
    st_ = link.stats
    assert link.in_flight == 0
    sent_at = {k: float(t) for k, t in enumerate(times)}
    for d, payload in out:  # causality: nothing arrives before it was sent
        for s in split(payload, 40):
            assert d >= sent_at[s] - 1e-12
    assert st_.datagrams_delivered + st_.duplicated == len(out)
    dropped = st_.lost + st_.queue_drops + st_.down_drops
    if direction == "net_to_fc":
        dropped += st_.uart_drops
    assert st_.datagrams_sent == st_.datagrams_delivered + dropped
    delivered = [s for _, p in out for s in split(p, 40)]
    assert st_.messages_delivered == len(set(delivered)) <= len(delivered)
    assert st_.messages_delivered + st_.uart_drops <= st_.messages_sent


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_stations_on_one_channel_contend_for_airtime() -> None:
    """1 Mbit/s, 100 us per frame, no latency: 1000 bytes take 8.1 ms of air. Two stations
    sending at once on their own channels both deliver at 8.1 ms; on a shared channel the
    second waits for the first, and the channel counts the airtime of both."""
    radio = LinkProfile(radio_rate_mbps=1.0, airtime_overhead_us=100.0)
    payload = bytes(1000)

    def deliveries(channel_a: Channel | None, channel_b: Channel | None) -> list[float]:
        a = Link(radio, "fc_to_net", np.random.default_rng(1), channel=channel_a)
        b = Link(radio, "net_to_fc", np.random.default_rng(2), channel=channel_b)
        a.send(0.0, payload)
        b.send(0.0, payload)
        return [t for link in (a, b) for t, _ in link.poll(1.0)]

    assert deliveries(None, None) == pytest.approx([0.0081, 0.0081])
    shared = Channel()
    assert deliveries(shared, shared) == pytest.approx([0.0081, 0.0162])
    assert shared.busy_s == pytest.approx(0.0162)

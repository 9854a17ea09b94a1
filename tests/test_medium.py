"""The SITL's Wi-Fi medium (``sitl.links.medium``) on real MAVLink traffic, in simulated time.

Seeded: every random check is deterministic; the statistical tolerances are still set from
the sampling error (5 standard deviations), as in test_link_model.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.mavlink import dialect, make_mav
from sitl.links.link import Direction
from sitl.links.medium import (
    BRIDGE_COMPONENT_ID,
    BridgeReporter,
    DeliveryKind,
    WifiMedium,
    split_frames,
)
from sitl.links.profile import jitter_quantile_ms, load_profile, shipped_profiles
from sitl.runtime.loop import build_medium
from sitl.scenario import ScenarioError, load_scenario

# The paper topology's listeners (index -> FCs that hear it), as Fleet.listeners() gives.
LISTENERS = [[1, 2], [2, 3], [1, 3, 4], [1, 2], [3]]
UART_S_PER_BYTE = 10 / 921600


def medium(profile: str = "esp32", seed: int = 1, **kw) -> WifiMedium:
    profiles = [load_profile(profile)] * len(LISTENERS)
    return WifiMedium(profiles, LISTENERS, np.random.default_rng(seed), **kw)


class Fc:
    """Encoders of one FC (its telemetry and broadcasts) and of the GCS talking to it."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.mav = make_mav(sysid, 1)
        self.gcs = make_mav(255, 190)
        self.n_telemetry = 0

    def _pack(self, msg, mav) -> bytes:
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        msg = dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_QUADROTOR, dialect.MAV_AUTOPILOT_GENERIC, 0, 0, 4, 3
        )
        return self._pack(msg, self.mav)

    def telemetry(self) -> bytes:
        """A telemetry packet with unique bytes (ATTITUDE with a running time stamp)."""
        self.n_telemetry += 1
        msg = dialect.MAVLink_attitude_message(self.n_telemetry, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        return self._pack(msg, self.mav)

    def neighbour_state(self, seq: int, t_s: float) -> bytes:
        msg = dialect.MAVLink_formation_neighbour_state_message(
            int(t_s * 1e6), seq, 1.0, 2.0, 0.5, 0.0, 0.1, 0.5, 3.0, seq, 1, -0.5, math.nan
        )
        return self._pack(msg, self.mav)

    def ellipse(self, seq: int) -> bytes:
        msg = dialect.MAVLink_formation_ellipse_message(
            seq, seq, self.sysid, 1, 0.0, 0.0, 1.0, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
        )
        return self._pack(msg, self.gcs)


def drain(m: WifiMedium, from_s: float, step_s: float = 0.005) -> list:
    """Poll every 5 ms (as the SITL does) from ``from_s`` until nothing is left in flight."""
    out = m.poll(from_s)
    t = from_s
    while m.next_event_s() is not None:
        t += step_s
        out += m.poll(t)
    return out


def parse(data: bytes, kind: str | None = None) -> list:
    msgs = [m for m in make_mav(254, 1).parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    return [m for m in msgs if kind is None or m.get_type() == kind]


# ------------------------------------------------------------------------- ideal, bypass
@pytest.mark.parametrize("mode", ["ideal", "bypass"])
def test_ideal_and_bypass_deliver_everything_unchanged_in_order_at_once(mode: str) -> None:
    m = WifiMedium(None, LISTENERS, bypass=True) if mode == "bypass" else medium("ideal")
    fcs = [Fc(s) for s in range(1, 6)]
    sent_up: list[list[bytes]] = [[] for _ in fcs]
    sent_down: list[list[bytes]] = [[] for _ in fcs]
    sent_bc: list[list[bytes]] = [[] for _ in fcs]
    got = []
    for k in range(400):
        now = k * 0.005
        for i, fc in enumerate(fcs):
            hb = fc.heartbeat()
            m.from_fc(i, now, hb)
            sent_up[i].append(hb)
            if k % 7 == i:
                bc = fc.neighbour_state(k, now)
                m.from_fc(i, now, bc, broadcast=True)
                sent_up[i].append(bc)
                sent_bc[i].append(bc)
            if k % 3 == 0:
                e = fc.ellipse(k)
                m.to_fc(i, now, e)
                sent_down[i].append(e)
        deliveries = m.poll(now)
        assert all(d.t_s == now for d in deliveries)  # zero latency
        got += deliveries
    for i in range(5):
        edge = [d.data for d in got if d.kind is DeliveryKind.TO_EDGE and d.index == i]
        assert edge == sent_up[i]  # one packet per datagram, unchanged, in order
        to_fc = [d.data for d in got if d.kind is DeliveryKind.TO_FC and d.index == i]
        assert to_fc == sent_down[i]
        heard = [d for d in got if d.kind is DeliveryKind.TO_LISTENER and d.index == i]
        for src in range(5):
            from_src = [d.data for d in heard if d.source == src]
            assert from_src == (sent_bc[src] if i in LISTENERS[src] else [])
        assert m.broadcast_deliveries(i) == len(sent_bc[i]) * len(LISTENERS[i])
    assert m.in_flight == 0 and m.next_event_s() is None
    for i in range(5):
        up, down, group = m.stats(i)
        assert up.lost == down.lost == group.lost == 0
        assert up.datagrams_delivered == len(sent_up[i])
        assert down.datagrams_delivered == len(sent_down[i])
        assert group.datagrams_delivered == sum(
            len(sent_bc[s]) for s in range(5) if i in LISTENERS[s]
        )


def test_bypass_needs_no_profiles_and_reports_none() -> None:
    m = WifiMedium(None, LISTENERS, bypass=True)
    m.from_fc(0, 0.0, Fc(1).heartbeat())
    assert len(m.poll(0.0)) == 1
    report = m.report(1.0)
    assert report["mode"] == "bypass"
    assert {v["profile"] for v in report["vehicles"]} == {"none"}
    with pytest.raises(ValueError, match="profiles"):
        WifiMedium(None, LISTENERS)


# ------------------------------------------------------------------------- esp32 statistics
def _ecdf_ok(samples: np.ndarray, x: float, q: float, slack: float = 0.0) -> None:
    n = len(samples)
    f = float(np.mean(samples <= x))
    tol = 5 * math.sqrt(q * (1 - q) / n) + slack
    assert abs(f - q) < tol, (f, q, tol)


def _ge_tolerance(p: float, r: float, n: int) -> tuple[float, float]:
    pi = p / (p + r)
    lam = 1 - p - r
    return pi, 5 * math.sqrt(pi * (1 - pi) * (1 + lam) / (1 - lam) / n)


def test_esp32_downlink_latency_and_loss_on_mavlink_traffic() -> None:
    """20 Hz ellipse packets to one FC: latency = radio + airtime + UART; GE loss."""
    profile = load_profile("esp32")
    m = medium("esp32", seed=5)
    fc = Fc(2)
    n = 20_000
    sent = {}
    got = []
    for k in range(n):
        data = fc.ellipse(k)
        sent[data] = k * 0.05
        m.to_fc(1, k * 0.05, data)
        got += m.poll(k * 0.05)
    got += drain(m, n * 0.05)
    originals = {}
    for d in got:
        assert d.kind is DeliveryKind.TO_FC and d.index == 1
        originals.setdefault(d.data, d.t_s)
    size = len(next(iter(sent)))
    offset_ms = (size * UART_S_PER_BYTE + 100e-6 + size * 8 / 40e6) * 1e3
    lat = np.array([(t - sent[data]) * 1e3 - offset_ms for data, t in originals.items()])
    assert lat.min() > profile.base_latency_ms - 1e-6
    for q in (0.5, 0.99):
        # reordering (0.1 %, +3 ms) and tail head-of-line blocking shift the ECDF slightly
        _ecdf_ok(lat, jitter_quantile_ms(profile, q), q, slack=0.002)
    pi, tol = _ge_tolerance(profile.ge_p_good_to_bad, profile.ge_r_bad_to_good, n)
    loss = 1 - len(originals) / n
    assert abs(loss - pi) < tol, (loss, pi, tol)
    down = m.stats(1)[1]
    assert down.lost == n - len(originals) and down.loss_rate == pytest.approx(loss)
    assert down.datagrams_delivered == len(originals)
    assert down.latency_p50_ms == pytest.approx(np.median(lat) + offset_ms, rel=0.02)


def test_esp32_uplink_sparse_packets_go_out_alone_with_the_configured_latency() -> None:
    """Packets 50 ms apart: mavesp8266 batching sends each at once (idle > 5 ms)."""
    profile = load_profile("esp32")
    m = medium("esp32", seed=6)
    fc = Fc(1)
    n = 20_000
    sent = {}
    got = []
    for k in range(n):
        packet = fc.telemetry()
        sent[packet] = k * 0.05
        m.from_fc(0, k * 0.05, packet)
        got += m.poll(k * 0.05)
    got += drain(m, n * 0.05)
    edge = {}
    for d in got:
        assert d.kind is DeliveryKind.TO_EDGE and split_frames(d.data) == [d.data]
        edge.setdefault(d.data, d.t_s)
    size = len(next(iter(sent)))
    offset_ms = (size * UART_S_PER_BYTE + 100e-6 + size * 8 / 40e6) * 1e3
    lat = np.array([(t - sent[data]) * 1e3 - offset_ms for data, t in edge.items()])
    for q in (0.5, 0.99):
        _ecdf_ok(lat, jitter_quantile_ms(profile, q), q, slack=0.002)
    pi, tol = _ge_tolerance(profile.ge_p_good_to_bad, profile.ge_r_bad_to_good, n)
    assert abs((1 - len(edge) / n) - pi) < tol


def test_degraded_broadcast_loss_compounds_uplink_and_each_listeners_downlink() -> None:
    """A broadcast reaches a listener only if both hops deliver it: (1 - l)^2 per listener,
    and the listeners' losses are independent (each has its own downlink)."""
    profile = load_profile("degraded")
    m = medium("degraded", seed=7)
    fc = Fc(3)  # index 2: heard by 1, 3 and 4
    n = 12_000
    for k in range(n):
        m.from_fc(2, k * 0.2, fc.neighbour_state(k, k * 0.2), broadcast=True)
        m.poll(k * 0.2)
    drain(m, n * 0.2)
    pi_bad = profile.ge_p_good_to_bad / (profile.ge_p_good_to_bad + profile.ge_r_bad_to_good)
    hop = 1 - (pi_bad * profile.ge_loss_bad + (1 - pi_bad) * profile.ge_loss_good)
    relayed = m.broadcasts_relayed[2]
    assert relayed == m.stats(2)[0].messages_delivered
    assert relayed / n == pytest.approx(hop, abs=0.03)
    for j in LISTENERS[2]:
        assert m.broadcasts_delivered[2][j] / relayed == pytest.approx(hop, abs=0.03)
    assert m.broadcasts_delivered[2][0] == 0  # not a listener
    # Independent downlinks: the listeners do not lose the same broadcasts.
    assert len({m.broadcasts_delivered[2][j] for j in LISTENERS[2]}) > 1


def test_broadcasts_in_a_batch_are_relayed_without_the_telemetry() -> None:
    """A burst is batched into one datagram; the GCS edge gets it whole, the listeners get
    only the broadcast frames of it."""
    m = medium("esp32", seed=3)
    fc = Fc(1)
    burst = [fc.heartbeat() for _ in range(3)]
    bc = fc.neighbour_state(1, 0.0)
    burst.insert(1, bc)
    m.from_fc(0, 0.0, burst[0])  # goes out alone (nothing flushed in the last 5 ms)
    for packet in burst[1:]:
        m.from_fc(0, 0.0005, packet, broadcast=packet is bc)
    got = drain(m, 0.1)
    edge = [d for d in got if d.kind is DeliveryKind.TO_EDGE]
    assert b"".join(d.data for d in edge) == b"".join(burst)
    assert len(edge) == 2 and split_frames(edge[1].data) == burst[1:]
    heard = [d for d in got if d.kind is DeliveryKind.TO_LISTENER]
    assert sorted(d.index for d in heard) == LISTENERS[0]
    assert all(d.data == bc and d.source == 0 for d in heard)
    kinds = [x.get_type() for x in parse(edge[1].data)]
    assert kinds == ["FORMATION_NEIGHBOUR_STATE", "HEARTBEAT", "HEARTBEAT"]


# ------------------------------------------------------------------------- partitions
def test_a_partition_drops_everything_of_that_fc_and_traffic_resumes() -> None:
    m = medium("esp32", seed=9)
    m.partition(2, 10.0, 15.0)
    fcs = [Fc(s) for s in range(1, 6)]
    got = []
    for k in range(2000):  # 20 s at 100 Hz
        now = k * 0.01
        for i, fc in enumerate(fcs):
            m.from_fc(i, now, fc.neighbour_state(k, now), broadcast=True)
            m.to_fc(i, now, fc.ellipse(k))
        got += m.poll(now)
    got += drain(m, 20.0)

    def times(kind, index, source=None):
        return np.array(
            [
                d.t_s
                for d in got
                if d.kind is kind and d.index == index and (source is None or d.source == source)
            ]
        )

    # Vehicle 3 (index 2): nothing out, nothing in, no broadcast to or from it.
    for t in (
        times(DeliveryKind.TO_EDGE, 2),
        times(DeliveryKind.TO_FC, 2),
        times(DeliveryKind.TO_LISTENER, 2),
        times(DeliveryKind.TO_LISTENER, 1, source=2),
    ):
        inside = t[(t > 10.25) & (t < 15.0)]  # anything in flight at 10 s has landed by then
        assert inside.size == 0
        assert np.any((t >= 15.0) & (t < 15.3))  # resumes at once
        assert np.any((t > 9.7) & (t < 10.0))
    # The others are not affected.
    t1 = times(DeliveryKind.TO_FC, 1)
    assert np.count_nonzero((t1 > 10.25) & (t1 < 15.0)) > 400
    up, down, group = m.stats(2)
    assert up.down_drops > 0 and down.down_drops >= 500  # 5 s of 100 Hz ellipses
    assert group.down_drops > 0
    assert m.report(20.0)["partitions"] == [[3, 10.0, 15.0]]


def test_a_partition_also_applies_in_bypass_mode() -> None:
    m = WifiMedium(None, LISTENERS, bypass=True)
    m.partition(0, 1.0, 2.0)
    fc = Fc(1)
    for t in (0.5, 1.5, 2.5):
        m.from_fc(0, t, fc.neighbour_state(int(t * 10), t), broadcast=True)
        m.to_fc(0, t, fc.ellipse(int(t * 10)))
    got = drain(m, 3.0)
    assert sorted({d.t_s for d in got}) == [0.5, 2.5]


# ------------------------------------------------------------------------- stats
def test_per_link_counts_add_up() -> None:
    m = medium("degraded", seed=4)
    fcs = [Fc(s) for s in range(1, 6)]
    n_to_fc = [0] * 5
    got = []
    rng = np.random.default_rng(0)
    for k in range(6000):  # 30 s: telemetry bursts, sparse broadcasts, 20 Hz downlink
        now = k * 0.005
        for i, fc in enumerate(fcs):
            if k % 4 == i % 4:
                for _ in range(int(rng.integers(1, 6))):
                    m.from_fc(i, now, fc.telemetry())
            if rng.random() < 0.02:
                m.from_fc(i, now, fc.neighbour_state(k, now), broadcast=True)
            if k % 10 == 0:
                m.to_fc(i, now, fc.ellipse(k))
                n_to_fc[i] += 1
        got += m.poll(now)
    got += drain(m, 30.0)
    assert m.in_flight == 0
    report = m.report(30.0)
    relays_from = [0] * 5
    for i in range(5):
        up, down, group = m.stats(i)
        for st in (up, down, group):
            assert st.datagrams_sent == st.transmitted + st.queue_drops + st.down_drops
            assert st.transmitted == st.lost + st.datagrams_delivered  # everything landed
            assert st is group or 0.1 < st.loss_rate < 0.3
        assert (group.transmitted == 0) == (i == 0)  # the leader hears nobody
        edge = [d.data for d in got if d.kind is DeliveryKind.TO_EDGE and d.index == i]
        unique = list(dict.fromkeys(edge))  # duplicates are byte-identical copies
        assert len(edge) == up.datagrams_delivered + up.duplicated
        assert len(unique) == up.datagrams_delivered
        assert sum(len(split_frames(d)) for d in unique) == up.messages_delivered
        bc_frames = sum(
            1 for d in unique for f in split_frames(d) if parse(f, "FORMATION_NEIGHBOUR_STATE")
        )
        assert bc_frames == m.broadcasts_relayed[i] <= m.broadcasts_sent[i]
        relays_from[i] = sum(1 for d in unique if parse(d, "FORMATION_NEIGHBOUR_STATE"))
        to_fc = [d for d in got if d.index == i and d.kind is DeliveryKind.TO_FC]
        assert len(to_fc) == down.datagrams_delivered + down.duplicated
        assert len({d.data for d in to_fc}) == down.datagrams_delivered
        assert down.messages_sent == n_to_fc[i]
        heard = [d for d in got if d.index == i and d.kind is DeliveryKind.TO_LISTENER]
        assert len(heard) == group.datagrams_delivered + group.duplicated
        assert all(d.source >= 0 for d in heard)
        for src in range(5):
            frames = {d.data: len(split_frames(d.data)) for d in heard if d.source == src}
            assert sum(frames.values()) == m.broadcasts_delivered[src][i]
            if i not in LISTENERS[src]:
                assert not frames
        assert report["vehicles"][i]["broadcast_deliveries"] == m.broadcast_deliveries(i)
    for i in range(5):
        # the group link carried one relay per broadcast datagram of a source it hears
        relays_in = sum(relays_from[src] for src in range(5) if i in LISTENERS[src])
        assert m.stats(i)[2].messages_sent == relays_in


def test_bridge_reports_are_formation_link_stats_from_component_240() -> None:
    m = medium("esp32", seed=2)
    fc = Fc(3)
    for k in range(200):
        m.from_fc(2, k * 0.01, fc.heartbeat())
        m.poll(k * 0.01)
    drain(m, 2.0)
    reporter = BridgeReporter(2, 3, period_s=1.0, phase_s=0.4)
    assert not reporter.due(0.3) and reporter.due(0.4) and not reporter.due(0.5)
    assert reporter.schedule.next_s == pytest.approx(1.4)
    assert reporter.due(2.5) and reporter.schedule.stats.skipped == 1  # late: keeps the grid
    assert reporter.schedule.next_s == pytest.approx(3.4) and not reporter.due(3.39)
    up, down, group = m.stats(2)
    packets = reporter.packets(2.5, up, down, group)
    mav = make_mav(255, 190)
    msgs = [mav.parse_char(bytes([b])) for p in packets for b in p]
    msgs = [x for x in msgs if x is not None]
    assert [x.get_type() for x in msgs] == ["FORMATION_LINK_STATS"] * 3
    from_v, to_v, heard = msgs
    for x in msgs:
        assert (x.get_srcSystem(), x.get_srcComponent()) == (3, BRIDGE_COMPONENT_ID)
        assert x.link_id == 2 and x.time_usec == 2_500_000
    assert from_v.direction == dialect.FORMATION_LINK_DIRECTION_FROM_VEHICLE
    assert (from_v.src_system, from_v.dst_system) == (3, 0)
    assert from_v.sent == up.datagrams_sent and from_v.delivered == up.datagrams_delivered
    assert from_v.lost == up.lost and from_v.latency_p50 == pytest.approx(up.latency_p50_ms)
    assert to_v.direction == dialect.FORMATION_LINK_DIRECTION_TO_VEHICLE
    assert (to_v.src_system, to_v.dst_system) == (255, 3)
    assert to_v.sent == 0 and math.isnan(to_v.latency_p50)  # nothing delivered yet
    assert heard.direction == to_v.direction and (heard.src_system, heard.dst_system) == (0, 3)


def test_same_seed_same_deliveries_and_vehicles_draw_independently() -> None:
    def run(seed: int, n_vehicles: int) -> list:
        listeners = [[] for _ in range(n_vehicles)]
        profiles = [load_profile("degraded")] * n_vehicles
        m = WifiMedium(profiles, listeners, np.random.default_rng(seed))
        fc = Fc(1)
        out = []
        for k in range(2000):
            m.to_fc(0, k * 0.01, fc.ellipse(k))
            out += [(d.t_s, d.data) for d in m.poll(k * 0.01)]
        return out + [(d.t_s, d.data) for d in drain(m, 20.0)]

    assert run(1, 5) == run(1, 5)
    assert run(1, 5) == run(1, 10)  # vehicle 1's links do not depend on the fleet size
    assert run(1, 5) != run(2, 5)


def test_split_frames_handles_v1_v2_signed_and_garbage() -> None:
    v2 = Fc(1).heartbeat()
    signed = bytearray(v2)
    signed[2] |= 0x01
    signed += bytes(13)
    v1 = bytes([0xFE, 2, 0, 1, 1, 0, 7, 7, 0, 0])
    assert split_frames(v2 + bytes(signed) + v1) == [v2, bytes(signed), v1]
    assert split_frames(v2 + b"xyz") == [v2, b"xyz"]
    assert split_frames(b"") == []


def test_link_directions() -> None:
    m = medium("esp32")
    assert all(link.direction is Direction.FC_TO_NET for link in m.uplinks)
    assert all(link.direction is Direction.NET_TO_FC for link in m.downlinks + m.grouplinks)
    with pytest.raises(ValueError, match="listener"):
        WifiMedium(None, [[0]], bypass=True)


# ------------------------------------------------------------------------- scenario
def test_scenario_links_section_and_overrides() -> None:
    assert load_scenario("lab").links.profile in shipped_profiles()
    assert load_scenario("paper").links.profile == "ideal"
    s = load_scenario(
        "lab",
        [
            "links.profile=degraded",
            "links.vehicles.3.profile=esp32-powersave",
            "links.vehicles.4.ge_p_good_to_bad=0.05",
            "links.partitions=[[3, 40, 45]]",
            "links.seed_offset=7",
        ],
    )
    links = s.links
    assert links.profile_for(2).name == "degraded"
    assert links.profile_for(3).name == "esp32-powersave"
    assert links.profile_for(4).ge_p_good_to_bad == 0.05
    assert links.partitions == ((3, 40.0, 45.0),)
    m = build_medium(links, LISTENERS, seed=0)
    assert [p.name for p in m.profiles] == [
        "degraded",
        "degraded",
        "esp32-powersave",
        "degraded",
        "degraded",
    ]
    assert m.partitions == [(2, 40.0, 45.0)]
    # seed_offset changes the links' stream
    lossy = ["links.profile=degraded"]
    a = build_medium(load_scenario("lab", lossy).links, LISTENERS, seed=0)
    b = build_medium(load_scenario("lab", [*lossy, "links.seed_offset=1"]).links, LISTENERS, seed=0)
    fc = Fc(1)
    for k in range(300):
        e = fc.ellipse(k)
        a.to_fc(0, k * 0.01, e)
        b.to_fc(0, k * 0.01, e)
    ta = [d.t_s for d in drain(a, 3.0)]
    tb = [d.t_s for d in drain(b, 3.0)]
    assert ta != tb


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("links.profil=esp32", "links.profil: unknown key"),
        ("links.profile=wifi7", "links.profile: unknown link profile 'wifi7'"),
        ("links.vehicles.3.profile=nope", "links.vehicles.3.profile: unknown link profile"),
        ("links.vehicles.3.ge_p=0.1", "links.vehicles.3.ge_p: unknown key"),
        ("links.overrides.ge_loss_bad=2", "links.overrides.ge_loss_bad: must be <= 1"),
        ("links.partitions=[[3, 45, 40]]", "links.partitions.1"),
        ("links.partitions=[[3, 45]]", "links.partitions.1"),
        ("links.vehicles.x.profile=ideal", "links.vehicles.x"),
        ("links.seed_offset=-1", "links.seed_offset"),
        ("links.seed_offset=0.5", "links.seed_offset: expected an integer"),
    ],
)
def test_bad_links_keys_are_named(override: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message.replace(".", r"\.")):
        load_scenario("lab", [override])


def test_build_medium_rejects_vehicles_that_do_not_exist() -> None:
    links = load_scenario("lab", ["links.partitions=[[9, 1, 2]]"]).links
    with pytest.raises(ValueError, match=r"links\.partitions\.1: no vehicle 9"):
        build_medium(links, LISTENERS, seed=0)
    links = load_scenario("lab", ["links.vehicles.7.profile=ideal"]).links
    with pytest.raises(ValueError, match=r"links\.vehicles\.7"):
        build_medium(links, LISTENERS, seed=0)


def test_restarted_links_keep_the_partitions_ahead_and_the_down_state() -> None:
    m = medium("esp32", seed=4)
    fc = Fc(2)
    m.partition(1, 5.0, 6.0)
    m.set_down(1, True)
    assert m.down == {1}
    old = m.restart_links(1, load_profile("degraded"), np.random.default_rng(9), now_s=2.0)
    assert old is not None and old.name == "esp32" and m.profiles[1].name == "degraded"
    m.from_fc(1, 2.0, fc.heartbeat())  # still off the air
    assert m.uplinks[1].stats.down_drops == 1
    m.set_down(1, False)
    m.from_fc(1, 5.5, fc.heartbeat())  # inside the partition, kept for the new links
    assert m.uplinks[1].stats.down_drops == 1 + 1 and m.down == set()
    m.from_fc(1, 6.5, fc.heartbeat())
    assert m.uplinks[1].in_flight == 1
    with pytest.raises(ValueError, match="bypassed"):
        WifiMedium(None, LISTENERS, bypass=True).restart_links(
            0, load_profile("esp32"), np.random.default_rng(1), 0.0
        )


@pytest.mark.parametrize("profile", ["esp32", "degraded", "esp32-powersave"])
def test_scheduled_poll_delivers_exactly_as_a_scan_of_every_active_link(profile: str) -> None:
    """The heap-driven poll against the scan of every link with something in flight (the
    oracle): random telemetry, broadcasts (some the same bytes again) and GCS datagrams,
    polls at irregular times (several at one time, long gaps past the tag horizon)."""
    from medium_oracle import ScanningMedium

    profiles = [load_profile(profile)] * len(LISTENERS)
    fast = WifiMedium(profiles, LISTENERS, np.random.default_rng(5))
    scan = ScanningMedium(profiles, LISTENERS, np.random.default_rng(5))
    fcs = [Fc(s) for s in range(1, 6)]
    plan = np.random.default_rng(11)
    now, delivered = 0.0, 0
    last: list[bytes | None] = [None] * 5
    for k in range(3000):
        now += (
            0.0
            if plan.random() < 0.1
            else float(plan.choice([0.001, 0.005, 0.02, 11.0], p=[0.3, 0.6, 0.09, 0.01]))
        )
        for i, fc in enumerate(fcs):
            r = plan.random()
            if r < 0.4:
                packet = fc.telemetry()
                broadcast = False
            elif r < 0.5:
                packet = last[i] = fc.neighbour_state(k, now)
                broadcast = True
            elif r < 0.55:  # the same bytes again (a bridge's retry would look like this)
                packet = last[i] or fc.neighbour_state(k, now)
                broadcast = True
            elif r < 0.7:
                datagram = fc.ellipse(k)
                fast.to_fc(i, now, datagram)
                scan.to_fc(i, now, datagram)
                continue
            else:
                continue
            fast.from_fc(i, now, packet, broadcast)
            scan.from_fc(i, now, packet, broadcast)
        got, want = fast.poll(now), scan.poll(now)
        assert got == want, f"poll {k} at {now:.3f} s"
        delivered += len(got)
        assert fast.next_event_s() == scan.next_event_s()
    assert delivered > 5000
    assert fast.broadcasts_delivered == scan.broadcasts_delivered
    assert fast.broadcasts_relayed == scan.broadcasts_relayed
    assert sum(fast.broadcasts_relayed) > 500
    for i in range(5):
        assert fast.stats(i) == scan.stats(i)

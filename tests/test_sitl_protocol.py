"""The SITL's standard MAVLink services over real UDP, driven by pymavlink's own mavutil.

Every test talks to a ``formation sitl`` subprocess through a vehicle's API port. The
standard parts use ``mavutil.mavlink_connection("udpout:...")`` with pymavlink's bundled
*common* dialect (a client not written in this project); ``MavClient`` (project dialect)
is used only where a project message (FORMATION_ELLIPSE) or raw bytes are needed.

One module-scoped SITL (``--speed 1``) serves the tests that do not interfere, each on its
own vehicle: parameters on 1, missions on 2, commands and flight on 3, stream rates on 4,
TIMESYNC and addressing on 5. Restart persistence and the malformed-datagram counters
need SITLs of their own.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
from mav_client import MavClient
from pymavlink import mavutil
from pymavlink.dialects.v20 import common
from sitl_harness import SitlHandle, running_sitl

from firmware_model.fc.fc_params import all_params
from firmware_model.mavlink import param_encoding, world_to_mission_local

C = common  # pymavlink's bundled common.xml: constants and message classes
GCS_SYSID, GCS_COMPID = 255, 190
FC_COMPID = 1
Msg = C.MAVLink_message


class NotReceivedError(AssertionError):
    """An expected message did not arrive in time."""


# ---------------------------------------------------------------- a standard client


class StdClient:
    """A pymavlink ``mavutil`` UDP connection (common dialect) to one vehicle's API port."""

    def __init__(self, port: int, sysid: int) -> None:
        os.environ["MAVLINK20"] = "1"  # mavutil picks its MAVLink 2 dialect modules from this
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="common",
        )
        self.mav = self.conn.mav
        self.sysid = sysid
        self.conn.target_system = sysid
        self.conn.target_component = FC_COMPID
        self.heartbeat()  # the API port answers whoever sends to it: telemetry follows
        self.recv(None, 10.0)

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, C.MAV_STATE_ACTIVE)

    def recv(
        self,
        kinds: str | Sequence[str] | None,
        timeout_s: float,
        where: Callable[[Msg], bool] | None = None,
        on_idle: Callable[[], None] | None = None,
    ) -> Msg:
        """The next message of ``kinds`` (None: any) from this vehicle matching ``where``."""
        kinds = [kinds] if isinstance(kinds, str) else None if kinds is None else list(kinds)
        deadline = time.monotonic() + timeout_s
        idle_at = 0.0
        while True:
            now = time.monotonic()
            if now > deadline:
                what = "/".join(kinds or ["message"])
                raise NotReceivedError(f"no {what} from vehicle {self.sysid} in {timeout_s} s")
            if on_idle is not None and now >= idle_at:
                on_idle()
                idle_at = now + 0.1
            msg = self.conn.recv_match(type=kinds, blocking=True, timeout=min(0.1, deadline - now))
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            if msg.get_srcComponent() == FC_COMPID and (where is None or where(msg)):
                return msg

    def collect(self, kinds: str | Sequence[str], seconds: float) -> list[Msg]:
        """Every message of ``kinds`` from this vehicle arriving within ``seconds``."""
        out = []
        end = time.monotonic() + seconds
        while True:
            try:
                out.append(self.recv(kinds, max(0.0, end - time.monotonic())))
            except NotReceivedError:
                return out

    def drain(self) -> None:
        """Discard everything already received (socket buffer and parser)."""
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(
        self, command: int, *params: float, confirmation: int = 0, target: int | None = None
    ) -> None:
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        target = self.sysid if target is None else target
        self.mav.command_long_send(target, FC_COMPID, command, confirmation, *values)

    def ack(
        self,
        command: int,
        timeout_s: float = 3.0,
        final: bool = True,
        on_idle: Callable[[], None] | None = None,
    ) -> Msg:
        """The next COMMAND_ACK for ``command`` (with ``final``: IN_PROGRESS skipped)."""
        ack = self.recv(
            "COMMAND_ACK",
            timeout_s,
            lambda m: m.command == command and not (final and m.result == C.MAV_RESULT_IN_PROGRESS),
            on_idle,
        )
        assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
        return ack

    def run(self, command: int, *params: float, timeout_s: float = 3.0) -> Msg:
        """Send a command and return its final COMMAND_ACK."""
        self.command(command, *params)
        return self.ack(command, timeout_s)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory) -> Iterator[SitlHandle]:
    with running_sitl(tmp_path_factory.mktemp("protocol"), "--scenario", "lab") as handle:
        yield handle
    output = "\n".join(handle.lines)
    assert "Traceback" not in output, f"an FC handler failed:\n{output}"


@pytest.fixture
def client_factory(sitl: SitlHandle) -> Iterator[Callable[[int], StdClient]]:
    clients: list[StdClient] = []

    def make(sysid: int) -> StdClient:
        clients.append(StdClient(sitl.api_port(sysid), sysid))
        return clients[-1]

    yield make
    for c in clients:
        c.close()


# ---------------------------------------------------------------- parameters

TABLE = all_params()
EXPECTED_COUNT = len(TABLE)


def read_param(c: StdClient, name: str | None = None, index: int = -1) -> Msg:
    """PARAM_REQUEST_READ by name (index -1) or by index, retried like a GCS does."""
    for _ in range(3):
        c.conn.param_fetch_one(name if name is not None else index)
        try:
            return c.recv(
                "PARAM_VALUE",
                1.0,
                lambda m: m.param_id == name if name is not None else m.param_index == index,
            )
        except NotReceivedError:
            continue
    raise NotReceivedError(f"parameter {name or index} not answered after 3 requests")


def set_param(c: StdClient, name: str, value: float, ptype: int = C.MAV_PARAM_TYPE_REAL32) -> Msg:
    """PARAM_SET of ``value`` byte-wise as ``ptype`` (a value the type cannot hold, e.g.
    0.5 as INT32, goes as the raw float); returns the echo (PARAM_VALUE of that parameter)."""
    try:
        field = param_encoding.encode(value, ptype)
    except param_encoding.ParamEncodingError:
        field = value
    c.conn.param_set_send(name, field, ptype)
    return c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == name)


def value_of(msg: Msg) -> float:
    """The number a PARAM_VALUE carries (byte-wise)."""
    return param_encoding.decode(msg.param_value, msg.param_type)


@dataclass
class ParamFetch:
    count: int
    stream: Counter
    """How often each index arrived in the PARAM_REQUEST_LIST stream."""
    values: dict[int, tuple[str, float, int]]
    """index -> (name, number decoded byte-wise, param_type)."""
    rerequested: list[int]


def fetch_all(c: StdClient, lose: Callable[[int], bool] = lambda i: False) -> ParamFetch:
    """PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for what is missing (QGC, MAVProxy).

    ``lose(index)`` drops values on reception, as a lossy link would, so that the
    re-request path runs even on loopback.
    """
    c.mav.param_request_list_send(c.sysid, FC_COMPID)
    counts: set[int] = set()
    stream: Counter = Counter()
    values: dict[int, tuple[str, float, int]] = {}
    first = True
    while True:
        try:  # the stream is complete once it has been idle for 0.5 s
            msg = c.recv("PARAM_VALUE", 3.0 if first else 0.5)
        except NotReceivedError:
            break
        first = False
        counts.add(msg.param_count)
        stream[msg.param_index] += 1
        if not lose(msg.param_index):
            values[msg.param_index] = (msg.param_id, value_of(msg), msg.param_type)
    assert len(counts) == 1, f"param_count changed during the stream: {counts}"
    (count,) = counts
    missing = sorted(set(range(count)) - values.keys())
    rerequested = list(missing)
    for _ in range(3):
        if not missing:
            break
        for index in missing:
            c.conn.param_fetch_one(index)
        wanted = set(missing)
        deadline = time.monotonic() + 1.0
        while wanted:
            try:
                msg = c.recv(
                    "PARAM_VALUE",
                    max(0.0, deadline - time.monotonic()),
                    lambda m, w=wanted: m.param_index in w,
                )
            except NotReceivedError:
                break
            values[msg.param_index] = (msg.param_id, value_of(msg), msg.param_type)
            wanted.discard(msg.param_index)
        missing = sorted(wanted)
    return ParamFetch(count, stream, values, rerequested)


def test_parameter_list_is_complete_with_stable_indices(client_factory) -> None:
    c = client_factory(1)
    lossy = fetch_all(c, lose=lambda i: i % 7 == 3)
    assert lossy.count == EXPECTED_COUNT
    assert sorted(lossy.stream) == list(range(EXPECTED_COUNT))
    assert set(lossy.stream.values()) == {1}, "every index exactly once in the stream"
    assert lossy.rerequested == [i for i in range(EXPECTED_COUNT) if i % 7 == 3]
    assert sorted(lossy.values) == list(range(EXPECTED_COUNT))
    names = [lossy.values[i][0] for i in range(EXPECTED_COUNT)]
    assert names == [p.name for p in TABLE]
    for i, p in enumerate(TABLE):
        wanted = C.MAV_PARAM_TYPE_INT32 if p.kind == "int" else C.MAV_PARAM_TYPE_REAL32
        assert lossy.values[i][2] == wanted, p.name
        number = lossy.values[i][1]  # decoded byte-wise
        assert p.min <= number <= p.max, (p.name, number)

    again = fetch_all(c)
    assert again.rerequested == []
    assert again.values == lossy.values, "same names, indices and values on a second fetch"


def test_parameter_read_by_name_and_by_index(client_factory) -> None:
    c = client_factory(1)
    index = [p.name for p in TABLE].index("FS_GCS_TIMEOUT")
    by_name = read_param(c, name="FS_GCS_TIMEOUT")
    assert (by_name.param_index, by_name.param_count) == (index, EXPECTED_COUNT)
    by_index = read_param(c, index=index)
    assert by_index.param_id == "FS_GCS_TIMEOUT"
    assert by_index.param_value == by_name.param_value
    last = read_param(c, index=EXPECTED_COUNT - 1)
    assert last.param_id == TABLE[-1].name

    # unknown name / index: no answer (as PX4 and ArduPilot); the marker read sent after
    # them is answered, and the FC answers in order, so nothing else is coming
    c.mav.param_request_read_send(1, FC_COMPID, b"NO_SUCH_PARAM", -1)
    c.mav.param_request_read_send(1, FC_COMPID, b"", EXPECTED_COUNT)
    c.conn.param_fetch_one("FORM_K3")
    seen = []
    c.recv("PARAM_VALUE", 2.0, lambda m: seen.append(m) or m.param_id == "FORM_K3")
    assert [m.param_id for m in seen] == ["FORM_K3"]


def test_parameter_set_round_trips_and_rejections_echo_the_old_value(client_factory) -> None:
    c = client_factory(1)
    echo = set_param(c, "FORM_K2", 0.75)
    assert (echo.param_value, echo.param_type) == (0.75, C.MAV_PARAM_TYPE_REAL32)
    assert echo.param_count == EXPECTED_COUNT
    assert read_param(c, name="FORM_K2").param_value == 0.75

    echo = set_param(c, "ETM_PRED", 1, C.MAV_PARAM_TYPE_INT32)  # byte-wise: bits 0x00000001
    assert (value_of(echo), echo.param_type) == (1.0, C.MAV_PARAM_TYPE_INT32)
    assert read_param(c, name="ETM_PRED").param_value == param_encoding.encode(1, 6)
    echo = set_param(c, "FS_ACTION", 2, C.MAV_PARAM_TYPE_INT32)
    assert value_of(echo) == 2.0

    old_umin = value_of(read_param(c, name="FORM_UMIN"))
    old_umax = value_of(read_param(c, name="FORM_UMAX"))
    rejected = [
        ("FORM_K2", 1000.0, C.MAV_PARAM_TYPE_REAL32, 0.75),  # above the maximum (50)
        ("FORM_K2", -1.0, C.MAV_PARAM_TYPE_REAL32, 0.75),  # below the minimum
        ("FORM_K2", math.nan, C.MAV_PARAM_TYPE_REAL32, 0.75),  # not finite
        ("ETM_PRED", 0.5, C.MAV_PARAM_TYPE_REAL32, 1.0),  # not an integer
        ("ETM_PRED", 1.0, C.MAV_PARAM_TYPE_INT64, 1.0),  # 64-bit: no PARAM_SET type
        ("ETM_PRED", 7, C.MAV_PARAM_TYPE_INT32, 1.0),  # out of range
        ("FS_ACTION", 1.5, C.MAV_PARAM_TYPE_REAL32, 2.0),  # non-integer, whatever the type
        ("FORM_UMIN", old_umax + 1.0, C.MAV_PARAM_TYPE_REAL32, old_umin),  # UMIN > UMAX
    ]
    for name, value, ptype, old in rejected:
        echo = set_param(c, name, value, ptype)
        assert value_of(echo) == pytest.approx(old, rel=1e-6), (name, value)
        assert value_of(read_param(c, name=name)) == pytest.approx(old, rel=1e-6)


def test_parameters_and_mission_survive_a_restart(tmp_path: Path) -> None:
    flash = tmp_path / "flash"
    with running_sitl(tmp_path / "first", "--scenario", "lab", flash_dir=flash) as first:
        c = StdClient(first.api_port(3), 3)
        defaults = {n: value_of(read_param(c, name=n)) for n in ("FORM_K3", "FS_ACTION")}
        assert set_param(c, "FORM_K3", 0.125).param_value == 0.125
        assert value_of(set_param(c, "FS_ACTION", 2, C.MAV_PARAM_TYPE_INT32)) == 2.0
        assert upload(c, GOOD_MISSION).type == C.MAV_MISSION_ACCEPTED
        c.close()
    with running_sitl(tmp_path / "second", "--scenario", "lab", flash_dir=flash) as second:
        c = StdClient(second.api_port(3), 3)
        assert read_param(c, name="FORM_K3").param_value == 0.125
        assert value_of(read_param(c, name="FS_ACTION")) == 2.0
        assert download(c) == GOOD_MISSION
        other = StdClient(second.api_port(2), 2)  # the other vehicles' values are their own
        assert read_param(other, name="FORM_K3").param_value == defaults["FORM_K3"]
        assert value_of(read_param(other, name="FS_ACTION")) == defaults["FS_ACTION"]
        other.close()
        c.close()


# ---------------------------------------------------------------- missions


@dataclass(frozen=True)
class Item:
    """The MISSION_ITEM_INT fields a mission round trip must preserve."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0

    @classmethod
    def of(cls, msg: Msg) -> Item:
        return cls(
            msg.command,
            msg.frame,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.x,
            msg.y,
            msg.z,
        )


NED = C.MAV_FRAME_LOCAL_NED
ORBIT = 42800  # MAV_CMD_NAV_FORMATION_ORBIT (docs/protocol.md 5.1; not in common.xml)
SLOT = 42801  # MAV_CMD_DO_FORMATION_SLOT
CENTRE = world_to_mission_local(0.5, -0.25)  # world x east 0.5 m, y north -0.25 m
assert CENTRE == (-2500, 5000)  # LOCAL_NED: x = north * 1e4, y = east * 1e4

TAKEOFF = Item(C.MAV_CMD_NAV_TAKEOFF, NED, z=-1.5)  # LOCAL_NED z is down
GOOD_MISSION = [
    TAKEOFF,
    Item(SLOT, C.MAV_FRAME_MISSION, 0.5, -1.0, -1.0, 1.0),
    Item(ORBIT, NED, 3.0, 2.0, 0.25, 0.0, *CENTRE, -1.5),
    Item(C.MAV_CMD_NAV_LAND, NED),
]
OTHER_MISSION = [
    Item(C.MAV_CMD_NAV_TAKEOFF, C.MAV_FRAME_LOCAL_ENU, z=2.0),
    Item(ORBIT, C.MAV_FRAME_LOCAL_ENU, 4.0, 1.0, 0.0, 0.75, 10000, -20000, 2.0),
]

Reply = Callable[[int], tuple[int, Item] | None]


@dataclass
class Upload:
    type: int
    """MISSION_ACK result."""
    requests: list[int]
    """seq of every MISSION_REQUEST_INT received."""
    seconds: float


def send_item(c: StdClient, seq: int, item: Item, mission_type: int = 0) -> None:
    c.mav.mission_item_int_send(
        c.sysid,
        FC_COMPID,
        seq,
        item.frame,
        item.command,
        int(seq == 0),
        1,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        mission_type,
    )


def upload(
    c: StdClient,
    items: Sequence[Item],
    count: int | None = None,
    reply: Reply | None = None,
    mission_type: int = C.MAV_MISSION_TYPE_MISSION,
) -> Upload:
    """MISSION_COUNT, answer each MISSION_REQUEST_INT (``reply`` may lie or stay silent)."""
    count = len(items) if count is None else count
    reply = reply or (lambda seq: (seq, items[seq]))
    start = time.monotonic()
    c.mav.mission_count_send(c.sysid, FC_COMPID, count, mission_type)
    requests = []
    while True:
        msg = c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 3.0)
        assert msg.get_type() != "MISSION_REQUEST", "the FC must never send the legacy request"
        assert (msg.target_system, msg.target_component) == (GCS_SYSID, GCS_COMPID)
        assert msg.mission_type == mission_type
        if msg.get_type() == "MISSION_ACK":
            return Upload(msg.type, requests, time.monotonic() - start)
        requests.append(msg.seq)
        answer = reply(msg.seq)
        if answer is not None:
            send_item(c, *answer, mission_type=mission_type)


def download(c: StdClient, legacy_requests: bool = False) -> list[Item]:
    """MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST(_INT) each -> MISSION_ACK."""
    c.mav.mission_request_list_send(c.sysid, FC_COMPID, C.MAV_MISSION_TYPE_MISSION)
    count = c.recv("MISSION_COUNT", 2.0).count
    items = []
    for seq in range(count):
        for _ in range(3):
            if legacy_requests:
                c.mav.mission_request_send(c.sysid, FC_COMPID, seq, C.MAV_MISSION_TYPE_MISSION)
            else:
                c.mav.mission_request_int_send(c.sysid, FC_COMPID, seq, C.MAV_MISSION_TYPE_MISSION)
            try:
                msg = c.recv("MISSION_ITEM_INT", 1.0, lambda m, s=seq: m.seq == s)
                break
            except NotReceivedError:
                continue
        else:
            raise NotReceivedError(f"mission item {seq} not received")
        assert msg.mission_type == C.MAV_MISSION_TYPE_MISSION
        items.append(Item.of(msg))
    c.mav.mission_ack_send(c.sysid, FC_COMPID, C.MAV_MISSION_ACCEPTED, C.MAV_MISSION_TYPE_MISSION)
    return items


@pytest.fixture
def vehicle2(client_factory) -> StdClient:
    """Vehicle 2 with GOOD_MISSION stored."""
    c = client_factory(2)
    result = upload(c, GOOD_MISSION)
    assert (result.type, result.requests) == (C.MAV_MISSION_ACCEPTED, [0, 1, 2, 3])
    return c


def test_mission_upload_and_download_round_trip(vehicle2: StdClient) -> None:
    c = vehicle2
    assert download(c) == GOOD_MISSION
    assert download(c, legacy_requests=True) == GOOD_MISSION  # answered with MISSION_ITEM_INT
    # MISSION_CURRENT reports the stored mission
    current = c.recv("MISSION_CURRENT", 3.0)
    assert current.seq == 0
    # another mission (LOCAL_ENU frame, raw x/y kept) replaces it whole
    assert upload(c, OTHER_MISSION).type == C.MAV_MISSION_ACCEPTED
    assert download(c) == OTHER_MISSION
    assert upload(c, GOOD_MISSION).type == C.MAV_MISSION_ACCEPTED
    assert download(c) == GOOD_MISSION


def _bad(items: list[Item], index: int, **changes: float) -> list[Item]:
    out = list(items)
    out[index] = replace(out[index], **changes)
    return out


BAD_ITEMS = {
    "unsupported command": (
        [TAKEOFF, Item(C.MAV_CMD_DO_JUMP, C.MAV_FRAME_MISSION, 1.0, 1.0)],
        C.MAV_MISSION_UNSUPPORTED,
    ),
    "unsupported frame": (
        _bad(GOOD_MISSION, 0, frame=C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
        C.MAV_MISSION_UNSUPPORTED_FRAME,
    ),
    "slot item in a local frame": (
        _bad(GOOD_MISSION, 1, frame=NED),
        C.MAV_MISSION_UNSUPPORTED_FRAME,
    ),
    "negative semi-major": (_bad(GOOD_MISSION, 2, param1=-3.0), C.MAV_MISSION_INVALID_PARAM1),
    "zero semi-minor": (_bad(GOOD_MISSION, 2, param2=0.0), C.MAV_MISSION_INVALID_PARAM2),
    "orbit speed too high": (_bad(GOOD_MISSION, 2, param4=100.0), C.MAV_MISSION_INVALID_PARAM4),
    "altitude positive in LOCAL_NED (below ground)": (
        _bad(GOOD_MISSION, 0, z=1.5),
        C.MAV_MISSION_INVALID_PARAM7,
    ),
    "slot direction 0": (_bad(GOOD_MISSION, 1, param3=0.0), C.MAV_MISSION_INVALID_PARAM3),
    "slot failsafe action 3": (_bad(GOOD_MISSION, 1, param4=3.0), C.MAV_MISSION_INVALID_PARAM4),
}


@pytest.mark.parametrize("case", list(BAD_ITEMS))
def test_mission_item_rejections_keep_the_stored_mission(vehicle2: StdClient, case: str) -> None:
    items, code = BAD_ITEMS[case]
    bad_seq = next(i for i, (a, b) in enumerate(zip(items, GOOD_MISSION, strict=False)) if a != b)
    result = upload(vehicle2, items)
    assert result.type == code
    assert result.requests == list(range(bad_seq + 1)), "rejected on arrival of the bad item"
    assert download(vehicle2) == GOOD_MISSION


def test_mission_too_many_items_is_no_space(vehicle2: StdClient) -> None:
    result = upload(vehicle2, [], count=501)  # capacity 500
    assert (result.type, result.requests) == (C.MAV_MISSION_NO_SPACE, [])
    assert download(vehicle2) == GOOD_MISSION


def test_mission_item_beyond_count_is_invalid_sequence(vehicle2: StdClient) -> None:
    result = upload(vehicle2, GOOD_MISSION[:2], reply=lambda seq: (5, TAKEOFF))
    assert (result.type, result.requests) == (C.MAV_MISSION_INVALID_SEQUENCE, [0])
    assert download(vehicle2) == GOOD_MISSION


def test_mission_out_of_sequence_items_end_in_invalid_sequence(vehicle2: StdClient) -> None:
    # always item 2 while the FC wants 0: re-requested at once, 5 retries, then given up
    result = upload(vehicle2, OTHER_MISSION + [TAKEOFF], reply=lambda seq: (2, TAKEOFF))
    assert result.type == C.MAV_MISSION_INVALID_SEQUENCE
    assert result.requests == [0] * 6
    assert result.seconds < 1.0, "re-requested at once, not after the item timeout"
    assert download(vehicle2) == GOOD_MISSION


def test_mission_upload_without_items_times_out_after_retries(vehicle2: StdClient) -> None:
    result = upload(vehicle2, OTHER_MISSION, reply=lambda seq: None)
    assert result.type == C.MAV_MISSION_OPERATION_CANCELLED
    assert result.requests == [0] * 20, "the request and a retry every 250 ms for 5 s"
    assert 4.7 < result.seconds < 7.0, "5 s without progress (simulated = wall time at speed 1)"
    assert download(vehicle2) == GOOD_MISSION


def test_mission_upload_abandoned_midway_keeps_the_stored_mission(vehicle2: StdClient) -> None:
    four = [*OTHER_MISSION, TAKEOFF, TAKEOFF]
    result = upload(vehicle2, four, reply=lambda seq: (seq, four[seq]) if seq < 2 else None)
    assert result.type == C.MAV_MISSION_OPERATION_CANCELLED
    assert result.requests == [0, 1] + [2] * 20
    assert download(vehicle2) == GOOD_MISSION


def test_mission_upload_cancelled_by_the_client(vehicle2: StdClient) -> None:
    c = vehicle2
    c.mav.mission_count_send(c.sysid, FC_COMPID, 2, C.MAV_MISSION_TYPE_MISSION)
    assert c.recv("MISSION_REQUEST_INT", 2.0).seq == 0
    send_item(c, 0, OTHER_MISSION[0])
    assert c.recv("MISSION_REQUEST_INT", 2.0).seq == 1
    c.mav.mission_ack_send(
        c.sysid, FC_COMPID, C.MAV_MISSION_OPERATION_CANCELLED, C.MAV_MISSION_TYPE_MISSION
    )
    # no retry and no ACK follow within well over the 250 ms item timeout
    assert c.collect(["MISSION_REQUEST_INT", "MISSION_ACK"], 0.8) == []
    send_item(c, 1, OTHER_MISSION[1])  # a late item of the cancelled upload is ignored
    assert download(c) == GOOD_MISSION


def test_mission_new_count_restarts_an_upload(vehicle2: StdClient) -> None:
    c = vehicle2
    c.mav.mission_count_send(c.sysid, FC_COMPID, 4, C.MAV_MISSION_TYPE_MISSION)
    assert c.recv("MISSION_REQUEST_INT", 2.0).seq == 0
    send_item(c, 0, GOOD_MISSION[0])
    assert c.recv("MISSION_REQUEST_INT", 2.0).seq == 1
    result = upload(c, OTHER_MISSION)
    assert (result.type, result.requests) == (C.MAV_MISSION_ACCEPTED, [0, 1])
    assert download(c) == OTHER_MISSION


def test_fence_and_rally_items_are_unsupported(vehicle2: StdClient) -> None:
    c = vehicle2
    for mission_type in (C.MAV_MISSION_TYPE_FENCE, C.MAV_MISSION_TYPE_RALLY):
        c.mav.mission_count_send(c.sysid, FC_COMPID, 1, mission_type)
        ack = c.recv("MISSION_ACK", 2.0)
        assert (ack.type, ack.mission_type) == (C.MAV_MISSION_UNSUPPORTED, mission_type)
        c.mav.mission_request_list_send(c.sysid, FC_COMPID, mission_type)
        count = c.recv("MISSION_COUNT", 2.0)
        assert (count.count, count.mission_type) == (0, mission_type)
    assert download(c) == GOOD_MISSION


# ---------------------------------------------------------------- commands

HOLD, MISSION = 4 << 16 | 3 << 24, 4 << 16 | 4 << 24  # PX4 layout: AUTO.LOITER, AUTO.MISSION
BOOT, STANDBY, ACTIVE = C.MAV_STATE_BOOT, C.MAV_STATE_STANDBY, C.MAV_STATE_ACTIVE
ARMED_FLAG = C.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
UNKNOWN_COMMAND = C.MAV_CMD_DO_SET_SERVO
LAB_ELLIPSE = (0.0, 0.0, 3.0, 2.0, 0.0)


def test_every_supported_command_is_acknowledged(sitl: SitlHandle, client_factory) -> None:
    c = client_factory(3)
    side = MavClient(sitl.api_port(3))  # project dialect: FORMATION_ELLIPSE
    ellipse_seq = [0]

    def gcs() -> None:  # what a ground station keeps doing: heartbeat and ellipse
        ellipse_seq[0] += 1
        c.heartbeat()
        side.ellipse(ellipse_seq[0], 3, *LAB_ELLIPSE)
        side.pump(0.0)
        side.inbox.clear()

    def mode(custom_mode: int, status: int, armed: bool, timeout_s: float = 10.0) -> Msg:
        def match(m: Msg) -> bool:
            flags = (m.custom_mode, m.system_status, bool(m.base_mode & ARMED_FLAG))
            return flags == (custom_mode, status, armed)

        return c.recv("HEARTBEAT", timeout_s, match, gcs)

    try:
        mode(HOLD, STANDBY, armed=False)  # on the ground the mode is HOLD
        # unknown commands, as COMMAND_LONG and COMMAND_INT
        assert c.run(UNKNOWN_COMMAND, 1, 1500).result == C.MAV_RESULT_UNSUPPORTED
        c.mav.command_int_send(3, 1, NED, 31_999, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        assert c.ack(31_999).result == C.MAV_RESULT_UNSUPPORTED

        # messages on request
        assert c.run(C.MAV_CMD_REQUEST_MESSAGE, 148).result == C.MAV_RESULT_ACCEPTED
        version = c.recv("AUTOPILOT_VERSION", 2.0)
        caps = (
            C.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | C.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        )
        assert version.capabilities & caps == caps
        assert version.uid == 0x464F524D_00000003
        assert c.run(C.MAV_CMD_REQUEST_MESSAGE, 242).result == C.MAV_RESULT_ACCEPTED
        c.recv("HOME_POSITION", 2.0)
        assert c.run(C.MAV_CMD_REQUEST_MESSAGE, 24).result == C.MAV_RESULT_DENIED  # no GPS
        assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 200_000).result == 0
        assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, 24, 100_000).result == C.MAV_RESULT_DENIED
        assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 0).result == 0

        # the formation slot as a command: parameters set and echoed
        assert c.run(SLOT, 0.5, -1.0, -1, 1).result == C.MAV_RESULT_ACCEPTED
        slot = c.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "FORM_SLOT")
        assert value_of(slot) == -1
        assert c.run(SLOT, 0.5, -1.0, 0, 1).result == C.MAV_RESULT_DENIED  # direction 0

        # reboot: p1 0 is a no-op, p1 1 reboots (BOOT, then STANDBY again)
        assert c.run(C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0).result == C.MAV_RESULT_ACCEPTED
        assert c.run(C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == C.MAV_RESULT_ACCEPTED
        mode(HOLD, BOOT, armed=False, timeout_s=3.0)
        mode(HOLD, STANDBY, armed=False)
        c.recv(
            "SYS_STATUS", 10.0, lambda m: m.onboard_control_sensors_health & C.MAV_SYS_STATUS_AHRS
        )

        # flight: arm, takeoff (long-running), hold, mission start, land (long-running)
        assert c.run(C.MAV_CMD_NAV_TAKEOFF, *[0] * 6, 0.6).result == C.MAV_RESULT_DENIED
        assert c.run(C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED
        mode(HOLD, STANDBY, armed=True)
        takeoff = (0, 0, 0, 0, 0, 0, 0.6)
        c.command(C.MAV_CMD_NAV_TAKEOFF, *takeoff)
        first = c.ack(C.MAV_CMD_NAV_TAKEOFF, final=False)
        assert first.result == C.MAV_RESULT_IN_PROGRESS
        c.command(C.MAV_CMD_NAV_TAKEOFF, *takeoff, confirmation=1)  # retransmission
        again = c.ack(C.MAV_CMD_NAV_TAKEOFF, final=False)
        assert again.result == C.MAV_RESULT_IN_PROGRESS, "not a second takeoff"
        final = c.ack(C.MAV_CMD_NAV_TAKEOFF, 15.0, on_idle=gcs)
        assert final.result == C.MAV_RESULT_ACCEPTED and final.progress == 100
        mode(HOLD, ACTIVE, armed=True)
        c.command(C.MAV_CMD_NAV_TAKEOFF, *takeoff, confirmation=2)  # late retransmission
        assert c.ack(C.MAV_CMD_NAV_TAKEOFF).result == C.MAV_RESULT_ACCEPTED, "recorded ACK"
        c.command(C.MAV_CMD_NAV_TAKEOFF, *takeoff)  # a new takeoff while airborne
        assert c.ack(C.MAV_CMD_NAV_TAKEOFF).result == C.MAV_RESULT_DENIED

        assert c.run(C.MAV_CMD_DO_SET_MODE, CUSTOM, HOLD).result == C.MAV_RESULT_ACCEPTED
        assert c.run(C.MAV_CMD_DO_SET_MODE, CUSTOM, BOOT).result == C.MAV_RESULT_DENIED
        assert c.run(C.MAV_CMD_DO_SET_MODE, 0, HOLD).result == C.MAV_RESULT_DENIED
        assert c.run(C.MAV_CMD_MISSION_START, 0, 0).result == C.MAV_RESULT_ACCEPTED
        mode(MISSION, ACTIVE, armed=True)
        c.command(C.MAV_CMD_NAV_LAND)
        assert c.ack(C.MAV_CMD_NAV_LAND, final=False).result == C.MAV_RESULT_IN_PROGRESS
        landed = c.ack(C.MAV_CMD_NAV_LAND, 20.0, on_idle=gcs)
        assert landed.result == C.MAV_RESULT_ACCEPTED
        mode(HOLD, STANDBY, armed=False)
        assert c.run(C.MAV_CMD_NAV_LAND).result == C.MAV_RESULT_DENIED  # on the ground
    finally:
        side.close()


# ---------------------------------------------------------------- stream rates


def measured_rate(c: StdClient, kind: str, seconds: float) -> float:
    """The rate of ``kind`` in the FC's own time: messages collected for ``seconds`` of wall
    time, per second of their time_boot_ms span (0 when none came). The streams are paced in
    simulated time, so a loaded test machine slowing the 1x SITL does not skew the rate."""
    c.drain()
    msgs = c.collect(kind, seconds)
    if len(msgs) < 2:
        return 0.0 if not msgs else 1.0 / seconds
    span_s = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
    return (len(msgs) - 1) / span_s


def interval(c: StdClient, msg_id: int) -> int:
    assert c.run(C.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id).result == C.MAV_RESULT_ACCEPTED
    return c.recv("MESSAGE_INTERVAL", 2.0, lambda m: m.message_id == msg_id).interval_us


def test_set_message_interval_changes_the_measured_rate(client_factory) -> None:
    c = client_factory(4)
    attitude = C.MAVLINK_MSG_ID_ATTITUDE
    assert interval(c, attitude) == 100_000  # SR_POS_HZ = 10
    assert measured_rate(c, "ATTITUDE", 1.5) == pytest.approx(10, rel=0.25)

    assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 500_000).result == 0
    assert interval(c, attitude) == 500_000
    assert measured_rate(c, "ATTITUDE", 3.0) == pytest.approx(2, rel=0.25)
    assert measured_rate(c, "LOCAL_POSITION_NED", 1.0) == pytest.approx(10, rel=0.3)

    assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 40_000).result == 0
    assert measured_rate(c, "ATTITUDE", 1.5) == pytest.approx(25, rel=0.2)

    assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -1).result == 0
    assert interval(c, attitude) == -1
    assert measured_rate(c, "ATTITUDE", 0.6) == 0

    # legacy REQUEST_DATA_STREAM (MAVProxy, old GCSs): EXTRA1 is ATTITUDE
    c.mav.request_data_stream_send(4, FC_COMPID, C.MAV_DATA_STREAM_EXTRA1, 5, 1)
    assert measured_rate(c, "ATTITUDE", 2.0) == pytest.approx(5, rel=0.25)
    c.mav.request_data_stream_send(4, FC_COMPID, C.MAV_DATA_STREAM_EXTRA1, 0, 0)
    assert measured_rate(c, "ATTITUDE", 0.6) == 0
    assert measured_rate(c, "LOCAL_POSITION_NED", 1.0) == pytest.approx(10, rel=0.3)

    assert c.run(C.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 0).result == 0  # back to default
    assert interval(c, attitude) == 100_000
    assert measured_rate(c, "ATTITUDE", 1.5) == pytest.approx(10, rel=0.25)


# ---------------------------------------------------------------- timesync, addressing


def test_timesync_requests_are_answered(client_factory) -> None:
    c = client_factory(5)
    answers = []
    for ts1 in (123_456_789, 987_654_321_000):
        boot_ms = c.recv("ATTITUDE", 2.0).time_boot_ms
        c.mav.timesync_send(0, ts1)
        answer = c.recv("TIMESYNC", 2.0, lambda m, t=ts1: m.ts1 == t and m.tc1 != 0)
        # tc1 is the FC's clock, the one of time_boot_ms, in ns
        assert 0 <= answer.tc1 / 1e6 - boot_ms < 200
        answers.append(answer)
    assert answers[0].tc1 < answers[1].tc1
    # the FC also asks (tc1 = 0, its own clock in ts1) to estimate the offset to the GCS
    request = c.recv("TIMESYNC", 3.0, lambda m: m.tc1 == 0)
    assert request.ts1 > 0


def test_messages_for_another_target_are_ignored(client_factory) -> None:
    c = client_factory(5)
    # to vehicle 5's port but addressed to vehicle 3 (or to another component of 5)
    c.mav.param_request_read_send(3, FC_COMPID, b"FORM_K1", -1)
    c.mav.param_request_read_send(5, C.MAV_COMP_ID_CAMERA, b"FORM_K2", -1)
    c.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=3)
    c.mav.mission_count_send(3, FC_COMPID, 2, C.MAV_MISSION_TYPE_MISSION)
    c.mav.param_set_send(3, FC_COMPID, b"FORM_K3", 0.5, C.MAV_PARAM_TYPE_REAL32)
    # markers: broadcast (target 0) and own-target requests are answered, in order
    c.mav.param_request_read_send(0, 0, b"FORM_U0", -1)
    c.command(C.MAV_CMD_REQUEST_MESSAGE, 148)
    seen: list[Msg] = []
    kinds = ["PARAM_VALUE", "COMMAND_ACK", "MISSION_REQUEST_INT", "MISSION_ACK"]
    c.recv(kinds, 3.0, lambda m: seen.append(m) or m.get_type() == "COMMAND_ACK")
    assert [m.get_type() for m in seen] == ["PARAM_VALUE", "COMMAND_ACK"]
    assert seen[0].param_id == "FORM_U0"
    assert seen[1].command == C.MAV_CMD_REQUEST_MESSAGE
    assert not c.recv("HEARTBEAT", 2.0).base_mode & ARMED_FLAG
    assert read_param(c, name="FORM_K3").param_value != 0.5


def test_garbage_and_corrupt_datagrams_do_not_disturb_the_fc(tmp_path: Path) -> None:
    """Each vehicle gets one kind of bad datagram; each is counted once, nothing else is."""

    def bad(kind: str, good: bytes) -> bytes:
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF
        return {
            "crc": bytes(corrupt),
            "truncated": good[:9],  # the rest never comes (one packet per datagram)
            "overlong": bytes([0xFD, 200]) + bytes(20),  # announces 200 payload bytes
            "junk": b"\x00garbage, not MAVLink\xff",
            "junk, then a good packet": b"\x55" * 7 + good,
        }[kind]

    kinds = ["crc", "truncated", "overlong", "junk", "junk, then a good packet"]
    with running_sitl(tmp_path, "--scenario", "lab") as sitl:
        for sysid, kind in enumerate(kinds, start=1):
            c = StdClient(sitl.api_port(sysid), sysid)
            raw = MavClient(sitl.api_port(sysid))
            good = C.MAVLink_param_request_read_message(sysid, 1, b"FORM_K1", -1).pack(raw.mav)
            raw.send_bytes(bad(kind, good))
            c.conn.param_fetch_one("FORM_K2")  # the FC keeps answering, in order
            seen: list[str] = []
            c.recv(
                "PARAM_VALUE",
                2.0,
                lambda m, s=seen: s.append(m.param_id) or m.param_id == "FORM_K2",
            )
            wanted = ["FORM_K1", "FORM_K2"] if kind.endswith("good packet") else ["FORM_K2"]
            assert seen == wanted, f"{kind}: {seen}"
            assert read_param(c, name="FORM_K3").param_id == "FORM_K3"
            raw.close()
            c.close()
    endpoints = sitl.metrics()["endpoints"]
    assert [e["malformed"] for e in endpoints] == [1] * len(kinds), endpoints
    assert all(e["messages_in"] >= 3 for e in endpoints), "clean traffic is not malformed"

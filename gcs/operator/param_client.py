"""Client side of the MAVLink parameter protocol: full download, read, verified set.

Full download (the way QGroundControl and MAVProxy recover): PARAM_REQUEST_LIST, collect
the PARAM_VALUE stream by ``param_index`` until every index of ``param_count`` is in or the
stream pauses (``idle_timeout_s``), then request each missing index with
PARAM_REQUEST_READ, ``batch`` at a time, each up to ``read_retries`` times. Each list
attempt also sends PARAM_REQUEST_READ of index 0: either answer carries ``param_count``, and
the by-index path fetches the rest. No answer to either: both are sent again
(``list_retries``, every ``list_timeout_s``). A lossy link loses in bursts counted in
datagrams (the SITL's Gilbert-Elliott chain steps per datagram), and an idle uplink carries
only the 1 Hz HEARTBEAT and these requests, so one burst can last seconds: two requests
every 0.5 s for 15 s outlast it where one every 1 s for 11 s did not (docs/operator.md).

Set: the value is checked first (:func:`wire_value`: finite, within float32, and for an
integer type a whole number in the type's range: never rounded; 64-bit types cannot be
set through PARAM_SET); then PARAM_SET with the parameter's MAV_PARAM_TYPE (learnt from an
earlier PARAM_VALUE, or read first), then the vehicle's PARAM_VALUE echo decides: the
requested value (as float32 for REAL32) means accepted; another value means rejected (the
echo carries the value the vehicle kept). No echo: PARAM_SET again.

Values travel byte-wise (``firmware_model.mavlink.param_encoding``), as this project's FCs,
PX4, QGroundControl and MAVSDK do: an integer's bytes in the float field. Every value the
client hands out (``fetch_all``, ``read``, ``VehicleParams.values``, parameter files) is
the decoded number.
"""

from __future__ import annotations

import asyncio
import math
import struct
from dataclasses import dataclass, field

from firmware_model.mavlink import Message, dialect, param_encoding
from gcs.operator.connection import VEHICLE_COMPID, OperatorConnection
from gcs.operator.results import OperatorError, ParamSetResult, VehicleTimeoutError


@dataclass(frozen=True)
class ParamTiming:
    """Timeouts [s] and retry counts of the parameter client."""

    list_timeout_s: float = 0.5
    """Wait for the first PARAM_VALUE after PARAM_REQUEST_LIST + PARAM_REQUEST_READ(0)."""
    list_retries: int = 30
    """QGC: 4; more (15 s in all), because a 30 % bursty link loses whole seconds of a
    sparse uplink: 11 lists in 11 s were all lost about once per 900 downloads."""
    idle_timeout_s: float = 0.15
    """A pause this long ends the stream phase of a download."""
    read_timeout_s: float = 0.3
    read_retries: int = 30
    """Re-requests of one missing index (QGC: 5). A round trip over a link losing 30 % each
    way fails half of the time, in bursts: 10 left 3 of 100 downloads incomplete
    (benchmarks/bench_operator.py), 30 (9 s per index at worst) makes that ~1e-9."""
    batch: int = 8
    """Missing indices requested at once."""
    set_timeout_s: float = 1.0
    set_retries: int = 5


class ParamFetchError(OperatorError):
    """A full download ended with indices missing; ``partial`` has what arrived."""

    def __init__(self, message: str, partial: dict[str, float], missing: list[int]) -> None:
        super().__init__(message)
        self.partial = partial
        self.missing = missing


def param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


def f32(value: float) -> float:
    """``value`` as the float32 a PARAM_VALUE carries."""
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def message_value(msg: Message) -> float:
    """The number a PARAM_VALUE carries, decoded byte-wise by its ``param_type`` (NaN for a
    type PARAM_VALUE cannot carry: 64-bit or unknown)."""
    try:
        return param_encoding.decode(float(msg.param_value), int(msg.param_type))
    except param_encoding.ParamEncodingError:
        return math.nan


FLOAT32_MAX = 3.4028234663852886e38


def wire_value(name: str, value: float, param_type: int | None) -> float:
    """The number PARAM_SET carries for ``value`` of ``param_type`` (None: not known yet;
    sent byte-wise by ``param_encoding.encode``), which the vehicle echoes when it accepts
    it; ValueError saying why the value cannot be sent.

    Every value must be a finite number within float32. An integer type (8 to 32 bits)
    takes only whole numbers within its range: 1.5 for an INT32 parameter is refused, never
    rounded. A REAL32 value is the nearest float32. 64-bit types cannot travel in
    PARAM_SET's float field."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: {value!r} is not a number")
    try:
        number = float(value)
    except OverflowError:
        raise ValueError(f"{name}: {value} is beyond the float32 range of PARAM_SET") from None
    if not math.isfinite(number):
        raise ValueError(f"{name}: {value!r} is not finite")
    if abs(number) > FLOAT32_MAX:
        raise ValueError(
            f"{name}: {value!r} is beyond the float32 range of PARAM_SET (+-{FLOAT32_MAX:.9g})"
        )
    if param_type is None or param_type == param_encoding.REAL32:
        return f32(number)
    if param_type not in param_encoding.INT_FORMATS:
        kind = param_encoding.type_name(param_type)
        raise ValueError(f"{name} is a {kind} parameter: PARAM_SET carries 8- to 32-bit types")
    kind, _, low, high = param_encoding.INT_FORMATS[param_type]
    what = f"{name} is an integer parameter ({kind}): {value!r}"
    if not number.is_integer():
        raise ValueError(f"{what} is not a whole number")
    if not low <= number <= high:
        raise ValueError(f"{what} is outside {low}..{high}")
    return number


@dataclass
class VehicleParams:
    """What the client knows of one vehicle's parameters."""

    values: dict[str, float] = field(default_factory=dict)
    types: dict[str, int] = field(default_factory=dict)
    index: dict[str, int] = field(default_factory=dict)
    count: int | None = None

    def note(self, msg: Message) -> str:
        name = param_name(msg.param_id)
        self.values[name] = message_value(msg)
        self.types[name] = int(msg.param_type)
        if self.count is None or msg.param_count == self.count:
            self.count = int(msg.param_count)
            if 0 <= msg.param_index < msg.param_count:
                self.index[name] = int(msg.param_index)
        return name


class ParamClient:
    """Parameter requests to the vehicles of one connection; caches what it has seen."""

    def __init__(self, conn: OperatorConnection, timing: ParamTiming | None = None) -> None:
        self.conn = conn
        self.timing = timing or ParamTiming()
        self.compid = VEHICLE_COMPID
        self.cache: dict[int, VehicleParams] = {}

    def known(self, sysid: int) -> VehicleParams:
        return self.cache.setdefault(sysid, VehicleParams())

    def _sub(self, sysid: int):
        return self.conn.subscribe(sysid, ("PARAM_VALUE",))

    # ------------------------------------------------------------------ download

    async def fetch_all(self, sysid: int) -> dict[str, float]:
        """Every parameter of vehicle ``sysid`` in index order (ParamFetchError if some
        index never arrives, VehicleTimeoutError if nothing does)."""
        t = self.timing
        known = self.known(sysid)
        by_index: dict[int, tuple[str, float]] = {}
        count: int | None = None
        loop = asyncio.get_running_loop()

        def take(msg: Message) -> None:
            nonlocal count
            name = known.note(msg)
            if count is None:
                count = int(msg.param_count)
            if msg.param_count == count and 0 <= msg.param_index < count:
                by_index[int(msg.param_index)] = (name, message_value(msg))

        requests = (
            dialect.MAVLink_param_request_list_message(sysid, self.compid),
            dialect.MAVLink_param_request_read_message(sysid, self.compid, b"", 0),
        )
        with self._sub(sysid) as sub:
            for request in requests:
                self.conn.send(sysid, request)
            lists_sent = 1
            while count is None or len(by_index) < count:
                msg = await sub.get(t.list_timeout_s if count is None else t.idle_timeout_s)
                if msg is not None:
                    take(msg)
                    continue
                if count is not None:
                    break
                if lists_sent > t.list_retries:
                    raise VehicleTimeoutError(
                        f"vehicle {sysid}: no PARAM_VALUE after {lists_sent} PARAM_REQUEST_LIST "
                        "and PARAM_REQUEST_READ(0)"
                    )
                for request in requests:
                    self.conn.send(sysid, request)
                lists_sent += 1
            tries: dict[int, int] = {}
            while len(by_index) < count:
                missing = [i for i in range(count) if i not in by_index]
                given_up = [i for i in missing if tries.get(i, 0) > t.read_retries]
                if given_up:
                    partial = {n: v for _, (n, v) in sorted(by_index.items())}
                    raise ParamFetchError(
                        f"vehicle {sysid}: {len(missing)} of {count} parameters missing after "
                        f"{t.read_retries + 1} requests each (indices {missing[:10]})",
                        partial,
                        missing,
                    )
                batch = missing[: t.batch]
                for i in batch:
                    tries[i] = tries.get(i, 0) + 1
                    self.conn.send(
                        sysid,
                        dialect.MAVLink_param_request_read_message(sysid, self.compid, b"", i),
                    )
                deadline = loop.time() + t.read_timeout_s
                while (
                    any(i not in by_index for i in batch) and (left := deadline - loop.time()) > 0
                ):
                    msg = await sub.get(left)
                    if msg is None:
                        break
                    take(msg)
        return {name: value for _, (name, value) in sorted(by_index.items())}

    # ------------------------------------------------------------------ single reads

    async def read(self, sysid: int, name: str) -> float:
        """One parameter by name (VehicleTimeoutError: no answer; the FC ignores unknown names)."""
        t = self.timing
        check_param_name(name)
        with self._sub(sysid) as sub:
            for _ in range(t.set_retries + 1):
                self.conn.send(
                    sysid,
                    dialect.MAVLink_param_request_read_message(
                        sysid, self.compid, name.encode("ascii"), -1
                    ),
                )
                msg = await self._wait_named(sub, name, t.set_timeout_s)
                if msg is not None:
                    self.known(sysid).note(msg)
                    return message_value(msg)
        raise VehicleTimeoutError(
            f"vehicle {sysid}: no PARAM_VALUE for {name} after {t.set_retries + 1} requests "
            "(unknown parameter, or no link)"
        )

    async def _wait_named(self, sub, name: str, timeout_s: float):
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while (left := deadline - loop.time()) > 0:
            msg = await sub.get(left)
            if msg is None:
                return None
            if param_name(msg.param_id) == name:
                return msg
        return None

    async def param_type(self, sysid: int, name: str) -> int:
        """The MAV_PARAM_TYPE of ``name`` on ``sysid`` (read first if not seen yet;
        VehicleTimeoutError if the vehicle does not answer)."""
        known = self.known(sysid)
        if name not in known.types:
            await self.read(sysid, name)
        return known.types[name]

    # ------------------------------------------------------------------ set

    async def set(self, sysid: int, name: str, value: float) -> ParamSetResult:
        """Set ``name`` on vehicle ``sysid`` and verify it from the echo. A value that
        :func:`wire_value` refuses for the parameter's type is not sent (``refused``)."""
        check_param_name(name)
        known = self.known(sysid)
        try:
            wire_value(name, value, None)  # before asking the vehicle anything
            try:
                ptype = await self.param_type(sysid, name)
            except VehicleTimeoutError as exc:
                return ParamSetResult(False, None, str(exc))
            want = wire_value(name, value, ptype)
        except ValueError as exc:
            kept = known.values.get(name)
            keeps = f"; the vehicle keeps {kept:g}" if kept is not None else ""
            return ParamSetResult(False, kept, f"not sent: {exc}{keeps}", refused=True)
        t = self.timing
        rejected: float | None = None
        with self._sub(sysid) as sub:
            for _ in range(t.set_retries + 1):
                self.conn.send(
                    sysid,
                    dialect.MAVLink_param_set_message(
                        sysid,
                        self.compid,
                        name.encode("ascii"),
                        param_encoding.encode(want, ptype),
                        ptype,
                    ),
                )
                loop = asyncio.get_running_loop()
                deadline = loop.time() + t.set_timeout_s
                while (left := deadline - loop.time()) > 0:
                    msg = await self._wait_named(sub, name, left)
                    if msg is None:
                        break
                    known.note(msg)
                    echoed = message_value(msg)
                    if echoed == want:
                        return ParamSetResult(True, echoed, "set")
                    rejected = echoed  # maybe an older PARAM_VALUE: wait for the timeout
                if rejected is not None:
                    return ParamSetResult(
                        False, rejected, f"rejected: the vehicle kept {name} = {rejected:g}"
                    )
        return ParamSetResult(
            False, None, f"no PARAM_VALUE echo after {t.set_retries + 1} PARAM_SET"
        )


def check_param_name(name: str) -> None:
    if not (1 <= len(name) <= 16 and name.isascii() and name.isprintable() and " " not in name):
        raise ValueError(f"{name!r} is not a MAVLink parameter id (1-16 ASCII characters)")

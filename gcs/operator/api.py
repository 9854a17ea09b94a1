"""The operator's public async API: missions, parameters, commands, vehicle state.

::

    op = await Operator.connect()              # SITL defaults: vehicle k at 127.0.0.1:14540+k-1
    results = await op.upload_mission(FormationMission(Ellipse(0, 0, 3, 2), 1.5, 0.5))
    await op.arm(); await op.start_formation()
    await op.close()

Every request that takes ``vehicles`` accepts ``"all"``, one system id or several and runs
on them concurrently, returning a result per vehicle. :class:`OperatorThread` runs an
Operator on its own event loop in a background thread for synchronous callers (GUI
callbacks): ``ot.call(lambda op: op.arm(2))`` or ``ot.run(coro)``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from collections.abc import Awaitable, Callable, Coroutine, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from firmware_model.mavlink import ned_to_world
from firmware_model.mavlink.signing import SigningKey
from firmware_model.mission import MissionItem
from gcs.operator import command_client as cc
from gcs.operator.command_client import CommandClient, CommandTiming
from gcs.operator.connection import (
    DEFAULT_API_BASE,
    DEFAULT_API_HOST,
    Address,
    OperatorConnection,
    default_vehicles,
)
from gcs.operator.mission_client import MissionClient, MissionTiming, Progress
from gcs.operator.mission_file import FormationMission
from gcs.operator.mission_limits import MISSION_CAPACITY, check_capacity
from gcs.operator.param_client import ParamClient, ParamTiming
from gcs.operator.results import CommandResult, ParamSetResult, TransferResult
from gcs.operator.selection import VehicleSelection, resolve_vehicles
from gcs.operator.tlog import TlogWriter
from gcs.vehicles import VehicleRegistry, VehicleState

T = TypeVar("T")


class Operator:
    """An open operator connection and its protocol clients (create with :meth:`connect`)."""

    def __init__(
        self,
        conn: OperatorConnection,
        *,
        mission_timing: MissionTiming | None = None,
        param_timing: ParamTiming | None = None,
        command_timing: CommandTiming | None = None,
        mission_capacity: int = MISSION_CAPACITY,
    ) -> None:
        self.conn = conn
        self.missions = MissionClient(conn, mission_timing, mission_capacity)
        self.params = ParamClient(conn, param_timing)
        self.commands = CommandClient(conn, command_timing)

    @classmethod
    async def connect(
        cls,
        vehicles: Mapping[int, tuple[str, int]] | None = None,
        *,
        api_host: str = DEFAULT_API_HOST,
        api_base: int = DEFAULT_API_BASE,
        count: int = 5,
        bind: tuple[str, int] | None = None,
        tlog_path: Path | str | None = None,
        mission_timing: MissionTiming | None = None,
        param_timing: ParamTiming | None = None,
        command_timing: CommandTiming | None = None,
        mission_capacity: int = MISSION_CAPACITY,
        signing_key: SigningKey | None = None,
        link_id: int | None = None,
    ) -> Operator:
        """Open the operator's UDP socket towards ``vehicles`` (system id -> (host, port);
        default ``api_host:api_base + k - 1`` for k = 1..count) and start the 1 Hz GCS
        heartbeat. ``bind`` defaults to an ephemeral port on loopback (0.0.0.0 when a
        vehicle is not local). ``tlog_path``: record every packet to this .tlog.
        ``mission_capacity``: the vehicles' mission size limit (500: this project's FCs);
        larger missions are refused before anything is sent. ``signing_key``: sign every
        packet (MAVLink 2 signing) on ``link_id`` (default: this process's CLI link id)."""
        check_capacity(mission_capacity)
        table = (
            dict(vehicles) if vehicles is not None else default_vehicles(api_host, api_base, count)
        )
        if not table:
            raise ValueError("no vehicles in the address map")
        tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        conn = OperatorConnection(table, tlog=tlog, signing_key=signing_key, link_id=link_id)
        try:
            await conn.open(bind)
        except BaseException:
            if tlog is not None:
                tlog.close()
            raise
        return cls(
            conn,
            mission_timing=mission_timing,
            param_timing=param_timing,
            command_timing=command_timing,
            mission_capacity=mission_capacity,
        )

    async def close(self) -> None:
        """Stop the heartbeat, close the socket and the .tlog."""
        await self.conn.close()

    async def __aenter__(self) -> Operator:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ state

    @property
    def vehicles(self) -> dict[int, Address]:
        """The address map (system id -> (host, port))."""
        return dict(self.conn.vehicles)

    @property
    def registry(self) -> VehicleRegistry:
        """What the vehicles' telemetry says (modes, armed, positions, link)."""
        return self.conn.registry

    def vehicle_state(self, sysid: int) -> VehicleState | None:
        """The registry's state of ``sysid`` (None until its first HEARTBEAT)."""
        return self.conn.registry.vehicle(sysid)

    def select(self, vehicles: VehicleSelection) -> list[int]:
        """System ids of a selection (ValueError for ids outside the address map)."""
        return resolve_vehicles(vehicles, self.conn.vehicles)

    async def wait_until(
        self,
        predicate: Callable[[VehicleState], bool],
        vehicles: VehicleSelection = "all",
        timeout_s: float = 3.0,
    ) -> list[int]:
        """Wait until ``predicate(state)`` holds for every selected vehicle's registry state
        (or ``timeout_s``); returns the ones for which it does not (yet)."""
        ids = self.select(vehicles)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            states = {k: self.conn.registry.vehicle(k) for k in ids}
            pending = [k for k, v in states.items() if v is None or not predicate(v)]
            if not pending or loop.time() >= deadline:
                return pending
            await asyncio.sleep(0.02)

    async def wait_heartbeats(
        self, vehicles: VehicleSelection = "all", timeout_s: float = 3.0
    ) -> list[int]:
        """Wait until every selected vehicle has sent a HEARTBEAT; returns the silent ones."""
        return await self.wait_until(lambda v: True, vehicles, timeout_s)

    async def _each(
        self, vehicles: VehicleSelection, fn: Callable[[int], Awaitable[T]]
    ) -> dict[int, T]:
        ids = self.select(vehicles)
        results = await asyncio.gather(*(fn(k) for k in ids))
        return dict(zip(ids, results, strict=True))

    # ------------------------------------------------------------------ commands

    async def command(
        self, cmd: cc.Command, vehicles: VehicleSelection = "all", *, wait: bool = True
    ) -> dict[int, CommandResult]:
        """Any :class:`gcs.operator.command_client.Command` to the selection."""
        return await self._each(vehicles, lambda k: self.commands.send(k, cmd, wait=wait))

    async def arm(self, vehicles: VehicleSelection = "all") -> dict[int, CommandResult]:
        return await self.command(cc.arm(), vehicles)

    async def disarm(
        self, vehicles: VehicleSelection = "all", *, force: bool = False
    ) -> dict[int, CommandResult]:
        return await self.command(cc.disarm(force), vehicles)

    async def takeoff(
        self,
        vehicles: VehicleSelection = "all",
        altitude_m: float | None = None,
        *,
        wait: bool = True,
    ) -> dict[int, CommandResult]:
        """NAV_TAKEOFF (None: each vehicle's TKO_ALT); with ``wait`` until the altitude."""
        return await self.command(cc.takeoff(altitude_m), vehicles, wait=wait)

    async def start_formation(self, vehicles: VehicleSelection = "all") -> dict[int, CommandResult]:
        """MISSION_START: take off if needed and fly the uploaded formation mission."""
        return await self.command(cc.start_formation(), vehicles)

    async def land(
        self, vehicles: VehicleSelection = "all", *, wait: bool = True
    ) -> dict[int, CommandResult]:
        """NAV_LAND; with ``wait`` until landed and disarmed."""
        return await self.command(cc.land(), vehicles, wait=wait)

    async def set_mode(
        self, mode: str | int, vehicles: VehicleSelection = "all"
    ) -> dict[int, CommandResult]:
        """DO_SET_MODE to a FORMATION_CUSTOM_MODE by name (HOLD, MISSION, RTL, LAND,
        TAKEOFF, FORMATION) or number."""
        return await self.command(cc.set_mode(mode), vehicles)

    async def hold(self, vehicles: VehicleSelection = "all") -> dict[int, CommandResult]:
        """HOLD: hover in place (docs/operator.md: hold all, or move a single one away)."""
        return await self.command(cc.hold(), vehicles)

    async def return_to_launch(
        self, vehicles: VehicleSelection = "all"
    ) -> dict[int, CommandResult]:
        """NAV_RETURN_TO_LAUNCH: back over home at the current altitude, land, disarm."""
        return await self.command(cc.return_to_launch(), vehicles)

    async def reboot(self, vehicles: VehicleSelection = "all") -> dict[int, CommandResult]:
        return await self.command(cc.reboot(), vehicles)

    # ------------------------------------------------------------------ missions

    async def upload_mission(
        self,
        mission: FormationMission | Sequence[MissionItem],
        vehicles: VehicleSelection = "all",
        progress: Progress | None = None,
    ) -> dict[int, TransferResult]:
        """Upload to every selected vehicle at once: a FormationMission gives each its own
        items (``to_items(sysid)``), a list of items goes to all. ``progress(sysid, done,
        total)`` is called as items are taken. An empty, oversized or invalid mission is
        not sent (each vehicle's result says why); clearing is :meth:`clear_mission`. A
        FormationMission with ``assign_slots`` is first given the minimum-travel places from
        the vehicles' last LOCAL_POSITION_NED (ValueError naming the vehicles without one;
        nothing is uploaded then)."""
        if isinstance(mission, FormationMission) and mission.assign_slots:
            mission = mission.with_assigned_places(self.positions(self.select(vehicles)))

        def items_for(k: int) -> Sequence[MissionItem]:
            return mission.to_items(k) if isinstance(mission, FormationMission) else mission

        return await self._each(vehicles, lambda k: self.missions.upload(k, items_for(k), progress))

    def positions(self, sysids: Sequence[int]) -> dict[int, tuple[float, float]]:
        """World (x east, y north) of each vehicle's last LOCAL_POSITION_NED; ValueError
        naming those without one."""
        out, missing = {}, []
        for k in sysids:
            state = self.vehicle_state(k)
            msg = None if state is None else state.last.get("LOCAL_POSITION_NED")
            if msg is None:
                missing.append(k)
                continue
            x, y, _ = ned_to_world(msg.x, msg.y, msg.z)
            out[k] = (float(x), float(y))
        if missing:
            raise ValueError(f"no LOCAL_POSITION_NED yet from vehicle(s) {missing}")
        return out

    async def download_mission(self, vehicle: int) -> list[MissionItem]:
        """The mission stored on ``vehicle`` (MissionTransferError if it cannot be read)."""
        (k,) = self.select(vehicle)
        return await self.missions.download(k)

    async def clear_mission(self, vehicles: VehicleSelection = "all") -> dict[int, TransferResult]:
        return await self._each(vehicles, self.missions.clear)

    # ------------------------------------------------------------------ parameters

    async def fetch_params(self, vehicle: int) -> dict[str, float]:
        """Every parameter of ``vehicle`` (ParamFetchError / VehicleTimeoutError on failure)."""
        (k,) = self.select(vehicle)
        return await self.params.fetch_all(k)

    async def get_param(self, vehicle: int, name: str) -> float:
        (k,) = self.select(vehicle)
        return await self.params.read(k, name)

    async def set_param(
        self, vehicles: VehicleSelection, name: str, value: float
    ) -> dict[int, ParamSetResult]:
        """Set ``name`` on every selected vehicle, each verified from its echo."""
        return await self._each(vehicles, lambda k: self.params.set(k, name, value))


class OperatorThread:
    """An :class:`Operator` on its own event loop in a daemon thread, for sync code.

    ::

        ot = OperatorThread.start()              # Operator.connect(**kwargs) in the thread
        results = ot.call(lambda op: op.arm("all"), timeout_s=10)
        ot.close()
    """

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._serve, name="operator", daemon=True)
        self.op: Operator | None = None

    def _serve(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_forever()

    @classmethod
    def start(cls, timeout_s: float = 10.0, **connect_kwargs: Any) -> OperatorThread:
        """Start the thread and connect (the arguments of :meth:`Operator.connect`)."""
        self = cls()
        self._thread.start()
        try:
            self.op = self.run(Operator.connect(**connect_kwargs), timeout_s)
        except BaseException:
            self._stop_loop()
            raise
        return self

    def run(self, coro: Coroutine[Any, Any, T], timeout_s: float | None = None) -> T:
        """Run ``coro`` on the operator's loop and wait for its result (re-raises its
        exception; TimeoutError after ``timeout_s``, the coroutine is then cancelled)."""
        future = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return future.result(timeout_s)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise TimeoutError(f"operator call did not finish in {timeout_s} s") from None

    def call(self, fn: Callable[[Operator], Awaitable[T]], timeout_s: float | None = None) -> T:
        """``fn(operator)`` on the loop: ``ot.call(lambda op: op.land(3))``."""
        if self.op is None:
            raise RuntimeError("operator thread is not connected")
        op = self.op

        async def wrapper() -> T:
            return await fn(op)

        return self.run(wrapper(), timeout_s)

    def submit(self, coro: Coroutine[Any, Any, T]) -> concurrent.futures.Future[T]:
        """Schedule ``coro`` without waiting (a concurrent.futures.Future)."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    def _stop_loop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5.0)
        if not self.loop.is_running():
            self.loop.close()

    def close(self, timeout_s: float = 5.0) -> None:
        """Close the operator and stop the thread (idempotent)."""
        if self.op is not None and not self.loop.is_closed():
            try:
                self.run(self.op.close(), timeout_s)
            finally:
                self.op = None
        if not self.loop.is_closed():
            self._stop_loop()

    def __enter__(self) -> OperatorThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

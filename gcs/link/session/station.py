"""One ground-station session: links, registry, heartbeat, command runner, locks, signing.

``GroundStation`` owns every link and feeds their messages into one ``VehicleRegistry``; it
sends the GCS heartbeat at 1 Hz (clock time) on every link and runs the sans-IO protocol
machines (commands, parameters, missions, sequences) over the links, one command transaction
at a time per vehicle. ``gcs upload``, ``gcs fly`` and ``gcs demo`` are all its clients, the
way MAVSDK's plugins sit on one system: the control loop reads ``snapshot()`` and sends with
``send_setpoints()``; everything else is ``await station.<request>(vehicle, ...)``.

Two clocks: telemetry, heartbeats and sequence waits run on the ``clock`` (``SimClock``:
simulated seconds, so they scale with an emulator's speedup); protocol timeouts run on
``wall_clock`` in wall seconds, because link latency and scheduling stalls do not scale, and
never get shorter than ``min_wall_timeout_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.protocol.command import (
    DEFAULT_RETRIES,
    DEFAULT_TIMEOUT_S,
    CommandOutcome,
    CommandRequest,
)
from gcs.link.protocol.intervals import interval_requests, legacy_stream_requests
from gcs.link.protocol.sequences import (
    SequenceMachine,
    Step,
    VehicleStatus,
)
from gcs.link.session.autopilots import profile
from gcs.link.session.px4_events import EventCatalog
from gcs.link.session.registry import (
    Snapshot,
    Vehicle,
    VehicleKey,
    VehicleRegistry,
    undecoded_types,
)
from gcs.link.session.runner import ROUTED_TYPES, Machine, MachineDriver, walk_sequence
from gcs.link.session.setpoint_send import send_velocity_setpoints
from gcs.link.session.station_errors import (
    CommandError,
    MissionError,
    NoVehicleError,
    SequenceError,
)
from gcs.link.transport.link import GCS_COMPONENT_ID, GCS_SYSTEM_ID, Link, TlogSink
from gcs.link.transport.sockets import TcpLink, make_link
from gcs.link.wire.frame_batch import FrameBatch
from gcs.link.wire.setpoints import gcs_heartbeat, position_velocity_setpoint, velocity_setpoint
from swarm_base.clock import SimClock


class Clock(Protocol):
    """The station's clock (a ``SimClock``): the station reads it, a flight also sleeps on it."""

    speedup: float

    def now(self) -> float: ...

    def wall_of(self, sim_seconds: float) -> float: ...

    async def sleep(self, sim_seconds: float) -> None: ...

    async def sleep_until(self, sim_time: float) -> None: ...


class GroundStation:
    """Every link of one ground station and the vehicles behind them."""

    def __init__(
        self,
        origin: Origin | None = None,
        *,
        clock: Clock | None = None,
        signing_key: bytes | None = None,
        signing_state_dir: str | Path | None = None,
        tlog: TlogSink | None = None,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        heartbeat_timeout_s: float = 3.0,
        heartbeat_period_s: float = 1.0,
        min_wall_timeout_s: float = 0.3,
        altitude_ref: str = "ground",
        capacity: int = 64,
        wall_clock: Callable[[], float] = time.monotonic,
        event_catalog: EventCatalog | None = None,
    ) -> None:
        self.clock: Clock = clock if clock is not None else SimClock(1.0)
        self.registry = VehicleRegistry(
            origin or Origin(0.0, 0.0, 0.0),
            capacity=capacity,
            heartbeat_timeout_s=heartbeat_timeout_s,
            altitude_ref=altitude_ref,
            event_catalog=event_catalog,
        )
        self.links: list[Link] = []
        self.signing_key = signing_key
        self.signing_state_dir = Path(signing_state_dir) if signing_state_dir else None
        self.tlog = tlog
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_period_s = heartbeat_period_s
        #: protocol timeouts never get shorter than this in wall seconds, however fast the
        #: clock runs: latency and scheduling stalls happen in wall time
        self.min_wall_timeout_s = min_wall_timeout_s
        self.wall_clock = wall_clock
        self.driver = MachineDriver(wall_clock)
        self._locks: dict[tuple[Any, ...], asyncio.Lock] = defaultdict(asyncio.Lock)
        self._heartbeat_task: asyncio.Task[None] | None = None
        self._boot = self.clock.now()
        self._addresses: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None

    # ---------------------------------------------------------------- links
    async def add_link(self, connection: str) -> Link:
        """Open a link for a connection string (raises ``ConnectionStringError``)."""
        link_id = len(self.links)
        state = (
            self.signing_state_dir / f"signing-link{link_id}.txt"
            if self.signing_state_dir is not None
            else None
        )
        link = make_link(
            connection,
            link_id,
            source_system=self.source_system,
            source_component=self.source_component,
            signing_key=self.signing_key,
            signing_state_path=state,
            tlog=self.tlog,
            on_message=self._on_message,
        )
        link.on_telemetry = self._on_telemetry
        link.undecoded = undecoded_types(self.registry)
        await link.open()
        self.links.append(link)
        if self._heartbeat_task is None:
            self._heartbeat_task = asyncio.create_task(self._heartbeat_loop(), name="gcs-hb")
        else:
            self._send_heartbeat(link)
        return link

    async def close(self) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
            self._heartbeat_task = None
        for link in self.links:
            await link.close()

    async def __aenter__(self) -> GroundStation:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def now(self) -> float:
        return self.clock.now()

    def _wall(self, sim_s: float) -> float:
        return max(0.0, sim_s) / self.clock.speedup

    def lock(self, vehicle: Vehicle, kind: str) -> asyncio.Lock:
        """One transaction of ``kind`` ("cmd", "mission") per vehicle at a time."""
        return self._locks[(vehicle.key, kind)]

    def protocol_timeout(self, clock_s: float) -> float:
        """A protocol timeout given in clock seconds, in wall seconds for the machine runner
        (floored at ``min_wall_timeout_s``)."""
        return max(self._wall(clock_s), self.min_wall_timeout_s)

    def _send_heartbeat(self, link: Link) -> None:
        link.send(gcs_heartbeat(), None)

    async def _heartbeat_loop(self) -> None:
        while True:  # each signed link saves its own signing timestamp while it sends
            for link in self.links:
                self._send_heartbeat(link)
            await asyncio.sleep(self._wall(self.heartbeat_period_s))

    # the one receive path: a datagram read's batch (its frames, then its messages, already
    # counted), or one message the full parser decoded (a stream link, a signed one)
    def _on_telemetry(self, link_id: int, batch: FrameBatch) -> None:
        clock = self.clock
        now = clock.now()
        self.registry.handle_batch(link_id, batch, now, clock.speedup)
        for msg in batch.messages:
            try:
                self._apply(link_id, msg, now, counted=True)
            except Exception:  # one bad message must not lose the rest of the read
                self.links[link_id].stats.handler_errors += 1

    def _on_message(self, link: Link, msg: Any) -> None:
        self._apply(link.link_id, msg, self.clock.now(), counted=False)

    def _apply(self, link_id: int, msg: Any, now: float, *, counted: bool) -> None:
        veh = self.registry.handle(link_id, msg, now, counted=counted)
        if veh is not None and msg.get_type() in ROUTED_TYPES:
            self.driver.deliver(veh.key, msg)

    def pace_reads(self, hold_s: float) -> int:
        """Read each link at most every ``hold_s`` simulated seconds (while its socket cannot
        fill), the rest by ``read_pending``; 0 turns it off. Returns how many links pace.
        Only on a clock that follows the wall clock: the wait of a datagram is measured in
        wall time, and a virtual-time loop has none."""
        if hold_s > 0 and not getattr(self.clock, "follows_wall_clock", False):
            return 0
        wall = self._wall(hold_s)
        return sum(link.pace_reads(wall) for link in self.links)

    def read_pending(self) -> int:
        """Take what every link has received by now (a control tick about to use it)."""
        return sum(link.read_pending() for link in self.links)

    def link_of(self, vehicle: Vehicle) -> Link:
        return self.links[vehicle.link_id]

    def signing_trouble(self, sysids: Iterable[int] | None = None, link: Link | None = None) -> str:
        """For every vehicle whose packets a link refused for their signature, "; vehicle 3
        answers, but its packets are unsigned ..." ("" when none), so a timeout names its
        real cause."""
        phrases = [p for ln in ([link] if link else self.links) for p in ln.signing_trouble(sysids)]
        return "".join(f"; {p}" for p in phrases)

    # ------------------------------------------------------------- vehicles
    @property
    def vehicles(self) -> list[Vehicle]:
        return self.registry.vehicles

    def snapshot(self) -> Snapshot:
        return self.registry.snapshot(self.clock.now())

    async def wait_for_vehicles(
        self,
        count: int = 1,
        *,
        sysids: Iterable[int] | None = None,
        timeout_s: float = 10.0,
        with_position: bool = False,
    ) -> list[Vehicle]:
        """Wait until ``count`` vehicles (or the given sysids, on any link) are discovered."""
        wanted = set(sysids) if sysids is not None else None
        deadline = self.clock.now() + timeout_s

        def matching() -> list[Vehicle]:
            out = [
                v
                for v in self.registry.vehicles
                if (wanted is None or v.sysid in wanted)
                and (not with_position or self.registry.has_position(v))
            ]
            return out

        while True:
            found = matching()
            if (wanted is not None and {v.sysid for v in found} >= wanted) or (
                wanted is None and len(found) >= count
            ):
                return found
            if self.clock.now() >= deadline:
                need = f"sysid(s) {sorted(wanted)}" if wanted is not None else f"{count} vehicle(s)"
                links = ", ".join(str(link.endpoint) for link in self.links)
                never = [
                    f"{link.endpoint} never connected ({link.stats.connect_failures} attempts)"
                    for link in self.links
                    if isinstance(link, TcpLink) and link.stats.connects == 0
                ]
                raise NoVehicleError(
                    f"no heartbeat from {need} on {links} within {timeout_s:g} s "
                    f"(found {len(found)}; ignored {self.registry.ignored_heartbeats} "
                    "non-vehicle heartbeat(s)"
                    + "".join(f"; {text}" for text in never)
                    + self.signing_trouble(wanted)
                    + ")"
                )
            await asyncio.sleep(0.02)

    def status(self, vehicle: Vehicle) -> VehicleStatus:
        reg = self.registry
        now = self.clock.now()
        return VehicleStatus(
            armed=reg.armed(vehicle),
            mode=vehicle.mode,
            altitude_m=reg.altitude_above_home(vehicle),
            landed_state=reg.landed_state(vehicle),
            setpoint_stream_s=reg.setpoint_stream_s(vehicle, now),
        )

    # ------------------------------------------------------------- sending
    def send(self, vehicle: Vehicle, msg: Any) -> None:
        self.link_of(vehicle).send(msg, vehicle.sysid)

    def send_velocity_ned(self, vehicles: Sequence[Vehicle], v_ned: ArrayLike) -> None:
        """One velocity-only setpoint per vehicle (``v_ned`` (N, 3) north/east/down m/s, row i
        for ``vehicles[i]``); NED velocity is the same whatever a vehicle's local origin."""
        t_ms = int((self.clock.now() - self._boot) * 1000)
        rows = np.array([v.index for v in vehicles], dtype=np.intp)
        self.send_setpoints(rows, np.asarray(v_ned, dtype=np.float64), t_ms, batched=False)

    def send_setpoints(
        self,
        rows: NDArray[np.intp],
        v_ned: NDArray[np.float64],
        time_boot_ms: int,
        p_ned: NDArray[np.float64] | None = None,
        *,
        batched: bool = True,
    ) -> None:
        """The one door for setpoints: row ``rows[i]`` of the registry gets velocity
        ``v_ned[i]`` (north/east/down m/s), with ``p_ned[i]`` as its position target where that
        is finite (its own local NED frame). Each link's sequence numbers and signing stay its
        own; the stream age the arming sequences wait for is fed here. ``batched`` encodes a
        whole link at once (``setpoint_send``), else one message object per vehicle."""
        rows = np.asarray(rows, dtype=np.intp)
        if rows.size == 0:
            return
        v = np.asarray(v_ned, dtype=np.float64).reshape(-1, 3)
        t_ms = time_boot_ms & 0xFFFFFFFF
        link_of, sysid_of = self._row_addresses()
        if batched:
            send_velocity_setpoints(self.links, link_of[rows], sysid_of[rows], v, t_ms, p_ned)
        else:
            per_link: dict[int, list[tuple[Any, int]]] = defaultdict(list)
            for k, row in enumerate(rows.tolist()):
                sysid = int(sysid_of[row])
                vn, ve, vd = v[k].tolist()
                if p_ned is not None and np.isfinite(p_ned[k]).all():
                    x, y, z = p_ned[k].tolist()
                    msg = position_velocity_setpoint(t_ms, sysid, 0, (x, y, z), (vn, ve, vd))
                else:
                    msg = velocity_setpoint(t_ms, sysid, 0, vn, ve, vd)
                per_link[int(link_of[row])].append((msg, sysid))
            for link_id, items in per_link.items():
                self.links[link_id].send_many(items)
        self.registry.note_setpoints(rows, self.clock.now())

    def _row_addresses(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(link id, sysid) of every registry row, as arrays (rebuilt when vehicles join)."""
        vehicles = self.registry.vehicles
        cached = self._addresses
        if cached is None or len(cached[0]) != len(vehicles):
            link_of = np.array([v.link_id for v in vehicles], dtype=np.int64)
            sysid_of = np.array([v.sysid for v in vehicles], dtype=np.int64)
            cached = self._addresses = (link_of, sysid_of)
        return cached

    # ------------------------------------------------------------- machines
    async def _run(self, vehicle: Vehicle, machine: Machine) -> None:
        await self.driver.run(self.link_of(vehicle), vehicle.key, machine)

    async def run_machine(self, key: VehicleKey, machine: Machine) -> None:
        """Run any sans-IO machine (parameters, missions ...) against vehicle ``key``."""
        await self.driver.run(self.links[key[0]], key, machine)

    async def send_command(
        self, key: VehicleKey, request: CommandRequest, *, timeout_wall_s: float, retries: int
    ) -> CommandOutcome:
        """One COMMAND_LONG transaction until a final ACK or the retries run out; one at a
        time per vehicle. The runner wakes only for the ACK and the retry deadlines, so
        hundreds of vehicles can be brought up at once without starving a control tick."""
        async with self._locks[(key, "cmd")]:
            return await self.driver.command(
                self.links[key[0]],
                key,
                request,
                timeout_s=timeout_wall_s,
                retries=retries,
                own_system=self.source_system,
                own_component=self.source_component,
            )

    async def command_request(
        self,
        vehicle: Vehicle,
        request: CommandRequest,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        check: bool = True,
    ) -> CommandOutcome:
        """Send a command until ACKed; raise ``CommandError`` on refusal/timeout if ``check``."""
        outcome = await self.send_command(
            vehicle.key, request, timeout_wall_s=self.protocol_timeout(timeout_s), retries=retries
        )
        if check and not outcome.ok:
            link = self.link_of(vehicle)
            raise CommandError(outcome, self.signing_trouble([vehicle.sysid], link).lstrip("; "))
        return outcome

    async def command(
        self,
        vehicle: Vehicle,
        command: int,
        *params: float,
        use_int: bool = False,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        check: bool = True,
    ) -> CommandOutcome:
        """``await station.command(v, MAV_CMD_..., p1, ..., p7)``."""
        req = CommandRequest.make(
            command,
            *params,
            target_system=vehicle.sysid,
            target_component=vehicle.component,
            use_int=use_int,
        )
        return await self.command_request(
            vehicle, req, timeout_s=timeout_s, retries=retries, check=check
        )

    async def wait_until_booted(self, vehicle: Vehicle, timeout_s: float = 30.0) -> None:
        """Wait while the vehicle's HEARTBEAT says MAV_STATE_BOOT.

        ArduPilot already sends heartbeats while it initialises (SITL: the first ~1.5 s after
        a client connects) and answers a MISSION_COUNT then with MAV_MISSION_NO_SPACE ("Only 0
        items are supported"): its mission storage is not set up yet.
        """
        deadline = self.clock.now() + timeout_s
        while vehicle.system_status == mavlink.MAV_STATE_BOOT:
            if self.clock.now() >= deadline:
                raise MissionError(
                    f"{vehicle} still reports MAV_STATE_BOOT after {timeout_s:g} s; "
                    "its mission storage is not ready"
                )
            await asyncio.sleep(0.05)

    async def request_telemetry(self, vehicle: Vehicle, rate_hz: float) -> bool:
        """Ask for position at ``rate_hz`` and status at 1 Hz; False if only legacy worked."""
        ok = True
        for req in interval_requests(vehicle.sysid, vehicle.component, rate_hz):
            outcome = await self.command_request(vehicle, req, check=False, retries=2)
            if not outcome.ok:
                ok = False
        if not ok:
            for _ in range(3):
                self.link_of(vehicle).send_many(
                    (m, vehicle.sysid)
                    for m in legacy_stream_requests(vehicle.sysid, vehicle.component, rate_hz)
                )
        return ok

    async def run_sequence(self, vehicle: Vehicle, steps: Sequence[Step]) -> list[str]:
        """Walk a sequence; returns its log, raises ``SequenceError`` with the reason."""
        machine = SequenceMachine(
            steps,
            vehicle.sysid,
            vehicle.component,
            retry_refusals=profile(vehicle.flavour).retry_refusals,
        )

        async def issue(request: CommandRequest) -> CommandOutcome:
            return await self.command_request(vehicle, request, check=False)

        async def sleep_until(t: float) -> None:
            await asyncio.sleep(self._wall(t - self.clock.now()))

        error = await walk_sequence(
            machine, self.clock.now, lambda: self.status(vehicle), issue, sleep_until
        )
        if error is not None:
            raise SequenceError(error)
        return machine.log

    async def start_flying(
        self, vehicle: Vehicle, altitude_m: float, arm_wait_s: float = 60.0
    ) -> list[str]:
        """PX4: OFFBOARD + arm (setpoints must stream already); ArduPilot: GUIDED, arm, takeoff."""
        return await self.run_sequence(
            vehicle, profile(vehicle.flavour).start(altitude_m, arm_wait_s)
        )

    async def land(self, vehicle: Vehicle) -> list[str]:
        return await self.run_sequence(vehicle, profile(vehicle.flavour).land())

    async def hold(self, vehicle: Vehicle) -> list[str]:
        return await self.run_sequence(vehicle, profile(vehicle.flavour).hold())


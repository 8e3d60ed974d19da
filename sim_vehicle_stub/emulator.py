"""The emulator: N vehicles, their links, one physics loop, telemetry, faults.

``Emulator`` is the library API used in-process by tests and ``gcs demo``; the ``sim-vehicle``
console script wraps it. One asyncio task runs everything: it steps the shared ``World`` at
``physics_hz`` simulated Hz, runs each autopilot's slow state machine at ``autopilot_hz``, and
after every physics step builds the telemetry due at that simulated instant, so message rates
and timestamps hold in simulated time; what a vehicle says during one wake-up leaves as one
batch (one datagram while it fits). The loop wakes once per physics step of simulated time
(10 ms wall at speedup 1, 2 ms at speedup 5), but never more often than
``MIN_LOOP_WALL_PERIOD_S`` of wall time; above that speedup it runs several physics steps per
wake-up, and incoming setpoints only take effect once per wake-up (a warning says so when that
is coarser than ``INPUT_HZ``). Incoming packets are handled as they arrive, and the replies
(ACKs, parameters) leave at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.autopilot import Autopilot, make_autopilot
from sim_vehicle_stub.autopilot.base import is_velocity_setpoint
from sim_vehicle_stub.emulator_thread import EmulatorThread
from sim_vehicle_stub.endpoint import Encoder, Link, TcpLink, UdpLink, join_datagrams
from sim_vehicle_stub.estimate import (
    ARDUPILOT_ESTIMATE,
    EXACT_ESTIMATE,
    PX4_ESTIMATE,
    EstimateModel,
)
from sim_vehicle_stub.fast_telemetry import (
    GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED,
    global_position_int_fields,
    local_position_ned_fields,
    pack_rows,
)
from sim_vehicle_stub.faults import FaultConfig, LinkCut, LinkFaults
from sim_vehicle_stub.telemetry import BUILDERS, HEARTBEAT, STREAMABLE, TelemetryScheduler
from sim_vehicle_stub.vehicles import VehicleSetup, VehicleState
from sim_vehicle_stub.world import GeoRef, World
from swarm_base.clock import SimClock
from swarm_base.dynamics import VehicleModel

log = logging.getLogger("sim_vehicle_stub")
HEARTBEAT_COLUMN = STREAMABLE.index(HEARTBEAT)
#: the columns packed in numpy for all due vehicles at once (sim_vehicle_stub.fast_telemetry),
#: when at least FAST_MIN_ROWS of them fall due in one step (a small fleet packs one by one)
FAST_MIN_ROWS = 24
FAST_COLUMNS = (
    STREAMABLE.index(GLOBAL_POSITION_INT.msgid),
    STREAMABLE.index(LOCAL_POSITION_NED.msgid),
)

FLAVORS = ("px4", "ardupilot")
TRANSPORTS = ("udp", "tcp", "shared-udp")
DEFAULT_BASE_PORT = {"udp": 14540, "tcp": 5760, "shared-udp": 14550}
DEFAULT_TRANSPORT = {"px4": "udp", "ardupilot": "tcp"}
# Realistic time from power-on until arming is allowed (EKF has a GPS position).
DEFAULT_BOOT_TIME_S = {"px4": 36.0, "ardupilot": 40.0}
# Estimate errors each flavour reports when noise is on (sim_vehicle_stub.estimate), as measured
# on each SITL: ArduPilot's noise and AMSL bias, PX4's relative-altitude bias and EKF origin.
ESTIMATE_MODELS: dict[str, EstimateModel] = {"px4": PX4_ESTIMATE, "ardupilot": ARDUPILOT_ESTIMATE}
TCP_PORT_STEP = 10  # ArduPilot SITL instance i listens on 5760 + 10 i
COMPID = 1
# Floor on the loop's wall period: at huge speedups the loop sub-steps instead of spinning.
MIN_LOOP_WALL_PERIOD_S = 0.002
# Setpoint streams run at 20-50 Hz; the loop should apply inputs at least this often (sim Hz).
INPUT_HZ = 50.0
# An overloaded loop simulates at most this many steps in one wake-up, then gives up time.
MAX_CATCHUP_STEPS = 50
# A wake-up with more than this many times its usual steps is late; telemetry is thinned only
# when this many late wake-ups come in a row (a sustained overload), so a one-off stall (a GC
# pause, the scheduler) is caught up in full and no telemetry is lost to it.
OVERLOAD_FACTOR = 4
OVERLOAD_STREAK = 2


@dataclass
class EmulatorStats:
    """Loop performance figures (for the benchmark)."""

    physics_steps: int = 0
    autopilot_ticks: int = 0
    telemetry_messages: int = 0
    loop_iterations: int = 0
    skipped_sim_s: float = 0.0
    thinned_wakeups: int = 0  # overloaded wake-ups that built telemetry once, not every step
    #: SET_POSITION_TARGET_LOCAL_NED that reached a vehicle (after the sysid/compid checks):
    #: what a ground station's setpoint stream delivered, to set against what it sent
    setpoints_received: int = 0
    started_sim_s: float = 0.0
    started_wall_s: float = 0.0
    started_cpu_s: float = 0.0
    per_message: dict[str, int] = field(default_factory=dict)


def _checked_transport(
    vehicles: list[VehicleSetup],
    flavor: str,
    transport: str | None,
    signing_key: bytes | None,
    physics_hz: float,
    min_loop_wall_s: float,
) -> str:
    """Refuse ``Emulator`` options that cannot work (ValueError); return the transport, the
    flavour's default when None. The port range is checked once the base port is known."""
    if flavor not in FLAVORS:
        raise ValueError(f"flavor must be one of {FLAVORS}, got {flavor!r}")
    transport = transport or DEFAULT_TRANSPORT[flavor]
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
    if not vehicles:
        raise ValueError("at least one vehicle is needed")
    sysids = [v.sysid for v in vehicles]
    if len(set(sysids)) != len(sysids):
        raise ValueError("vehicle sysids must be unique")
    if signing_key is not None and len(signing_key) != 32:
        raise ValueError("signing_key must be 32 bytes")
    if physics_hz < 100.0:
        raise ValueError("physics_hz must be >= 100")
    if not min_loop_wall_s > 0:
        raise ValueError("min_loop_wall_s must be > 0")
    return transport


class Emulator:
    """N emulated PX4 or ArduPilot vehicles on loopback. Use ``async with`` or start/stop."""

    def __init__(
        self,
        vehicles: list[VehicleSetup],
        flavor: str = "px4",
        transport: str | None = None,
        base_port: int | None = None,
        host: str = "127.0.0.1",
        local_base_port: int | None = None,
        clock: SimClock | None = None,
        signing_key: bytes | None = None,
        faults: FaultConfig | None = None,
        boot_time_s: float | None = None,
        physics_hz: float = 100.0,
        autopilot_hz: float = 20.0,
        model: VehicleModel | None = None,
        ref: tuple[float, float, float] | None = None,
        min_loop_wall_s: float = MIN_LOOP_WALL_PERIOD_S,
        estimate_noise: bool = True,
        seed: int = 0,
        coalesce: bool = False,
    ) -> None:
        """Build (not start) the emulator.

        flavor: "px4" or "ardupilot". transport: "udp" (PX4 style: vehicle i sends to
        host:base_port+i from local port local_base_port+i, or an OS-chosen port), "tcp"
        (ArduPilot style: vehicle i listens on host:base_port+10*i) or "shared-udp" (all
        vehicles on one socket sending to host:base_port). Defaults follow the flavour.
        boot_time_s: seconds after start before arming is allowed (None = realistic
        default: 36 s PX4, 40 s ArduPilot). signing_key: 32 bytes enables MAVLink 2 signing.
        ref: (lat, lon, alt) anchor of the truth ENU frame (default: first vehicle's home).
        min_loop_wall_s: the shortest wall time between two wake-ups of the main loop.
        estimate_noise: report the state as a real EKF does (ArduPilot: velocity noise of
        ~2.4 cm/s, a few cm of position wander, AMSL altitude +0.1 m; PX4: relative altitude
        -0.155 m and LOCAL_POSITION_NED from an EKF origin ~1.6 m above home, HOME_POSITION
        x/y/z saying where home is in it); False gives exact telemetry for tests that need it.
        seed: makes that noise repeatable.
        coalesce: "shared-udp" only: each wake-up's telemetry of all vehicles shares datagrams
        of up to 1400 bytes, as a router or mesh radio that batches would deliver it.
        """
        transport = _checked_transport(
            vehicles, flavor, transport, signing_key, physics_hz, min_loop_wall_s
        )
        self.setups = list(vehicles)
        self._sysids = np.array([v.sysid for v in self.setups], dtype=np.int64)
        self.flavor = flavor
        self.transport = transport
        self.base_port = DEFAULT_BASE_PORT[transport] if base_port is None else base_port
        n = len(vehicles)
        last_port = self.base_port + (TCP_PORT_STEP * (n - 1) if transport == "tcp" else n - 1)
        if transport != "shared-udp" and not (self.base_port > 0 and last_port <= 65535):
            raise ValueError(f"ports {self.base_port}..{last_port} do not fit in 1..65535")
        self.host = host
        self.local_base_port = local_base_port
        self.clock = clock or SimClock()
        self.signing_key = signing_key
        self.faults = faults or FaultConfig()
        self.boot_time_s = DEFAULT_BOOT_TIME_S[flavor] if boot_time_s is None else boot_time_s
        self.physics_dt = 1.0 / physics_hz
        self.min_loop_wall_s = min_loop_wall_s
        self.autopilot_every = max(1, round(physics_hz / autopilot_hz))
        self.model = model
        self.ref = ref
        self.estimate_model = ESTIMATE_MODELS[flavor] if estimate_noise else EXACT_ESTIMATE
        self.seed = seed
        if coalesce and transport != "shared-udp":
            raise ValueError("coalesce needs the shared-udp transport (one socket for all)")
        self.coalesce = coalesce
        self.world: World | None = None
        self.autopilots: list[Autopilot] = []
        self.by_sysid: dict[int, Autopilot] = {}
        self.encoders: list[Encoder] = []
        self.links: list[Link] = []
        self.link_of: list[Link] = []
        self.telemetry: TelemetryScheduler | None = None
        self.stats = EmulatorStats()
        self._task: asyncio.Task[None] | None = None
        self._running = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self.handler_errors = 0

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Bind the sockets and start the vehicles (boot time starts now)."""
        self._loop = asyncio.get_running_loop()
        now = self.clock.now()
        homes = np.array([[v.lat_deg, v.lon_deg, v.alt_m] for v in self.setups])
        ref = GeoRef(*(self.ref or homes[0]))
        self.world = World(
            ref,
            homes,
            np.array([v.battery_pct for v in self.setups]),
            np.radians([v.heading_deg for v in self.setups]),
            self.model,
            estimate=self.estimate_model,
            seed=self.seed,
        )
        self.world.time_s = now
        n = len(self.setups)
        self.telemetry = TelemetryScheduler(n, self.flavor, now)
        for i, setup in enumerate(self.setups):
            ap = make_autopilot(
                self.flavor, i, setup.sysid, self.world, self.telemetry, now, self.boot_time_s
            )
            self.autopilots.append(ap)
            self.by_sysid[setup.sysid] = ap
            self.encoders.append(Encoder(setup.sysid, COMPID, self.signing_key))
        self._build_links()
        for link in self.links:
            link.setpoint_fields = self._setpoint_fields
        try:
            for link in self.links:
                await link.open()
        except OSError:
            for link in self.links:
                link.close()
            raise
        self.stats = EmulatorStats(
            started_sim_s=now, started_wall_s=time.monotonic(), started_cpu_s=time.process_time()
        )
        self._warn_if_coarse()
        self._running = True
        self._task = asyncio.create_task(self._run(), name="sim-vehicle-loop")

    def loop_sim_period_s(self) -> float:
        """Simulated seconds between two wake-ups of the main loop at this clock's speedup."""
        return max(self.physics_dt, self.min_loop_wall_s * self.clock.speedup)

    def _warn_if_coarse(self) -> None:
        period = self.loop_sim_period_s()
        if period > 1.0 / INPUT_HZ + 1e-9:
            log.warning(
                "speedup %g: the loop wakes every %.0f ms of simulated time (wall floor %.1f ms);"
                " physics keeps %.0f Hz in sub-steps and telemetry keeps its simulated rates,"
                " but setpoints and commands take effect only every %.0f ms and telemetry"
                " leaves in bursts (below %.0f Hz of input updates)",
                self.clock.speedup,
                period * 1e3,
                self.min_loop_wall_s * 1e3,
                1.0 / self.physics_dt,
                period * 1e3,
                INPUT_HZ,
            )

    async def stop(self) -> None:
        """Stop the loop and close every socket."""
        self._running = False
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for link in self.links:
            await link.aclose()

    async def __aenter__(self) -> Emulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def run_in_thread(self) -> EmulatorThread:
        """Run this emulator on its own event loop in a daemon thread; returns once bound."""
        runner = EmulatorThread(self)
        runner.start()
        return runner

    # ------------------------------------------------------------------ wiring

    def _build_links(self) -> None:
        n = len(self.setups)
        if self.transport == "shared-udp":
            bind_port = 0 if self.local_base_port is None else self.local_base_port
            link = UdpLink(
                0,
                [s.sysid for s in self.setups],
                self.clock,
                LinkFaults(self.faults, 0),
                self.signing_key,
                self._dispatch,
                bind=(self.host, bind_port),
                remote=(self.host, self.base_port),
            )
            self.links = [link]
            self.link_of = [link] * n
            return
        for i, setup in enumerate(self.setups):
            common = (i, [setup.sysid], self.clock, LinkFaults(self.faults, i), self.signing_key)
            if self.transport == "udp":
                local = 0 if self.local_base_port is None else self.local_base_port + i
                link: Link = UdpLink(
                    *common,
                    self._dispatch,
                    bind=(self.host, local),
                    remote=(self.host, self.base_port + i),
                )
            else:
                link = TcpLink(
                    *common, self._dispatch, bind=(self.host, self.base_port + TCP_PORT_STEP * i)
                )
            self.links.append(link)
            self.link_of.append(link)

    # ------------------------------------------------------------------ incoming

    def _dispatch(self, link: Link, msg: Any) -> None:
        now = self.clock.now()
        target = getattr(msg, "target_system", 0)
        header = msg.get_header()
        src = (header.srcSystem, header.srcComponent)
        if target:
            if target not in link.serves:
                return
            targets = [target]
        else:
            targets = link.sysids
        target_comp = getattr(msg, "target_component", 0)
        if target_comp not in (0, COMPID):
            return
        for sysid in targets:
            if sysid == src[0]:
                continue  # our own packets echoed back by a router
            if sysid in self.faults.silent_sysids:
                continue
            ap = self.by_sysid[sysid]
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                self.stats.setpoints_received += 1
            if (
                msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING
                and self.flavor == "ardupilot"
            ):
                self._send(ap, self._setup_signing(ap, link, msg))
                continue
            try:
                replies = ap.handle(msg, now, src)
            except Exception:  # a message we cannot digest must not stop the vehicle
                self.handler_errors += 1
                log.exception("vehicle %d: error handling %s", sysid, msg.get_type())
                continue
            if replies:
                self._send(ap, replies)

    def _setpoint_fields(self, link: Link, src_sysid: int, fields: tuple[Any, ...]) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED from its wire fields (``Link.setpoint_fields``):
        the common case, a velocity setpoint for one of this link's vehicles in a local frame,
        is applied as ``_dispatch`` and the autopilot would apply the message; anything else
        returns False and goes the message path."""
        target, component, frame, mask = fields[13], fields[14], fields[15], fields[12]
        if (
            target not in link.serves
            or target == src_sysid
            or component not in (0, COMPID)
            or not is_velocity_setpoint(mask, frame)
            or target in self.faults.silent_sysids
        ):
            return False
        self.stats.setpoints_received += 1
        try:
            self.by_sysid[target].velocity_setpoint(
                self.clock.now(), mask, fields[4], fields[5], fields[6], fields[10]
            )
        except Exception:  # as _dispatch: a bad setpoint must not stop the vehicle
            self.handler_errors += 1
            log.exception("vehicle %d: error handling a velocity setpoint", target)
        return True

    def _setup_signing(self, ap: Autopilot, link: Link, msg: Any) -> list[Any]:
        """ArduPilot's SETUP_SIGNING: refused while armed; otherwise the key and timestamp are
        stored and used at once (signing starts one minute above the given timestamp, against
        replays of packets sent since the last save); an all-zero key and timestamp turn signing
        off. No acknowledgement: the GCS sees the vehicle's packets arrive signed. On a shared
        link the key applies to the whole link's incoming check."""
        if ap.armed:
            return [
                ap.statustext(mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")
            ]
        key = bytes(msg.secret_key)
        off = not any(key) and msg.initial_timestamp == 0
        new_key = None if off else key
        self.encoders[ap.index].set_key(new_key, msg.initial_timestamp + 60 * 100_000)
        link.set_signing_key(new_key)
        return []

    def _send(self, ap: Autopilot, msgs: list[Any]) -> None:
        self._send_packed(ap, self._pack(ap.index, msgs))

    def _pack(self, i: int, msgs: list[Any]) -> list[bytes]:
        """Vehicle ``i``'s messages as packets, numbered now (in the order they will leave)."""
        pack = self.encoders[i].pack
        return [pack(msg) for msg in msgs]

    def _send_packed(self, ap: Autopilot, packets: list[bytes]) -> None:
        if ap.sysid in self.faults.silent_sysids:
            return
        link = self.link_of[ap.index]
        for datagram in join_datagrams(packets):
            link.send(ap.sysid, datagram)

    # ------------------------------------------------------------------ main loop

    async def _run(self) -> None:
        assert self.world is not None and self.telemetry is not None
        world = self.world
        clock = self.clock
        dt = self.physics_dt
        steps_per_wake = math.ceil(self.loop_sim_period_s() / dt - 1e-9)
        max_steps = max(MAX_CATCHUP_STEPS, 5 * steps_per_wake)
        steps_done = 0
        late_streak = 0
        while self._running:
            now = clock.now()
            steps = int((now - world.time_s) / dt + 1e-9)
            if steps > max_steps:
                skipped = (steps - max_steps) * dt
                world.time_s += skipped  # overloaded: give up the time we cannot simulate
                self.stats.skipped_sim_s += skipped
                steps = max_steps
            # overloaded (far behind, wake after wake): physics still runs every step, but
            # telemetry is built once for the whole wake-up (what fell due twice is dropped),
            # which sheds the load
            late_streak = late_streak + 1 if steps > OVERLOAD_FACTOR * steps_per_wake else 0
            thin = late_streak >= OVERLOAD_STREAK
            if thin:
                self._note_overload(steps)
            # what the vehicles say during this wake-up's steps, packed in order, one batch each
            outbox: dict[int, list[bytes]] = defaultdict(list)
            for k in range(steps):
                world.step(dt)
                steps_done += 1
                if steps_done % self.autopilot_every == 0:
                    self._tick_autopilots(world.time_s, outbox)
                if not thin or k == steps - 1:
                    self._collect_telemetry(world.time_s, outbox)
            if self.coalesce:
                for link in self.links:
                    link.begin_batch()
            for i, packets in outbox.items():
                self._send_packed(self.autopilots[i], packets)
            if self.coalesce:
                for link in self.links:
                    link.flush_batch()
            self.stats.physics_steps = steps_done
            self.stats.loop_iterations += 1
            # wake when the next physics step is due, but not sooner than the wall floor
            wait_s = (world.time_s + dt - clock.now()) / clock.speedup
            await asyncio.sleep(max(self.min_loop_wall_s, wait_s))

    def _note_overload(self, steps: int) -> None:
        self.stats.thinned_wakeups += 1
        if self.stats.thinned_wakeups == 1:
            log.warning(
                "the loop fell %d physics steps behind (CPU overloaded at speedup %g):"
                " telemetry is thinned below the asked rates while it catches up",
                steps,
                self.clock.speedup,
            )

    def _tick_autopilots(self, now: float, outbox: dict[int, list[bytes]]) -> None:
        self.stats.autopilot_ticks += 1
        for ap in self.autopilots:
            out = ap.tick(now)
            if out:
                outbox[ap.index].extend(self._pack(ap.index, out))

    def _collect_telemetry(self, now: float, batches: dict[int, list[bytes]]) -> None:
        """Pack the messages due at simulated time ``now`` into each vehicle's batch. Position
        messages take a numbered empty slot here and are packed together after the loop."""
        assert self.telemetry is not None
        rows, cols = self.telemetry.due(now)
        if rows.size == 0:
            return
        silent = self.faults.silent_sysids
        built = 0
        # per fast column: vehicle indices, sequence numbers, and where each packet goes
        fast: dict[int, tuple[list[int], list[int], list[tuple[list[bytes], int]]]] = {}
        # numpy's fixed cost per call beats pymavlink only from a few dozen rows on
        use_fast = int(np.isin(cols, FAST_COLUMNS).sum()) >= FAST_MIN_ROWS
        for i, k in zip(rows.tolist(), cols.tolist(), strict=True):
            ap = self.autopilots[i]
            if silent and ap.sysid in silent:
                continue
            if k != HEARTBEAT_COLUMN and not ap.initialised:
                continue  # still booting: ArduPilot sends only HEARTBEAT (MAV_STATE_BOOT)
            if use_fast and k in FAST_COLUMNS and self._packs_fast(ap, k):
                idx, seqs, slots = fast.setdefault(k, ([], [], []))
                mav = self.encoders[i].mav
                idx.append(i)
                seqs.append(mav.seq)
                mav.seq = (mav.seq + 1) % 256
                slots.append((batches[i], len(batches[i])))
                batches[i].append(b"")
                built += 1
                continue
            msg = BUILDERS[STREAMABLE[k]](ap, now)
            if msg is None:
                continue
            msgs = msg if isinstance(msg, list) else [msg]
            batches[i].extend(self._pack(i, msgs))
            built += len(msgs)
        for k, (idx, seqs, slots) in fast.items():
            for (batch, at), packet in zip(slots, self._pack_fast(k, idx, seqs, now), strict=True):
                batch[at] = packet
        self.stats.telemetry_messages += built

    def _packs_fast(self, ap: Autopilot, column: int) -> bool:
        """Whether this row can be packed in numpy: unsigned, and the message carries a
        position (ArduPilot's GLOBAL_POSITION_INT before its fix and LOCAL_POSITION_NED before
        its EKF uses GPS are the per-message builders' cases)."""
        if self.encoders[ap.index].mav.signing.sign_outgoing:
            return False
        if column == FAST_COLUMNS[0]:
            return ap.has_gps_fix
        return ap.flavor != "ardupilot" or ap.ready

    def _pack_fast(self, column: int, idx: list[int], seqs: list[int], now: float) -> list[bytes]:
        assert self.world is not None
        rows = np.array(idx, dtype=np.intp)
        boot_s = np.array([self.autopilots[i].boot_s for i in idx])
        sysids = self._sysids[rows]
        if column == FAST_COLUMNS[0]:
            fields = global_position_int_fields(self.world, rows, boot_s, now, self.flavor)
            return pack_rows(GLOBAL_POSITION_INT, fields, sysids, np.array(seqs), COMPID)
        fields = local_position_ned_fields(self.world, rows, boot_s, now)
        return pack_rows(LOCAL_POSITION_NED, fields, sysids, np.array(seqs), COMPID)

    # ------------------------------------------------------------------ inspection

    def autopilot(self, sysid: int) -> Autopilot:
        return self.by_sysid[sysid]

    def state(self, sysid: int) -> VehicleState:
        """Ground truth of vehicle ``sysid`` (thread-safe enough for test assertions)."""
        assert self.world is not None, "emulator not started"
        ap = self.by_sysid[sysid]
        i = ap.index
        f = self.world.fleet
        p = f.p[i].copy()
        v = f.v[i].copy()
        d = p - self.world.home_enu[i]
        lat, lon, alt = self.world.geodetic()
        return VehicleState(
            sysid=sysid,
            position_enu=(float(p[0]), float(p[1]), float(p[2])),
            position_from_home_ned=(float(d[1]), float(d[0]), float(-d[2])),
            velocity_enu=(float(v[0]), float(v[1]), float(v[2])),
            lat_deg=float(lat[i]),
            lon_deg=float(lon[i]),
            alt_m=float(alt[i]),
            armed=ap.armed,
            landed=ap.landed,
            mode=ap.mode_name(),
            custom_mode=ap.custom_mode,
            phase=ap.phase.value,
            failsafe=ap.failsafe,
            battery_pct=float(f.battery[i]),
        )

    def states(self) -> list[VehicleState]:
        return [self.state(s.sysid) for s in self.setups]

    def addresses(self) -> dict[int, tuple[str, int]]:
        """sysid -> local (host, port) each vehicle's link is bound to / listens on."""
        return {s.sysid: self.link_of[i].address for i, s in enumerate(self.setups)}

    def link(self, sysid: int) -> Link:
        return self.link_of[self.by_sysid[sysid].index]

    def counters(self) -> dict[str, int]:
        """Link counters summed over every link."""
        total: dict[str, int] = defaultdict(int)
        for link in self.links:
            for name, value in vars(link.counters).items():
                if isinstance(value, int):
                    total[name] += value
        return dict(total)

    # ------------------------------------------------------------------ faults at run time

    def cut_link(
        self, duration_s: float, sysid: int | None = None, at_s: float | None = None
    ) -> None:
        """Kill both directions for ``duration_s`` simulated seconds from ``at_s`` (default now)."""
        start = self.clock.now() if at_s is None else at_s
        self.faults.cuts.append(LinkCut(start, duration_s, sysid))

    def set_silent(self, sysid: int, silent: bool = True) -> None:
        """A silent vehicle keeps flying but neither answers nor sends anything."""
        if silent:
            self.faults.silent_sysids.add(sysid)
        else:
            self.faults.silent_sysids.discard(sysid)

    # ------------------------------------------------------------------ benchmark figures

    def measured_rates(self) -> dict[str, float]:
        """Physics Hz and telemetry messages/s reached so far (simulated seconds)."""
        sim_elapsed = max(1e-9, self.clock.now() - self.stats.started_sim_s)
        wall = max(1e-9, time.monotonic() - self.stats.started_wall_s)
        cpu = time.process_time() - self.stats.started_cpu_s
        return {
            "sim_elapsed_s": sim_elapsed,
            "physics_hz": self.stats.physics_steps / sim_elapsed,
            "telemetry_msgs_per_s": self.stats.telemetry_messages / sim_elapsed,
            "skipped_sim_s": self.stats.skipped_sim_s,
            "cpu_pct": 100.0 * cpu / wall,
        }

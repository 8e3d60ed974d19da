"""The control tick of a swarm flight: telemetry snapshot -> law -> geofence -> setpoints.

Each tick snapshots every vehicle in the shared frame, detects lost links (heartbeat timeout
confirmed by silence), runs the law for the flying vehicles (or places the climbing ones during
bring-up), checks the geofence and sends one setpoint per commanded vehicle: velocity, or
position + velocity (gcs.swarm.position_targets) where the autopilot needs it."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import Status
from gcs.control.safety import limit_speed
from gcs.frames import enu_to_ned
from gcs.link.session.autopilots import profile
from gcs.link.session.registry import Snapshot
from gcs.scenario.loading import load_priorities
from gcs.swarm.bringup import BringUp
from gcs.swarm.commands import VehicleCommands
from gcs.swarm.context import FlightContext
from gcs.swarm.fusion import fuse_positions
from gcs.swarm.options import LOCAL_AGREE_M, LOCAL_FRESH_S
from gcs.swarm.position_targets import clamp_targets_to_fence
from gcs.swarm.states import PHASE_CODE, Event, Phase

TRIM_SAY_MPS = 0.05  # a velocity trim above this is worth a line to the operator


class ControlLoop:
    """The fixed-rate tick: every phase of the flight sends its setpoints from here."""

    def __init__(self, ctx: FlightContext, commands: VehicleCommands, bringup: BringUp) -> None:
        self.ctx = ctx
        self.commands = commands
        self.bringup = bringup

    async def run(self) -> None:
        dt = 1.0 / self.ctx.options.rate_hz
        clock = self.ctx.clock
        t0 = clock.now()
        k = 0
        while not self.ctx.stages.ended:
            await clock.sleep_until(t0 + k * dt)
            w0 = time.perf_counter()
            if (
                self.ctx.stages.started and self.ctx.paced_links
            ):  # they rest between ticks: read them now
                self.ctx.station.read_pending()
            now = clock.now()
            try:
                self._tick(now, dt)
            except Exception as exc:  # never let one bad tick silence the setpoint stream
                self.ctx.note(f"tick failed: {type(exc).__name__}: {exc}")
            self.ctx.tick_ms.append((time.perf_counter() - w0) * 1e3)
            self.ctx.ticks += 1
            k += 1
            behind = clock.now() - (t0 + k * dt)
            if behind > 0:  # the work of this tick ran into the next one
                self.ctx.late_ticks += 1
                k += int(behind // dt) + 1  # skip the ticks we can no longer make

    def _tick(self, now: float, dt: float) -> None:
        if self.ctx.reload_requested:
            self.ctx.reload_requested = False
            self.reload_priorities()
        if self.ctx.pending_ranks is not None:
            ranks, self.ctx.pending_ranks = self.ctx.pending_ranks, None
            try:
                self.ctx.controller.set_ranks(ranks)
                self.ctx.note(f"priorities now {dict(sorted(ranks.items(), key=lambda kv: kv[1]))}")
            except ValueError as exc:
                self.ctx.note(f"priority change refused: {exc}")
        self.ctx.stall_rule.note_stall(now, dt)
        snap = self.ctx.registry.snapshot(now)
        rows = self.ctx.rows
        p, v = self._precise_state(
            now, snap, snap.p[rows], np.where(np.isfinite(snap.v[rows]), snap.v[rows], 0.0)
        )
        battery = snap.battery[rows]
        # the law, bring-up and the live view see the velocity the positions show; the
        # setpoints get the trim back below (gcs.swarm.velocity_trim)
        self.ctx.trim.update(snap.position_boot_s[rows], snap.p[rows], snap.v[rows])
        trim = self._velocity_trim()
        v = v - trim
        self.ctx.p_last, self.ctx.v_last = p, v
        self._update_lost(
            now, self.ctx.stall_rule.link_lost(now, snap.last_heartbeat[rows], snap.last_seen[rows])
        )
        self.ctx.send_mask[:] = False
        self.ctx.steered[:] = False
        if self.ctx.stages.started:
            self._tick_flight(now, dt, p, v, battery, snap.armed[rows], snap.position_boot_s[rows])
            # vehicles being taken back (PX4 enters OFFBOARD only on a running stream)
            for i, on in self.ctx.hold_start.items():
                if on:
                    self.ctx.v_sp[i] = 0.0
                    self.ctx.send_mask[i] = True
        else:
            self.bringup.tick(p, v)
        # position + velocity vehicles need no trim: their own position loop takes the bias out
        steered_pv = self.ctx.steered & self.ctx.position_setpoints
        if trim.any():  # within the law's speed limits still
            m = self.ctx.send_mask & ~steered_pv
            self.ctx.v_sp[m] = limit_speed(self.ctx.v_sp[m] + trim[m], self.ctx.law)
        self._send_setpoints(now, self._position_target_ned(now, dt, snap, steered_pv))
        if self.ctx.view is not None and self.ctx.view.enabled and self.ctx.view.due():
            self.ctx.view.show(self.ctx.frame())

    def _update_lost(self, now: float, lost: NDArray[np.bool_]) -> None:
        for i in np.flatnonzero(lost).tolist():
            if self.ctx.phase[i] is not Phase.LOST and self.ctx.state.fire(i, Event.LINK_LOST):
                self.ctx.lost_at[i] = now
                self.ctx.lost_ever.append(int(self.ctx.specs[i].sysid))
                self.ctx.note(
                    f"LINK LOST: vehicle {self.ctx.specs[i].sysid} sent no heartbeat for "
                    f"{self.ctx.options.heartbeat_timeout_s:g} s; now an obstacle at its last "
                    "position"
                )
        for i in np.flatnonzero(~lost & (self.ctx.state.code == PHASE_CODE[Phase.LOST])).tolist():
            if self.ctx.stages.started:
                self.ctx.state.fire(i, Event.LINK_BACK)
                self.ctx.note(f"LINK BACK: vehicle {self.ctx.specs[i].sysid}; taking it back")
                self.ctx.spawn(self._reacquire(i))

    async def _reacquire(self, i: int) -> None:
        """A vehicle whose link came back: flown again if it was flown when it went silent
        (our mode set again: PX4 needs a setpoint stream first), else landed."""
        sysid = self.ctx.specs[i].sysid
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        if not self.ctx.registry.armed(veh):
            self.ctx.state.fire(i, Event.DISARMED)
            self.ctx.note(f"vehicle {sysid} came back disarmed; it is an obstacle on the ground")
            return
        if self.ctx.state.before_lost[i] is not Phase.FLYING:
            self.ctx.state.fire(i, Event.LAND)
            self.ctx.note(f"vehicle {sysid} came back; it was out of the flight, so it lands")
            await self.commands.land(i)
            return
        prof = self.ctx.profile(i)
        self.ctx.hold_start[i] = True  # zero-velocity stream while the mode is set
        try:
            if prof.stream_before_control:
                await self.ctx.clock.sleep(1.0)  # PX4 takes OFFBOARD only after a stream
            ok = await self.commands.mode_sequence(i, "RE-ACQUIRE", prof.resume())
        finally:
            self.ctx.hold_start[i] = False
        if ok and self.ctx.phase[i] is Phase.REACQUIRING:
            self.ctx.state.fire(i, Event.REACQUIRED)
            self.ctx.note(f"vehicle {sysid} re-acquired in {veh.mode}; flying on")
        elif self.ctx.phase[i] is Phase.REACQUIRING:
            self.ctx.state.fire(i, Event.LAND)
            await self.commands.land(i)

    def _tick_flight(
        self,
        now: float,
        dt: float,
        p: NDArray[np.float64],
        v: NDArray[np.float64],
        battery: NDArray[np.float64],
        armed: NDArray[np.bool_],
        vehicle_clock: NDArray[np.float64] | None = None,
    ) -> None:
        t = now - self.ctx.t_start
        ctrl = self.ctx.controller
        # arrived vehicles leave the flight: the autopilot's own landing (gentle touchdown,
        # auto-disarm) or hold; they are obstacles from here
        arrived = ctrl.arrived
        for i in np.flatnonzero(arrived & (self.ctx.status == Status.ACTIVE)).tolist():
            if self.ctx.options.at_target == "hold":
                self.ctx.state.fire(i, Event.ARRIVED_HOLD)
                self.ctx.spawn(self.commands.hold(i))
            else:
                self.ctx.state.fire(i, Event.ARRIVED_LAND)
                self.ctx.spawn(self.commands.land(i))
        self.ctx.mark_touchdowns(armed)
        self.land_empty_batteries(battery)
        self.check_modes()
        for i in np.flatnonzero(~arrived & ~armed & (self.ctx.status == Status.ACTIVE)).tolist():
            self.ctx.state.fire(i, Event.DISARMED)
            self.ctx.note(
                f"vehicle {self.ctx.specs[i].sysid} disarmed before reaching its target "
                f"(at {np.round(p[i], 2).tolist()}); it is now an obstacle"
            )
        self._check_fence(p)
        if self.ctx.stopping_vehicles:
            self.ctx.last_command = None  # the law no longer runs
            # hold/land commands are on their way: keep the stream alive with zero velocity
            self.ctx.v_sp[:] = 0.0
            self.ctx.send_mask[self.ctx.stopping_vehicles] = True
            return
        active_any = (self.ctx.status == Status.ACTIVE).any()
        # a lost, landed or failsafe vehicle is an obstacle where it was last seen (as the law
        # has it), not extrapolated along its last velocity for as long as it stays silent
        age = np.where(self.ctx.status == Status.ACTIVE, self.ctx.age, 0.0)
        cmd = ctrl.step(t, dt, p, v, battery, self.ctx.status, age) if active_any else None
        self.ctx.last_command = cmd
        # record one sample per tick (the sim records before stepping, so do we)
        self.ctx.recorder.sample(t, p, v, battery, vehicle_clock)
        self.ctx.recorder.yields(
            None if cmd is None else cmd.yielding, None if cmd is None else cmd.yield_pairs
        )
        if cmd is None:
            return
        v_cmd = cmd.v_cmd  # the law clamps to the geofence itself
        mask = cmd.commanded & (self.ctx.status == Status.ACTIVE)
        self.ctx.v_sp[:] = np.where(mask[:, None], v_cmd, 0.0)
        self.ctx.send_mask[:] = mask
        self.ctx.steered[:] = mask

    def _position_target_ned(
        self, now: float, dt: float, snap: Any, steered: NDArray[np.bool_]
    ) -> NDArray[np.float64] | None:
        """Each steered position + velocity vehicle's target in its own local NED frame (NaN
        rows: velocity only), from its latest LOCAL_POSITION_NED carried to now; None when no
        vehicle of the flight takes position + velocity setpoints."""
        if not self.ctx.position_setpoints.any():
            return None
        rows = self.ctx.rows
        local_t = snap.local_time[rows]
        fresh = (now - local_t < LOCAL_FRESH_S)[:, None]
        age = np.clip(now - local_t, 0.0, LOCAL_FRESH_S)[:, None]
        v_local = snap.local_v[rows]
        p_local = np.where(fresh, snap.local_p[rows] + v_local * age, np.nan)
        v_ned = enu_to_ned(self.ctx.v_sp)
        # the feed-forward stays the law's own velocity: a vehicle that tracks it with the
        # planned lag is then exactly on its target, and the position term only takes out
        # what differs (an estimate's bias, a slower velocity loop)
        p_ref = self.ctx.targets.update(
            now, dt, steered, v_ned, p_local, v_local, snap.position_boot_s[rows]
        )
        fence = self.ctx.scenario.geofence
        if fence is None or not self.ctx.stages.started:
            return p_ref  # (placing is bounded by its own velocity clamp, as before)
        # in flight a target is a command too: never outside the fence
        return clamp_targets_to_fence(
            p_ref, fence.min_xyz, fence.max_xyz, snap.home_enu[rows], snap.home_local[rows]
        )

    def _velocity_trim(self) -> NDArray[np.float64]:
        """Each vehicle's settled velocity-estimate bias (0 with the trim off, and for an
        autopilot whose loop does not track its velocity estimate); said once per vehicle when
        it is large enough to matter (> 5 cm/s)."""
        if not self.ctx.options.velocity_trim:
            return np.zeros((self.ctx.n, 3))
        trim = self.ctx.trim.bias
        trim[~self.ctx.trims_velocity] = 0.0
        big = (np.hypot(trim[:, 0], trim[:, 1]) > TRIM_SAY_MPS) & ~self.ctx.trim_said
        for i in np.flatnonzero(big):
            self.ctx.trim_said[i] = True
            fix = (
                "its position + velocity setpoints hold it on its positions"
                if self.ctx.position_setpoints[i]
                else "its setpoints are trimmed by that"
            )
            self.ctx.note(
                f"vehicle {self.ctx.specs[i].sysid} reports a velocity {trim[i, 0]:+.2f} m/s east, "
                f"{trim[i, 1]:+.2f} m/s north of what its positions show; {fix}"
            )
        return trim

    def _send_setpoints(self, now: float, p_ned: NDArray[np.float64] | None = None) -> None:
        """This tick's setpoint to every vehicle in ``send_mask``: velocity, with a position
        target where row ``p_ned`` is finite (the vehicle's local NED frame)."""
        idx = np.flatnonzero(self.ctx.send_mask)
        if self.ctx.stages.started:
            # vehicle-seconds under control, to express the setpoint rate each one received
            active = int(np.count_nonzero(self.ctx.status == Status.ACTIVE))
            if self.ctx.last_send_t is not None:
                self.ctx.active_vehicle_s += active * (now - self.ctx.last_send_t)
            self.ctx.last_send_t = now
            # only what the vehicles under control got (not the zero stream of those landing)
            self.ctx.setpoints_sent += int(np.count_nonzero(self.ctx.status[idx] == Status.ACTIVE))
        if idx.size == 0:
            return
        known = np.array([self.ctx.keys[i] is not None for i in idx.tolist()], dtype=bool)
        idx = idx[known]
        ned = enu_to_ned(self.ctx.v_sp[idx])
        pos = None if p_ned is None else p_ned[idx]
        self.ctx.setpoints_sent_total += int(idx.size)
        self.ctx.station.send_setpoints(
            self.ctx.rows[idx], ned, int(now * 1000), pos, batched=self.ctx.options.fast_setpoints
        )

    def _check_fence(self, p: NDArray[np.float64]) -> None:
        fence = self.ctx.scenario.geofence
        if fence is None:
            return
        tol = 0.05
        known = np.isfinite(p).all(axis=1)
        outside = known & (
            np.any(p < fence.min_xyz - tol, axis=1) | np.any(p > fence.max_xyz + tol, axis=1)
        )
        for i in np.flatnonzero(outside & (self.ctx.status == Status.ACTIVE)).tolist():
            self.ctx.state.fire(i, Event.FENCE)
            self.ctx.fenced_ever.append(int(self.ctx.specs[i].sysid))
            action = self.ctx.options.fence_action
            self.ctx.note(
                f"GEOFENCE BREACH: vehicle {self.ctx.specs[i].sysid} at "
                f"{np.round(p[i], 2).tolist()} "
                f"is outside the fence; commanding {action.upper()}"
            )
            self.ctx.spawn(self.commands.hold(i) if action == "hold" else self.commands.rtl(i))

    def land_empty_batteries(self, battery: NDArray[np.float64]) -> None:
        """A drone about to run out of energy lands where it is and becomes an obstacle: its
        mission is lost either way, falling out of the sky is worse."""
        floor = self.ctx.options.battery_land_pct
        if floor <= 0:
            return
        empty = np.isfinite(battery) & (battery <= floor) & (self.ctx.status == Status.ACTIVE)
        for i in np.flatnonzero(empty).tolist():
            self.ctx.state.fire(i, Event.LAND)
            self.ctx.note(
                f"LOW BATTERY: vehicle {self.ctx.specs[i].sysid} at {battery[i]:.0f} % "
                f"(<= {floor:g} %); landing it where it is, an obstacle from now on"
            )
            self.ctx.spawn(self.commands.land(i))

    def check_modes(self) -> None:
        """A flown vehicle seen in another mode than ours (a pilot took it, or its own
        failsafe) is no longer commanded: an obstacle, said once; back in our mode it is
        flown again. Modes are debounced by the registry, so one odd packet changes nothing."""
        # flown vehicles whose mode changed since they were last found in ours, and all the
        # uncommanded ones (their armed state matters too)
        stale = self.ctx.mode_changed_since_ours(Phase.FLYING).tolist()
        for i in stale + self.ctx.state.where(Phase.UNCOMMANDED):
            veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
            ours = profile(veh.flavour).control_mode
            if ours is None or not veh.mode:
                continue
            if self.ctx.phase[i] is Phase.FLYING and veh.mode == ours:
                self.ctx.mode_seen[i] = self.ctx.registry.mode_changes([self.ctx.rows[i]])[0]
                continue
            sysid = self.ctx.specs[i].sysid
            if self.ctx.phase[i] is Phase.FLYING and veh.mode != ours:
                self.ctx.state.fire(i, Event.MODE_LEFT)
                self.ctx.note(
                    f"vehicle {sysid} left {ours} (now {veh.mode}: its pilot or its own "
                    f"failsafe{self.ctx.said_lately(veh)}); no longer commanded, avoided as an "
                    "obstacle"
                )
            elif (
                self.ctx.phase[i] is Phase.UNCOMMANDED
                and veh.mode == ours
                and self.ctx.registry.armed(veh)
            ):
                self.ctx.state.fire(i, Event.REACQUIRED)
                self.ctx.note(f"vehicle {sysid} is back in {ours}; flying it again")

    def _precise_state(
        self,
        now: float,
        snap: Snapshot,
        p_global: NDArray[np.float64],
        v_global: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Shared-frame state from local + home where it agrees with the global position
        (``fusion.fuse_positions``); each vehicle whose two disagree is said once."""
        p, v, gap = fuse_positions(now, snap, self.ctx.rows, p_global, v_global)
        # how old each position is at the tick: 0 where local data was carried forward to
        # it, else since the last GLOBAL_POSITION_INT (the separation filter allows for it)
        local = np.isfinite(gap) & (gap < LOCAL_AGREE_M)
        self.ctx.age = np.where(
            local, 0.0, np.maximum(0.0, now - snap.position_time[self.ctx.rows])
        )
        for i in np.flatnonzero(
            np.isfinite(gap) & (gap >= LOCAL_AGREE_M) & ~self.ctx.local_disagree
        ):
            self.ctx.local_disagree[i] = True
            self.ctx.note(
                f"vehicle {self.ctx.specs[i].sysid}: LOCAL_POSITION_NED + home is "
                f"{gap[i]:.2f} m from "
                "GLOBAL_POSITION_INT; using the global position"
            )
        return p, v

    def reload_priorities(self) -> None:
        if self.ctx.priorities_path is None:
            self.ctx.note("SIGHUP: this scenario has no priority file to reload")
            return
        try:
            ranks = load_priorities(self.ctx.priorities_path)
            self.ctx.controller.set_ranks(ranks)
        except (ValueError, OSError) as exc:
            self.ctx.note(f"priority reload refused, keeping the old ranks: {exc}")
            return
        self.ctx.note(f"priorities reloaded from {self.ctx.priorities_path}")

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
from gcs.control.fence import clamp_to_fence
from gcs.control.safety import limit_speed
from gcs.frames import enu_to_ned
from gcs.swarm.options import FRESH_AFTER_STALL_S, LOCAL_FRESH_S
from gcs.swarm.position_targets import clamp_targets_to_fence
from gcs.swarm.states import PHASE_CODE, Event, Phase

TRIM_SAY_MPS = 0.05  # a velocity trim above this is worth a line to the operator
#: a gap of this many tick periods between two ticks is the loop's own stall
STALL_TICKS = 5
STALL_SAY_EVERY_S = 10.0  # sim seconds between two lines about stalls


class Ticks:
    """The tick part of ``SwarmFlight`` (a mixin: it works on the flight's state)."""

    # ------------------------------------------------------------------ the tick
    async def _tick_loop(self) -> None:
        dt = 1.0 / self.options.rate_hz
        clock = self.clock
        t0 = clock.now()
        k = 0
        while not self.stages.ended:
            await clock.sleep_until(t0 + k * dt)
            w0 = time.perf_counter()
            if self.stages.started and self.paced_links:  # they rest between ticks: read them now
                self.station.read_pending()
            now = clock.now()
            try:
                self._tick(now, dt)
            except Exception as exc:  # never let one bad tick silence the setpoint stream
                self.note(f"tick failed: {type(exc).__name__}: {exc}")
            self._tick_ms.append((time.perf_counter() - w0) * 1e3)
            self.ticks += 1
            k += 1
            behind = clock.now() - (t0 + k * dt)
            if behind > 0:  # the work of this tick ran into the next one
                self.late_ticks += 1
                k += int(behind // dt) + 1  # skip the ticks we can no longer make

    def _tick(self, now: float, dt: float) -> None:
        if self._reload_requested:
            self._reload_requested = False
            self._reload_priorities()
        if self._pending_ranks is not None:
            ranks, self._pending_ranks = self._pending_ranks, None
            try:
                self.controller.set_ranks(ranks)
                self.note(f"priorities now {dict(sorted(ranks.items(), key=lambda kv: kv[1]))}")
            except ValueError as exc:
                self.note(f"priority change refused: {exc}")
        self._note_stall(now, dt)
        snap = self.registry.snapshot(now)
        rows = self.rows
        p, v = self._precise_state(
            now, snap, snap.p[rows], np.where(np.isfinite(snap.v[rows]), snap.v[rows], 0.0)
        )
        battery = snap.battery[rows]
        # the law, bring-up and the live view see the velocity the positions show; the
        # setpoints get the trim back below (gcs.swarm.velocity_trim)
        self.trim.update(snap.position_boot_s[rows], snap.p[rows], snap.v[rows])
        trim = self._velocity_trim()
        v = v - trim
        self._p_last, self._v_last = p, v
        self._update_lost(
            now, self._link_lost(now, snap.last_heartbeat[rows], snap.last_seen[rows])
        )
        self.send_mask[:] = False
        self.steered[:] = False
        if self.stages.started:
            self._tick_flight(now, dt, p, v, battery, snap.armed[rows], snap.position_boot_s[rows])
            # vehicles being taken back (PX4 enters OFFBOARD only on a running stream)
            for i, on in self._hold_start.items():
                if on:
                    self.v_sp[i] = 0.0
                    self.send_mask[i] = True
        else:
            self._tick_bringup(p, v)
        # position + velocity vehicles need no trim: their own position loop takes the bias out
        steered_pv = self.steered & self._position_setpoints
        if trim.any():  # within the law's speed limits still
            m = self.send_mask & ~steered_pv
            self.v_sp[m] = limit_speed(self.v_sp[m] + trim[m], self.law)
        self._send_setpoints(now, self._position_target_ned(now, dt, snap, steered_pv))
        if self.view is not None and self.view.enabled and self.view.due():
            self.view.show(self.frame())

    def _note_stall(self, now: float, dt: float) -> None:
        """A gap between two ticks far longer than the period is this loop's own stall (a
        loaded or suspended machine), not the vehicles': what they sent meanwhile may not be
        read yet, so their silence is counted again from here (``_link_lost``)."""
        last, self._last_tick_at = self._last_tick_at, now
        if last is None or now - last <= STALL_TICKS * dt:
            return
        self._listening_since = now
        gap = now - last
        if gap <= min(1.0, self.options.heartbeat_timeout_s):
            return
        self._stalls_unsaid += 1
        if now - self._stall_said_at < STALL_SAY_EVERY_S:
            return  # a machine that keeps stalling gets a line every STALL_SAY_EVERY_S
        more = self._stalls_unsaid - 1
        self._stall_said_at, self._stalls_unsaid = now, 0
        self.note(
            f"the ground station itself stalled for {gap:.1f} s (a loaded or suspended "
            "machine?): no setpoints went out; link loss is judged from what comes in now"
            + (f" ({more} more such stalls since the last line)" if more else "")
        )

    def _fresh_since_stall(self, now: float) -> bool:
        """Whether what the registry holds may be taken as the vehicles' state now: not while
        this loop is stalled or has just been (the first tick after a stall not run yet, or
        less than ``FRESH_AFTER_STALL_S`` since it ran), as the backlog is read oldest first."""
        last = self._last_tick_at
        if last is not None and now - last > STALL_TICKS / self.options.rate_hz:
            return False
        return now - self._listening_since >= FRESH_AFTER_STALL_S

    def _link_lost(
        self, now: float, last_heartbeat: NDArray[np.float64], last_seen: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Heartbeat timeout, confirmed by silence: a lossy link that still delivers telemetry
        (20 Hz) is not lost because three 1 Hz heartbeats in a row were dropped; a vehicle that
        sends telemetry but no heartbeat at all for three timeouts is lost regardless. Only
        time this loop was listening counts (``_note_stall``)."""
        t = self.options.heartbeat_timeout_s
        heard = np.maximum(last_heartbeat, self._listening_since)
        seen = np.maximum(last_seen, self._listening_since)
        no_heartbeat = now - heard > t
        silent = now - seen > min(1.0, t)
        return (no_heartbeat & silent) | (now - heard > 3.0 * t)

    def _update_lost(self, now: float, lost: NDArray[np.bool_]) -> None:
        for i in np.flatnonzero(lost):
            if self.phase[i] is not Phase.LOST and self.state.fire(i, Event.LINK_LOST):
                self._lost_at[i] = now
                self._lost_ever.append(int(self.specs[i].sysid))
                self.note(
                    f"LINK LOST: vehicle {self.specs[i].sysid} sent no heartbeat for "
                    f"{self.options.heartbeat_timeout_s:g} s; now an obstacle at its last "
                    "position"
                )
        for i in np.flatnonzero(~lost & (self.state.code == PHASE_CODE[Phase.LOST])):
            if self.stages.started:
                self.state.fire(i, Event.LINK_BACK)
                self.note(f"LINK BACK: vehicle {self.specs[i].sysid}; taking it back")
                self._spawn(self._reacquire(i))

    async def _reacquire(self, i: int) -> None:
        """A vehicle whose link came back: flown again if it was flown when it went silent
        (our mode set again: PX4 needs a setpoint stream first), else landed."""
        sysid = self.specs[i].sysid
        veh = self.registry.vehicles[self.rows[i]]
        if not self.registry.armed(veh):
            self.state.fire(i, Event.DISARMED)
            self.note(f"vehicle {sysid} came back disarmed; it is an obstacle on the ground")
            return
        if self.state.before_lost[i] is not Phase.FLYING:
            self.state.fire(i, Event.LAND)
            self.note(f"vehicle {sysid} came back; it was out of the flight, so it lands")
            await self._land(i)
            return
        prof = self._profile(i)
        self._hold_start[i] = True  # zero-velocity stream while the mode is set
        try:
            if prof.stream_before_control:
                await self.clock.sleep(1.0)  # PX4 takes OFFBOARD only after a stream
            ok = await self._mode_sequence(i, "RE-ACQUIRE", prof.resume())
        finally:
            self._hold_start[i] = False
        if ok and self.phase[i] is Phase.REACQUIRING:
            self.state.fire(i, Event.REACQUIRED)
            self.note(f"vehicle {sysid} re-acquired in {veh.mode}; flying on")
        elif self.phase[i] is Phase.REACQUIRING:
            self.state.fire(i, Event.LAND)
            await self._land(i)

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
        t = now - self._t_start
        ctrl = self.controller
        # arrived vehicles leave the flight: the autopilot's own landing (gentle touchdown,
        # auto-disarm) or hold; they are obstacles from here
        arrived = ctrl.arrived
        for i in np.flatnonzero(arrived & (self.status == Status.ACTIVE)):
            if self.options.at_target == "hold":
                self.state.fire(i, Event.ARRIVED_HOLD)
                self._spawn(self._hold(i))
            else:
                self.state.fire(i, Event.ARRIVED_LAND)
                self._spawn(self._land(i))
        self._mark_touchdowns(armed)
        self._land_empty_batteries(battery)
        self._check_modes()
        for i in np.flatnonzero(~arrived & ~armed & (self.status == Status.ACTIVE)):
            self.state.fire(i, Event.DISARMED)
            self.note(
                f"vehicle {self.specs[i].sysid} disarmed before reaching its target "
                f"(at {np.round(p[i], 2).tolist()}); it is now an obstacle"
            )
        self._check_fence(p)
        if self._stopping:
            self.last_command = None  # the law no longer runs
            # hold/land commands are on their way: keep the stream alive with zero velocity
            self.v_sp[:] = 0.0
            self.send_mask[self._stopping] = True
            return
        active_any = (self.status == Status.ACTIVE).any()
        # a lost, landed or failsafe vehicle is an obstacle where it was last seen (as the law
        # has it), not extrapolated along its last velocity for as long as it stays silent
        age = np.where(self.status == Status.ACTIVE, self._age, 0.0)
        cmd = ctrl.step(t, dt, p, v, battery, self.status, age) if active_any else None
        self.last_command = cmd
        # record one sample per tick (the sim records before stepping, so do we)
        self._rec.sample(t, p, v, battery, vehicle_clock)
        self._rec.yields(
            None if cmd is None else cmd.yielding, None if cmd is None else cmd.yield_pairs
        )
        if cmd is None:
            return
        v_cmd = cmd.v_cmd  # the law clamps to the geofence itself
        mask = cmd.commanded & (self.status == Status.ACTIVE)
        self.v_sp[:] = np.where(mask[:, None], v_cmd, 0.0)
        self.send_mask[:] = mask
        self.steered[:] = mask

    def _position_target_ned(
        self, now: float, dt: float, snap: Any, steered: NDArray[np.bool_]
    ) -> NDArray[np.float64] | None:
        """Each steered position + velocity vehicle's target in its own local NED frame (NaN
        rows: velocity only), from its latest LOCAL_POSITION_NED carried to now; None when no
        vehicle of the flight takes position + velocity setpoints."""
        if not self._position_setpoints.any():
            return None
        rows = self.rows
        local_t = snap.local_time[rows]
        fresh = (now - local_t < LOCAL_FRESH_S)[:, None]
        age = np.clip(now - local_t, 0.0, LOCAL_FRESH_S)[:, None]
        v_local = snap.local_v[rows]
        p_local = np.where(fresh, snap.local_p[rows] + v_local * age, np.nan)
        v_ned = enu_to_ned(self.v_sp)
        # the feed-forward stays the law's own velocity: a vehicle that tracks it with the
        # planned lag is then exactly on its target, and the position term only takes out
        # what differs (an estimate's bias, a slower velocity loop)
        p_ref = self.targets.update(
            now, dt, steered, v_ned, p_local, v_local, snap.position_boot_s[rows]
        )
        fence = self.scenario.geofence
        if fence is None or not self.stages.started:
            return p_ref  # (placing is bounded by its own velocity clamp, as before)
        # in flight a target is a command too: never outside the fence
        return clamp_targets_to_fence(
            p_ref, fence.min_xyz, fence.max_xyz, snap.home_enu[rows], snap.home_local[rows]
        )

    def _velocity_trim(self) -> NDArray[np.float64]:
        """Each vehicle's settled velocity-estimate bias (0 with the trim off, and for an
        autopilot whose loop does not track its velocity estimate); said once per vehicle when
        it is large enough to matter (> 5 cm/s)."""
        if not self.options.velocity_trim:
            return np.zeros((self.n, 3))
        trim = self.trim.bias
        trim[~self._trims_velocity] = 0.0
        big = (np.hypot(trim[:, 0], trim[:, 1]) > TRIM_SAY_MPS) & ~self._trim_said
        for i in np.flatnonzero(big):
            self._trim_said[i] = True
            fix = (
                "its position + velocity setpoints hold it on its positions"
                if self._position_setpoints[i]
                else "its setpoints are trimmed by that"
            )
            self.note(
                f"vehicle {self.specs[i].sysid} reports a velocity {trim[i, 0]:+.2f} m/s east, "
                f"{trim[i, 1]:+.2f} m/s north of what its positions show; {fix}"
            )
        return trim

    def _send_setpoints(self, now: float, p_ned: NDArray[np.float64] | None = None) -> None:
        """This tick's setpoint to every vehicle in ``send_mask``: velocity, with a position
        target where row ``p_ned`` is finite (the vehicle's local NED frame)."""
        idx = np.flatnonzero(self.send_mask)
        if self.stages.started:
            # vehicle-seconds under control, to express the setpoint rate each one received
            active = int(np.count_nonzero(self.status == Status.ACTIVE))
            if self._last_send_t is not None:
                self._active_vehicle_s += active * (now - self._last_send_t)
            self._last_send_t = now
            # only what the vehicles under control got (not the zero stream of those landing)
            self.setpoints_sent += int(np.count_nonzero(self.status[idx] == Status.ACTIVE))
        if idx.size == 0:
            return
        known = np.array([self.keys[i] is not None for i in idx.tolist()], dtype=bool)
        idx = idx[known]
        ned = enu_to_ned(self.v_sp[idx])
        pos = None if p_ned is None else p_ned[idx]
        self.setpoints_sent_total += int(idx.size)
        self.station.send_setpoints(
            self.rows[idx], ned, int(now * 1000), pos, batched=self.options.fast_setpoints
        )

    def _clamp_to_fence(
        self, p: NDArray[np.float64], v_cmd: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        fence = self.scenario.geofence
        if fence is None:
            return v_cmd
        return clamp_to_fence(p, v_cmd, fence.min_xyz, fence.max_xyz, self.options.fence_gain)

    def _check_fence(self, p: NDArray[np.float64]) -> None:
        fence = self.scenario.geofence
        if fence is None:
            return
        tol = 0.05
        known = np.isfinite(p).all(axis=1)
        outside = known & (
            np.any(p < fence.min_xyz - tol, axis=1) | np.any(p > fence.max_xyz + tol, axis=1)
        )
        for i in np.flatnonzero(outside & (self.status == Status.ACTIVE)):
            self.state.fire(i, Event.FENCE)
            self._fenced_ever.append(int(self.specs[i].sysid))
            action = self.options.fence_action
            self.note(
                f"GEOFENCE BREACH: vehicle {self.specs[i].sysid} at {np.round(p[i], 2).tolist()} "
                f"is outside the fence; commanding {action.upper()}"
            )
            self._spawn(self._hold(i) if action == "hold" else self._rtl(i))

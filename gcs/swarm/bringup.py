"""Bring-up of a swarm flight: each vehicle from discovered to hovering on its start point.

Per vehicle, on its autopilot's profile: telemetry at the control rate, airframe limits and
ground-station-loss failsafes, a still position estimate, the start sequence (arm, our mode,
climb), then placing on the start point by the loop's setpoints, all within a time and
distance budget; a vehicle that runs away is held and the flight refused."""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import asdict

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.control import Status, VehicleLimits
from gcs.link.protocol.command import (
    CommandRequest,
)
from gcs.link.protocol.intervals import interval_requests
from gcs.link.protocol.modes import Flavour, mode_params
from gcs.link.protocol.params import ParamRead, ParamWrite
from gcs.link.session.autopilots import profile
from gcs.link.session.registry import Vehicle
from gcs.scenario.law import flock_controller
from gcs.swarm.commands import VehicleCommands
from gcs.swarm.context import FlightContext
from gcs.swarm.options import (
    OURS_WITHIN_S,
    START_REPEATS,
    STILL_S,
    FlightError,
)
from gcs.swarm.states import Event, Phase

log = logging.getLogger("gcs.bringup")


class BringUp:
    """Every vehicle from discovered to hovering on its start point, in parallel."""

    def __init__(self, ctx: FlightContext, commands: VehicleCommands) -> None:
        self.ctx = ctx
        self.commands = commands

    async def run(self) -> None:
        if self.ctx.view is not None:
            self.ctx.view.message("bringing vehicles up")
        tasks = [asyncio.create_task(self._bring_up(i)) for i in range(self.ctx.n)]
        budget = self.ctx.options.bringup_timeout_s
        try:
            pending = set(tasks)
            while not self.ctx.stages.stop_requested:
                if pending:
                    done, pending = await asyncio.wait(
                        pending, timeout=0.05, return_when=asyncio.FIRST_EXCEPTION
                    )
                    for t in done:
                        exc = t.exception()
                        if exc is not None:
                            self._bring_up_failed(tasks.index(t), exc)
                elif self._placed_and_ours():
                    if all(ph is Phase.LANDED for ph in self.ctx.phase):
                        raise FlightError("no vehicle could be brought up")
                    break
                else:
                    await asyncio.sleep(0.02)
                if self.ctx.runaway is not None:
                    raise FlightError(self.ctx.runaway + "; bring-up refused")
                lost = self.ctx.state.where(Phase.LOST)
                if lost:
                    names = ", ".join(str(self.ctx.specs[i].sysid) for i in lost)
                    raise FlightError(f"vehicle(s) {names} went silent during bring-up")
                # each vehicle's budget starts once it is armed (the EKF boot is not in it)
                now = self.ctx.clock.now()
                late = [
                    i
                    for i, t0 in self.ctx.climb_since.items()
                    if self.ctx.phase[i] is Phase.CLIMBING and now - t0 > budget
                ]
                if late:
                    names = ", ".join(self._placing_report(i) for i in late[:8])
                    raise FlightError(
                        f"vehicle(s) {names} not on their start point within {budget:g} s "
                        "of arming (bring-up timed out)"
                    )
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)  # none left unretrieved

    def _placed_and_ours(self) -> bool:
        """Whether the flight may start: every vehicle on its start point (or on the
        ground), each placed one seen in our mode (``_check_placing_modes``), and what the
        registry says is not from before a stall of this loop."""
        if not all(ph in (Phase.READY, Phase.LANDED) for ph in self.ctx.phase):
            return False
        for i in self.ctx.state.among(Phase.READY).tolist():
            # (one the check cannot judge does not hold it up: an armed one unseen in ours
            # refuses the bring-up within ``OURS_WITHIN_S``)
            if self.ctx.mode_seen[i] < 0 and self._mode_judgeable(
                self.ctx.registry.vehicles[self.ctx.rows[i]]
            ):
                return False
        return self.ctx.stall_rule.fresh(self.ctx.clock.now())

    def _bring_up_failed(self, i: int, exc: BaseException) -> None:
        """One vehicle's bring-up failed. Still disarmed on the ground (it would not arm,
        say) and ``on_bringup_failure = "fly-others"``: it stays there as an obstacle and the
        others fly. Otherwise (or once it was armed) the whole bring-up fails."""
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        # the autopilot's own reason, where it gave one (PX4: its checks for our mode)
        said = self.ctx.said_lately(veh) + veh.failing_checks(self._control_custom_mode(i))
        grounded = self.ctx.phase[i] is Phase.WAITING and not self.ctx.registry.armed(veh)
        if not grounded or self.ctx.options.on_bringup_failure != "fly-others":
            if said and isinstance(exc, FlightError):
                raise FlightError(f"{exc}{said}") from exc
            raise exc
        self.ctx.state.fire(i, Event.DISARMED)
        self.ctx.armed_by_us.discard(i)
        self.ctx.hold_start[i] = False
        self.ctx.note(
            f"vehicle {self.ctx.specs[i].sysid} cannot fly ({exc}{said}); it stays on the ground "
            "as an obstacle, the others fly (--on-bringup-failure land-all to land them all "
            "instead)"
        )

    def _control_custom_mode(self, i: int) -> int | None:
        """HEARTBEAT.custom_mode of our control mode on vehicle ``i`` (PX4 packs its main
        and sub mode in it), None where that does not apply."""
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        if veh.flavour is not Flavour.PX4:
            return None
        _, main, sub = mode_params(veh.flavour, "CONTROL")
        return int(main) << 16 | int(sub) << 24

    def _placing_report(self, i: int) -> str:
        """'3 (2.41 m from its start, 0.31 m/s)': why a vehicle is not READY."""
        p, v = self.ctx.position(i), self.ctx.velocity(i)
        err = float(np.linalg.norm(p - self.ctx.start[i]))
        speed = float(np.linalg.norm(v))
        return f"{self.ctx.specs[i].sysid} ({err:.2f} m from its start, {speed:.2f} m/s)"

    async def _request_telemetry(self, i: int) -> None:
        link, key = self.ctx.link_of(i)
        for req in interval_requests(
            key[1], 0, self.ctx.options.rate_hz, self.ctx.options.telemetry()
        ):
            out = await self.commands.send_command(key, req)
            if not out.ok and req.params[1] < 0:
                # a stream we never read kept on: costs bandwidth only (PX4 refuses some)
                log.debug("vehicle %d kept message %d on: %s", key[1], int(req.params[0]),
                          out.describe())  # fmt: skip
            elif not out.ok:
                why = "".join(f"; {w}" for w in link.signing_trouble([key[1]]))
                self.ctx.note(f"telemetry interval refused: {out.describe()}{why}")

    async def _request_check_report(self, i: int) -> None:
        """Ask an autopilot that explains refusals only in its check report for one now
        (PX4 sends it on a change; a ground station that connected later never saw it)."""
        if not self.ctx.profile(i).asks_for_check_report:
            return
        key = self.ctx.key(i)
        request = CommandRequest.make(mavlink.MAV_CMD_RUN_PREARM_CHECKS, target_system=key[1])
        out = await self.commands.send_command(key, request)
        if not out.ok:  # the report still comes whenever the checks change
            log.debug("vehicle %d: no arming-check report on request: %s", key[1], out.describe())

    async def _wait_state(self, i: int) -> None:
        """Until position and battery of vehicle ``i`` are known, and its position estimate
        has held still for ``STILL_S`` (an estimator settling after its first fix can jump by
        metres; placing a vehicle from a position that is about to jump sends it astray)."""
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        deadline = self.ctx.clock.now() + self.ctx.options.arm_wait_s
        while not (
            self.ctx.registry.has_position(veh) and math.isfinite(self.ctx.registry.battery(veh))
        ):
            if self.ctx.clock.now() > deadline:
                what = (
                    "position (GPS fix and home)"
                    if not self.ctx.registry.has_position(veh)
                    else "battery state"
                )
                raise FlightError(
                    f"vehicle {self.ctx.specs[i].sysid} reported no {what} within "
                    f"{self.ctx.options.arm_wait_s:g} s"
                )
            await self.ctx.clock.sleep(0.05)
        still_since = self.ctx.clock.now()
        ref = self.ctx.registry.position(veh)
        while self.ctx.clock.now() - still_since < STILL_S:
            await self.ctx.clock.sleep(0.1)
            p = self.ctx.registry.position(veh)
            if not np.isfinite(p).all() or np.linalg.norm(p - ref) > self.ctx.still_m:
                still_since, ref = self.ctx.clock.now(), p
            if self.ctx.clock.now() > deadline:
                raise FlightError(
                    f"vehicle {self.ctx.specs[i].sysid}: position estimate still moving after "
                    f"{self.ctx.options.arm_wait_s:g} s (not placing a vehicle that does not know "
                    "where it is)"
                )

    async def _read_params(self, i: int) -> None:
        """Vehicle ``i``'s airframe limits (its autopilot's own parameters), and its
        ground-station-loss failsafes set to land (the old values kept for the end)."""
        prof = self.ctx.profile(i)
        limits = prof.limit_param_names() if self.ctx.options.read_limits else []
        failsafe = dict(prof.failsafe_params) if self.ctx.options.set_failsafes else {}
        if not limits and not failsafe:
            return
        key = self.ctx.key(i)
        timeout = self.ctx.options.command_timeout_wall_s
        bytewise = prof.bytewise_params
        read = ParamRead([*limits, *failsafe], key[1], timeout_s=timeout, bytewise=bytewise)
        await self.ctx.station.run_machine(key, read)
        sysid = self.ctx.specs[i].sysid
        self.ctx.limits[i] = prof.limits_from_params(read.values)
        if read.missing:
            keeps = (
                "; the law keeps a stock quad's limits" if set(read.missing) & set(limits) else ""
            )
            self.ctx.note(
                f"vehicle {sysid}: no answer for parameter(s) {', '.join(read.missing)}{keeps}"
            )
        change = {
            name: (value, read.types[name])
            for name, value in failsafe.items()
            if name in read.values and read.values[name] != value
        }
        saved = {name: (read.values[name], t) for name, (_, t) in change.items()}
        flavour = str(self.ctx.flavour(i))
        if failsafe:
            ledger = self.ctx.failsafe_ledger
            left = await ledger.begin(flavour, sysid, read.values, saved, failsafe)
            if left:  # an earlier flight died before putting these back: theirs are originals
                self.ctx.note(
                    f"vehicle {sysid}: {', '.join(f'{k}={read.values[k]:g}' for k in left)} "
                    "left by an earlier flight that did not end; the values from before it "
                    f"({', '.join(f'{k}={v:g}' for k, (v, _) in left.items())}) come back at "
                    "the end"
                )
                saved.update(left)
            if ledger.trouble and not self.ctx.ledger_said:
                self.ctx.ledger_said = True
                self.ctx.note(
                    f"failsafe ledger unusable ({ledger.trouble}): should this "
                    "ground station die mid-flight, its next flight cannot restore the "
                    "failsafe values from before"
                )
        self.ctx.failsafe_saved[i] = saved
        if change:
            write = ParamWrite(change, key[1], timeout_s=timeout, bytewise=bytewise)
            await self.ctx.station.run_machine(key, write)
            if write.missing:
                self.ctx.note(
                    f"vehicle {sysid}: could not set {', '.join(write.missing)}; if this ground "
                    "station dies the vehicle follows its own settings"
                )
            for name in write.missing:
                self.ctx.failsafe_saved[i].pop(name, None)
            if write.missing:
                self.ctx.failsafe_ledger.restored(flavour, sysid, list(write.missing))

    def _check_altitude_frame(self, i: int) -> None:
        """Say so when a vehicle's home AMSL altitude and the origin's disagree, and refuse a
        start no climb within the law's ceiling can reach."""
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        offset = self.ctx.registry.home_offset_m(veh)
        sysid = self.ctx.specs[i].sysid
        if offset is not None and abs(offset) > self.ctx.options.altitude_tolerance_m:
            assert veh.home_lat_lon_alt is not None
            ref = self.ctx.options.altitude_ref
            rule = (
                "heights are flown above each vehicle's own home (--altitude-ref ground)"
                if ref == "ground"
                else "heights are AMSL minus the origin's altitude (--altitude-ref amsl)"
            )
            self.ctx.note(
                f"vehicle {sysid}: home is {offset:+.1f} m from the scenario origin's altitude "
                f"({veh.home_lat_lon_alt[2]:.1f} vs {self.ctx.scenario.origin.alt_m:.1f} m AMSL); "
                + rule
            )
        climb = float(self.ctx.start[i, 2] - self.ctx.ground_z[i])
        if climb > self.ctx.law.alt_max or self.ctx.start[i, 2] > self.ctx.law.alt_max:
            raise FlightError(
                f"vehicle {sysid}: its start is {climb:.1f} m above its ground, over the "
                f"law's ceiling alt_max = {self.ctx.law.alt_max:g} m (check --altitude-ref and the "
                "scenario's origin altitude)"
            )

    async def _bring_up(self, i: int) -> None:
        await self._request_telemetry(i)
        await self._request_check_report(i)
        await self._read_params(i)
        await self._wait_state(i)
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        home = self.ctx.registry.home_enu(veh)
        self.ctx.ground_z[i] = (
            float(home[2]) if home is not None else float(self.ctx.position(i)[2])
        )
        self._check_altitude_frame(i)
        climb = float(self.ctx.start[i, 2] - self.ctx.ground_z[i])
        self.ctx.armed_by_us.add(i)
        veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
        for attempt in range(1 + START_REPEATS):
            self.ctx.mode_seen[i] = -1  # our mode is set anew (``_check_placing_modes``)
            await self._start(i, climb)
            # from here the tick loop places the vehicle on its start point (READY)
            self.ctx.climb_since[i] = self.ctx.clock.now()
            self.ctx.state.fire(i, Event.ARMED)
            # an autopilot disarms a vehicle that does not take off soon after arming (PX4's
            # COM_DISARM_PRELAND): a lost ACK and its retries can take that long; arm again
            while self.ctx.phase[i] is Phase.CLIMBING and self.ctx.registry.armed(veh):
                await self.ctx.clock.sleep(0.1)
            if self.ctx.phase[i] is not Phase.CLIMBING or attempt == START_REPEATS:
                return
            self.ctx.note(
                f"vehicle {self.ctx.specs[i].sysid} disarmed before it was placed (its autopilot "
                "disarms one that does not take off in time); starting it again"
            )

    async def _start(self, i: int, climb: float) -> None:
        """The autopilot's start sequence: armed, in our mode (and climbing, where the
        autopilot takes off by itself)."""
        prof = self.ctx.profile(i)
        try:
            steps = prof.start(climb, self.ctx.options.arm_wait_s)
        except ValueError as exc:
            raise FlightError(f"vehicle {self.ctx.specs[i].sysid}: {exc}") from None
        if prof.stream_before_control:
            # setpoints stream (zero velocity) before the mode switch; the loop then climbs
            self.ctx.hold_start[i] = True
            try:
                await self.commands.run_sequence(i, steps)
            finally:
                self.ctx.hold_start[i] = False
        elif prof.takeoff_by_command and self.ctx.start[i, 2] - self.ctx.position(i)[2] <= (
            self.ctx.settle_tolerance_m
        ):
            await self.commands.run_sequence(i, steps[:2])  # already at the start height: mode, arm
        else:
            await self.commands.run_sequence(i, steps)

    def tick(self, p: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """Before t = 0: stream hold setpoints; place climbing vehicles on their start point.

        Placing is bounded: the aim point lies under the law's ceiling, the setpoint is
        clamped to the geofence and the climb speed, and a vehicle that ends up farther from
        its start than it has been by ``runaway_m`` is held and the flight refused."""
        if self.ctx.stopping_vehicles:
            self.ctx.v_sp[self.ctx.stopping_vehicles] = 0.0
            self.ctx.send_mask[self.ctx.stopping_vehicles] = True
            return
        self._check_placing_modes()
        opt = self.ctx.options
        err = np.linalg.norm(p - self.ctx.start, axis=1)
        settled = (err < self.ctx.settle_tolerance_m) & (
            np.linalg.norm(v, axis=1) < self.ctx.settle_speed_mps
        )
        for i in np.flatnonzero(settled).tolist():
            self.ctx.state.fire(i, Event.PLACED)
        climb_speed = opt.climb_speed_mps or 0.8 * self.ctx.law.vz_max
        aim = self.ctx.start.copy()
        aim[:, 2] = np.minimum(aim[:, 2], self.ctx.law.alt_max)
        for i in range(self.ctx.n):
            if self.ctx.keys[i] is None or self.ctx.status[i] == Status.LOST:
                continue
            ph = self.ctx.phase[i]
            if self.ctx.hold_start.get(i):
                self.ctx.v_sp[i] = 0.0
                self.ctx.send_mask[i] = True
            elif ph in (Phase.CLIMBING, Phase.READY) and np.isfinite(p[i]).all():
                if self._ran_away(i, float(err[i])):
                    continue
                cmd = (aim[i] - p[i]) * opt.climb_gain
                speed = float(np.linalg.norm(cmd))
                if speed > climb_speed:
                    cmd *= climb_speed / speed
                self.ctx.v_sp[i] = cmd
                self.ctx.send_mask[i] = True
                self.ctx.steered[i] = True
        self.ctx.v_sp[:] = self.ctx.clamp_to_fence(p, self.ctx.v_sp)

    def _mode_judgeable(self, veh: Vehicle) -> bool:
        """Whether a placed vehicle's mode tells whether we fly it: armed, mode known."""
        return bool(veh.mode) and self.ctx.registry.armed(veh)

    def _check_placing_modes(self) -> None:
        """An armed vehicle being placed that was seen in our mode and then left it (its
        pilot, or its own failsafe: PX4 holds when the setpoint stream stops) no longer
        follows the placing setpoints: waiting for it to reach its start point would only
        run out the bring-up budget, so the bring-up is refused at once (every armed vehicle
        holds, then lands). Modes are debounced by the registry, as in flight."""
        now = self.ctx.clock.now()
        for i in self.ctx.mode_changed_since_ours(Phase.CLIMBING, Phase.READY).tolist():
            veh = self.ctx.registry.vehicles[self.ctx.rows[i]]
            ours = profile(veh.flavour).control_mode
            if not self._mode_judgeable(veh):
                continue  # a disarmed one is started again by ``_bring_up``
            if ours is None or veh.mode == ours:  # (no mode of ours to judge by)
                self.ctx.mode_seen[i] = self.ctx.registry.mode_changes([self.ctx.rows[i]])[0]
            elif self.ctx.mode_seen[i] >= 0 or now - self.ctx.climb_since[i] > OURS_WITHIN_S:
                # seen in ours and changed since, or taken before it was seen (its start
                # sequence was accepted in ours: a ground-station stall hid the change)
                self.ctx.runaway = (
                    f"vehicle {self.ctx.specs[i].sysid} left {ours} while being placed (now "
                    f"{veh.mode}: its pilot or its own failsafe{self.ctx.said_lately(veh)})"
                )
                return

    def _ran_away(self, i: int, err: float) -> bool:
        """A vehicle moving away from where it is being sent is held, loudly, and the
        bring-up fails (whatever the cause: a wrong frame, a bad estimate, a mode change)."""
        self.ctx.closest[i] = min(self.ctx.closest[i], err)
        if err - self.ctx.closest[i] <= self.ctx.runaway_m or self.ctx.status[i] != Status.ACTIVE:
            return False
        self.ctx.state.fire(i, Event.HOLD)
        self.ctx.note(
            f"vehicle {self.ctx.specs[i].sysid} is moving away from its start point ({err:.1f} m "
            f"off, it had come within {self.ctx.closest[i]:.1f} m); holding it"
        )
        self.ctx.spawn(self.commands.hold(i))
        self.ctx.runaway = f"vehicle {self.ctx.specs[i].sysid} moved away from its start point"
        return True

    def apply_vehicle_limits(self) -> None:
        """Cap the law to the tightest airframe limits the vehicles reported (before t = 0)."""
        if not self.ctx.limits:
            return
        tight = VehicleLimits()
        for values in self.ctx.limits.values():
            tight = tight.tightest(VehicleLimits(**{**asdict(VehicleLimits()), **values}))
        capped = self.ctx.law.within(tight)
        if capped == self.ctx.law:
            return
        changed = {
            k: (getattr(self.ctx.law, k), getattr(capped, k))
            for k in ("a_max", "brake_accel", "vz_max", "landing_speed")
            if getattr(self.ctx.law, k) != getattr(capped, k)
        }
        self.ctx.note(
            "law capped to the vehicles' own limits: "
            + ", ".join(f"{k} {a:g} -> {b:g}" for k, (a, b) in changed.items())
        )
        self.ctx.law = capped
        ranks = self.ctx.controller.rank
        self.ctx.controller = flock_controller(
            self.ctx.scenario, self.ctx.method, capped, self.ctx.options.fence_gain
        )
        self.ctx.controller.rank = ranks  # as reloaded in flight, if it was

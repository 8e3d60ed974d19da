"""Bring-up of a swarm flight: each vehicle from discovered to hovering on its start point.

Per vehicle, on its autopilot's profile: telemetry at the control rate, airframe limits and
ground-station-loss failsafes, a still position estimate, the start sequence (arm, our mode,
climb), then placing on the start point by the loop's setpoints, all within a time and
distance budget; a vehicle that runs away is held and the flight refused."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.control import Status, VehicleLimits
from gcs.link.protocol.command import (
    CommandOutcome,
    CommandRequest,
    CommandStatus,
)
from gcs.link.protocol.intervals import interval_requests
from gcs.link.protocol.modes import Flavour, mode_params
from gcs.link.protocol.params import ParamRead, ParamWrite
from gcs.link.protocol.sequences import (
    SequenceMachine,
    VehicleStatus,
)
from gcs.link.session.autopilots import AutopilotProfile, profile
from gcs.link.session.registry import Vehicle, VehicleKey
from gcs.link.session.runner import walk_sequence
from gcs.link.transport.link import Link
from gcs.scenario.law import flock_controller
from gcs.swarm.options import (
    OURS_WITHIN_S,
    START_REPEATS,
    STILL_S,
    FlightError,
)
from gcs.swarm.states import Event, Phase

log = logging.getLogger("gcs.bringup")


class BringUp:
    """The bring-up part of ``SwarmFlight`` (a mixin: it works on the flight's state)."""

    # ------------------------------------------------------------------ commands out
    async def _send_command(self, key: VehicleKey, request: CommandRequest) -> CommandOutcome:
        """One command transaction on the station (wall-second timeouts, one at a time per
        vehicle)."""
        return await self.station.send_command(
            key,
            request,
            timeout_wall_s=self.options.command_timeout_wall_s,
            retries=self.options.command_retries,
        )

    # ------------------------------------------------------------------ bring-up
    def _key(self, i: int) -> VehicleKey:
        key = self.keys[i]
        assert key is not None
        return key

    def _link_of(self, i: int) -> tuple[Link, VehicleKey]:
        key = self.keys[i]
        assert key is not None
        return self.links[key[0]], key

    def _flavour(self, i: int) -> Flavour:
        key = self.keys[i]
        assert key is not None
        return self.registry.by_key[key].flavour

    def _profile(self, i: int) -> AutopilotProfile:
        return profile(self._flavour(i))

    async def _bring_up_all(self) -> None:
        if self.view is not None:
            self.view.message("bringing vehicles up")
        tasks = [asyncio.create_task(self._bring_up(i)) for i in range(self.n)]
        budget = self.options.bringup_timeout_s
        try:
            pending = set(tasks)
            while not self.stages.stop_requested:
                if pending:
                    done, pending = await asyncio.wait(
                        pending, timeout=0.05, return_when=asyncio.FIRST_EXCEPTION
                    )
                    for t in done:
                        exc = t.exception()
                        if exc is not None:
                            self._bring_up_failed(tasks.index(t), exc)
                elif self._placed_and_ours():
                    if all(ph is Phase.LANDED for ph in self.phase):
                        raise FlightError("no vehicle could be brought up")
                    break
                else:
                    await asyncio.sleep(0.02)
                if self._runaway is not None:
                    raise FlightError(self._runaway + "; bring-up refused")
                lost = self.state.where(Phase.LOST)
                if lost:
                    names = ", ".join(str(self.specs[i].sysid) for i in lost)
                    raise FlightError(f"vehicle(s) {names} went silent during bring-up")
                # each vehicle's budget starts once it is armed (the EKF boot is not in it)
                now = self.clock.now()
                late = [
                    i
                    for i, t0 in self._climb_since.items()
                    if self.phase[i] is Phase.CLIMBING and now - t0 > budget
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
        if not all(ph in (Phase.READY, Phase.LANDED) for ph in self.phase):
            return False
        for i in self.state.among(Phase.READY).tolist():
            # (one the check cannot judge does not hold it up: an armed one unseen in ours
            # refuses the bring-up within ``OURS_WITHIN_S``)
            if self._mode_seen[i] < 0 and self._mode_judgeable(
                self.registry.vehicles[self.rows[i]]
            ):
                return False
        return self._fresh_since_stall(self.clock.now())

    def _bring_up_failed(self, i: int, exc: BaseException) -> None:
        """One vehicle's bring-up failed. Still disarmed on the ground (it would not arm,
        say) and ``on_bringup_failure = "fly-others"``: it stays there as an obstacle and the
        others fly. Otherwise (or once it was armed) the whole bring-up fails."""
        veh = self.registry.vehicles[self.rows[i]]
        # the autopilot's own reason, where it gave one (PX4: its checks for our mode)
        said = self._said_lately(veh) + veh.failing_checks(self._control_custom_mode(i))
        grounded = self.phase[i] is Phase.WAITING and not self.registry.armed(veh)
        if not grounded or self.options.on_bringup_failure != "fly-others":
            if said and isinstance(exc, FlightError):
                raise FlightError(f"{exc}{said}") from exc
            raise exc
        self.state.fire(i, Event.DISARMED)
        self._armed_by_us.discard(i)
        self._hold_start[i] = False
        self.note(
            f"vehicle {self.specs[i].sysid} cannot fly ({exc}{said}); it stays on the ground "
            "as an obstacle, the others fly (--on-bringup-failure land-all to land them all "
            "instead)"
        )

    def _control_custom_mode(self, i: int) -> int | None:
        """HEARTBEAT.custom_mode of our control mode on vehicle ``i`` (PX4 packs its main
        and sub mode in it), None where that does not apply."""
        veh = self.registry.vehicles[self.rows[i]]
        if veh.flavour is not Flavour.PX4:
            return None
        _, main, sub = mode_params(veh.flavour, "CONTROL")
        return int(main) << 16 | int(sub) << 24

    def _placing_report(self, i: int) -> str:
        """'3 (2.41 m from its start, 0.31 m/s)': why a vehicle is not READY."""
        p, v = self._position(i), self._velocity(i)
        err = float(np.linalg.norm(p - self.start[i]))
        speed = float(np.linalg.norm(v))
        return f"{self.specs[i].sysid} ({err:.2f} m from its start, {speed:.2f} m/s)"

    def _vehicle_status(self, i: int) -> VehicleStatus:
        """What the link layer's sequence machines look at, from live telemetry."""
        veh = self.registry.vehicles[self.rows[i]]
        p = self.registry.position(veh)
        ground = self._ground_z.get(i, float("nan"))
        return VehicleStatus(
            armed=self.registry.armed(veh),
            mode=veh.mode,
            altitude_m=float(p[2] - ground),
            landed_state=self.registry.landed_state(veh),
            setpoint_stream_s=self.registry.setpoint_stream_s(veh, self.clock.now()),
        )

    async def _run_sequence(self, i: int, steps: Sequence[Any]) -> None:
        """Drive one of the link layer's sans-IO sequences against vehicle ``i``."""
        key = self._key(i)

        async def issue(request: CommandRequest) -> CommandOutcome:
            # a busy or lossy link may swallow every retry of one transaction: try again a
            # few times before the sequence gives up (these commands are idempotent)
            for _ in range(self.options.command_rounds):
                outcome = await self._send_command(key, request)
                if outcome.status is not CommandStatus.TIMED_OUT:
                    break
            return outcome

        machine = SequenceMachine(
            steps, target_system=key[1], retry_refusals=self._profile(i).retry_refusals
        )
        error = await walk_sequence(
            machine,
            self.clock.now,
            lambda: self._vehicle_status(i),
            issue,
            self.clock.sleep_until,
        )
        if error is not None:
            raise FlightError(error)

    async def _request_telemetry(self, i: int) -> None:
        link, key = self._link_of(i)
        for req in interval_requests(key[1], 0, self.options.rate_hz, self.options.telemetry()):
            out = await self._send_command(key, req)
            if not out.ok and req.params[1] < 0:
                # a stream we never read kept on: costs bandwidth only (PX4 refuses some)
                log.debug("vehicle %d kept message %d on: %s", key[1], int(req.params[0]),
                          out.describe())  # fmt: skip
            elif not out.ok:
                why = "".join(f"; {w}" for w in link.signing_trouble([key[1]]))
                self.note(f"telemetry interval refused: {out.describe()}{why}")

    async def _request_check_report(self, i: int) -> None:
        """Ask an autopilot that explains refusals only in its check report for one now
        (PX4 sends it on a change; a ground station that connected later never saw it)."""
        if not self._profile(i).asks_for_check_report:
            return
        key = self._key(i)
        request = CommandRequest.make(mavlink.MAV_CMD_RUN_PREARM_CHECKS, target_system=key[1])
        out = await self._send_command(key, request)
        if not out.ok:  # the report still comes whenever the checks change
            log.debug("vehicle %d: no arming-check report on request: %s", key[1], out.describe())

    async def _wait_state(self, i: int) -> None:
        """Until position and battery of vehicle ``i`` are known, and its position estimate
        has held still for ``STILL_S`` (an estimator settling after its first fix can jump by
        metres; placing a vehicle from a position that is about to jump sends it astray)."""
        veh = self.registry.vehicles[self.rows[i]]
        deadline = self.clock.now() + self.options.arm_wait_s
        while not (self.registry.has_position(veh) and math.isfinite(self.registry.battery(veh))):
            if self.clock.now() > deadline:
                what = (
                    "position (GPS fix and home)"
                    if not self.registry.has_position(veh)
                    else "battery state"
                )
                raise FlightError(
                    f"vehicle {self.specs[i].sysid} reported no {what} within "
                    f"{self.options.arm_wait_s:g} s"
                )
            await self.clock.sleep(0.05)
        still_since = self.clock.now()
        ref = self.registry.position(veh)
        while self.clock.now() - still_since < STILL_S:
            await self.clock.sleep(0.1)
            p = self.registry.position(veh)
            if not np.isfinite(p).all() or np.linalg.norm(p - ref) > self.still_m:
                still_since, ref = self.clock.now(), p
            if self.clock.now() > deadline:
                raise FlightError(
                    f"vehicle {self.specs[i].sysid}: position estimate still moving after "
                    f"{self.options.arm_wait_s:g} s (not placing a vehicle that does not know "
                    "where it is)"
                )

    async def _read_params(self, i: int) -> None:
        """Vehicle ``i``'s airframe limits (its autopilot's own parameters), and its
        ground-station-loss failsafes set to land (the old values kept for the end)."""
        prof = self._profile(i)
        limits = prof.limit_param_names() if self.options.read_limits else []
        failsafe = dict(prof.failsafe_params) if self.options.set_failsafes else {}
        if not limits and not failsafe:
            return
        key = self._key(i)
        timeout = self.options.command_timeout_wall_s
        bytewise = prof.bytewise_params
        read = ParamRead([*limits, *failsafe], key[1], timeout_s=timeout, bytewise=bytewise)
        await self.station.run_machine(key, read)
        sysid = self.specs[i].sysid
        self._limits[i] = prof.limits_from_params(read.values)
        if read.missing:
            keeps = (
                "; the law keeps a stock quad's limits" if set(read.missing) & set(limits) else ""
            )
            self.note(
                f"vehicle {sysid}: no answer for parameter(s) {', '.join(read.missing)}{keeps}"
            )
        change = {
            name: (value, read.types[name])
            for name, value in failsafe.items()
            if name in read.values and read.values[name] != value
        }
        saved = {name: (read.values[name], t) for name, (_, t) in change.items()}
        flavour = str(self._flavour(i))
        if failsafe:
            ledger = self.failsafe_ledger
            left = await ledger.begin(flavour, sysid, read.values, saved, failsafe)
            if left:  # an earlier flight died before putting these back: theirs are originals
                self.note(
                    f"vehicle {sysid}: {', '.join(f'{k}={read.values[k]:g}' for k in left)} "
                    "left by an earlier flight that did not end; the values from before it "
                    f"({', '.join(f'{k}={v:g}' for k, (v, _) in left.items())}) come back at "
                    "the end"
                )
                saved.update(left)
            if ledger.trouble and not self._ledger_said:
                self._ledger_said = True
                self.note(
                    f"failsafe ledger unusable ({ledger.trouble}): should this "
                    "ground station die mid-flight, its next flight cannot restore the "
                    "failsafe values from before"
                )
        self._failsafe_saved[i] = saved
        if change:
            write = ParamWrite(change, key[1], timeout_s=timeout, bytewise=bytewise)
            await self.station.run_machine(key, write)
            if write.missing:
                self.note(
                    f"vehicle {sysid}: could not set {', '.join(write.missing)}; if this ground "
                    "station dies the vehicle follows its own settings"
                )
            for name in write.missing:
                self._failsafe_saved[i].pop(name, None)
            if write.missing:
                self.failsafe_ledger.restored(flavour, sysid, list(write.missing))

    def _check_altitude_frame(self, i: int) -> None:
        """Say so when a vehicle's home AMSL altitude and the origin's disagree, and refuse a
        start no climb within the law's ceiling can reach."""
        veh = self.registry.vehicles[self.rows[i]]
        offset = self.registry.home_offset_m(veh)
        sysid = self.specs[i].sysid
        if offset is not None and abs(offset) > self.options.altitude_tolerance_m:
            assert veh.home_lat_lon_alt is not None
            ref = self.options.altitude_ref
            rule = (
                "heights are flown above each vehicle's own home (--altitude-ref ground)"
                if ref == "ground"
                else "heights are AMSL minus the origin's altitude (--altitude-ref amsl)"
            )
            self.note(
                f"vehicle {sysid}: home is {offset:+.1f} m from the scenario origin's altitude "
                f"({veh.home_lat_lon_alt[2]:.1f} vs {self.scenario.origin.alt_m:.1f} m AMSL); "
                + rule
            )
        climb = float(self.start[i, 2] - self._ground_z[i])
        if climb > self.law.alt_max or self.start[i, 2] > self.law.alt_max:
            raise FlightError(
                f"vehicle {sysid}: its start is {climb:.1f} m above its ground, over the "
                f"law's ceiling alt_max = {self.law.alt_max:g} m (check --altitude-ref and the "
                "scenario's origin altitude)"
            )

    async def _bring_up(self, i: int) -> None:
        await self._request_telemetry(i)
        await self._request_check_report(i)
        await self._read_params(i)
        await self._wait_state(i)
        veh = self.registry.vehicles[self.rows[i]]
        home = self.registry.home_enu(veh)
        self._ground_z[i] = float(home[2]) if home is not None else float(self._position(i)[2])
        self._check_altitude_frame(i)
        climb = float(self.start[i, 2] - self._ground_z[i])
        self._armed_by_us.add(i)
        veh = self.registry.vehicles[self.rows[i]]
        for attempt in range(1 + START_REPEATS):
            self._mode_seen[i] = -1  # our mode is set anew (``_check_placing_modes``)
            await self._start(i, climb)
            # from here the tick loop places the vehicle on its start point (READY)
            self._climb_since[i] = self.clock.now()
            self.state.fire(i, Event.ARMED)
            # an autopilot disarms a vehicle that does not take off soon after arming (PX4's
            # COM_DISARM_PRELAND): a lost ACK and its retries can take that long; arm again
            while self.phase[i] is Phase.CLIMBING and self.registry.armed(veh):
                await self.clock.sleep(0.1)
            if self.phase[i] is not Phase.CLIMBING or attempt == START_REPEATS:
                return
            self.note(
                f"vehicle {self.specs[i].sysid} disarmed before it was placed (its autopilot "
                "disarms one that does not take off in time); starting it again"
            )

    async def _start(self, i: int, climb: float) -> None:
        """The autopilot's start sequence: armed, in our mode (and climbing, where the
        autopilot takes off by itself)."""
        prof = self._profile(i)
        try:
            steps = prof.start(climb, self.options.arm_wait_s)
        except ValueError as exc:
            raise FlightError(f"vehicle {self.specs[i].sysid}: {exc}") from None
        if prof.stream_before_control:
            # setpoints stream (zero velocity) before the mode switch; the loop then climbs
            self._hold_start[i] = True
            try:
                await self._run_sequence(i, steps)
            finally:
                self._hold_start[i] = False
        elif prof.takeoff_by_command and self.start[i, 2] - self._position(i)[2] <= (
            self.settle_tolerance_m
        ):
            await self._run_sequence(i, steps[:2])  # already at the start height: mode, arm
        else:
            await self._run_sequence(i, steps)

    def _position(self, i: int) -> NDArray[np.float64]:
        """Latest shared-frame position (as the last tick saw it, else from the registry)."""
        if np.isfinite(self._p_last[i]).all():
            return self._p_last[i].copy()
        return self.registry.position(self.registry.vehicles[self.rows[i]])

    def _velocity(self, i: int) -> NDArray[np.float64]:
        if np.isfinite(self._p_last[i]).all():
            return self._v_last[i].copy()
        v = self.registry.velocity(self.registry.vehicles[self.rows[i]])
        return np.where(np.isfinite(v), v, 0.0)

    def _tick_bringup(self, p: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """Before t = 0: stream hold setpoints; place climbing vehicles on their start point.

        Placing is bounded: the aim point lies under the law's ceiling, the setpoint is
        clamped to the geofence and the climb speed, and a vehicle that ends up farther from
        its start than it has been by ``runaway_m`` is held and the flight refused."""
        if self._stopping:
            self.v_sp[self._stopping] = 0.0
            self.send_mask[self._stopping] = True
            return
        self._check_placing_modes()
        opt = self.options
        err = np.linalg.norm(p - self.start, axis=1)
        settled = (err < self.settle_tolerance_m) & (
            np.linalg.norm(v, axis=1) < self.settle_speed_mps
        )
        for i in np.flatnonzero(settled):
            self.state.fire(i, Event.PLACED)
        climb_speed = opt.climb_speed_mps or 0.8 * self.law.vz_max
        aim = self.start.copy()
        aim[:, 2] = np.minimum(aim[:, 2], self.law.alt_max)
        for i in range(self.n):
            if self.keys[i] is None or self.status[i] == Status.LOST:
                continue
            ph = self.phase[i]
            if self._hold_start.get(i):
                self.v_sp[i] = 0.0
                self.send_mask[i] = True
            elif ph in (Phase.CLIMBING, Phase.READY) and np.isfinite(p[i]).all():
                if self._ran_away(i, float(err[i])):
                    continue
                cmd = (aim[i] - p[i]) * opt.climb_gain
                speed = float(np.linalg.norm(cmd))
                if speed > climb_speed:
                    cmd *= climb_speed / speed
                self.v_sp[i] = cmd
                self.send_mask[i] = True
                self.steered[i] = True
        self.v_sp[:] = self._clamp_to_fence(p, self.v_sp)

    def _mode_judgeable(self, veh: Vehicle) -> bool:
        """Whether a placed vehicle's mode tells whether we fly it: armed, mode known."""
        return bool(veh.mode) and self.registry.armed(veh)

    def _check_placing_modes(self) -> None:
        """An armed vehicle being placed that was seen in our mode and then left it (its
        pilot, or its own failsafe: PX4 holds when the setpoint stream stops) no longer
        follows the placing setpoints: waiting for it to reach its start point would only
        run out the bring-up budget, so the bring-up is refused at once (every armed vehicle
        holds, then lands). Modes are debounced by the registry, as in flight."""
        now = self.clock.now()
        for i in self._mode_changed_since_ours(Phase.CLIMBING, Phase.READY).tolist():
            veh = self.registry.vehicles[self.rows[i]]
            ours = profile(veh.flavour).control_mode
            if not self._mode_judgeable(veh):
                continue  # a disarmed one is started again by ``_bring_up``
            if ours is None or veh.mode == ours:  # (no mode of ours to judge by)
                self._mode_seen[i] = self.registry.mode_changes([self.rows[i]])[0]
            elif self._mode_seen[i] >= 0 or now - self._climb_since[i] > OURS_WITHIN_S:
                # seen in ours and changed since, or taken before it was seen (its start
                # sequence was accepted in ours: a ground-station stall hid the change)
                self._runaway = (
                    f"vehicle {self.specs[i].sysid} left {ours} while being placed (now "
                    f"{veh.mode}: its pilot or its own failsafe{self._said_lately(veh)})"
                )
                return

    def _ran_away(self, i: int, err: float) -> bool:
        """A vehicle moving away from where it is being sent is held, loudly, and the
        bring-up fails (whatever the cause: a wrong frame, a bad estimate, a mode change)."""
        self._closest[i] = min(self._closest[i], err)
        if err - self._closest[i] <= self.runaway_m or self.status[i] != Status.ACTIVE:
            return False
        self.state.fire(i, Event.HOLD)
        self.note(
            f"vehicle {self.specs[i].sysid} is moving away from its start point ({err:.1f} m "
            f"off, it had come within {self._closest[i]:.1f} m); holding it"
        )
        self._spawn(self._hold(i))
        self._runaway = f"vehicle {self.specs[i].sysid} moved away from its start point"
        return True

    def _apply_vehicle_limits(self) -> None:
        """Cap the law to the tightest airframe limits the vehicles reported (before t = 0)."""
        if not self._limits:
            return
        tight = VehicleLimits()
        for values in self._limits.values():
            tight = tight.tightest(VehicleLimits(**{**asdict(VehicleLimits()), **values}))
        capped = self.law.within(tight)
        if capped == self.law:
            return
        changed = {
            k: (getattr(self.law, k), getattr(capped, k))
            for k in ("a_max", "brake_accel", "vz_max", "landing_speed")
            if getattr(self.law, k) != getattr(capped, k)
        }
        self.note(
            "law capped to the vehicles' own limits: "
            + ", ".join(f"{k} {a:g} -> {b:g}" for k, (a, b) in changed.items())
        )
        self.law = capped
        ranks = self.controller.rank
        self.controller = flock_controller(
            self.scenario, self.method, capped, self.options.fence_gain
        )
        self.controller.rank = ranks  # as reloaded in flight, if it was

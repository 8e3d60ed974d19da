"""Wires the mission protocol and AUTO executor (``sim_vehicle_stub.mission``) into an autopilot.

``Emulator._attach_missions`` imports this module if it exists and calls :func:`attach` once
per vehicle. Everything mission-specific that touches the autopilot lives here, so the
autopilot only keeps its three hooks (``mission_handle``, ``mission_command``,
``mission_tick``) and ``Phase.MISSION``:

- MISSION_* messages -> ``MissionServer.handle``; MAV_CMD_DO_SET_MISSION_CURRENT and
  MAV_CMD_MISSION_START (also reached through the AUTO / MISSION mode switch) -> the
  vehicle's ``VehicleMission.command``. A MISSION_START with a mission puts the vehicle in the
  flavour's mission mode (PX4 AUTO.MISSION, ArduCopter AUTO) and, once armed, in
  ``Phase.MISSION``.
- Every autopilot tick: protocol timers (``poll``), MISSION_CURRENT at its stream rate, start
  the mission when the vehicle is armed in mission mode, and stop the executor when another
  mode or a failsafe has taken the vehicle over.
- In ``Phase.MISSION`` the executor's velocity setpoint goes to the shared ``World``.
- MAV_CMD_DO_CHANGE_SPEED, once the autopilot accepts it, also sets the AUTO cruise speed.
"""

from __future__ import annotations

import logging
import math
import types
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.autopilot import (
    AC_AUTO,
    PX4_AUTO,
    PX4_AUTO_MISSION,
    Autopilot,
    Phase,
    px4_custom_mode,
)
from sim_vehicle_stub.mission import FlightLimits, VehicleMission

COMPID = 1
log = logging.getLogger("sim_vehicle_stub.mission")
PX4_MISSION_CURRENT_PERIOD_S = 1.0  # the emulated PX4 streams MISSION_CURRENT at 1 Hz


def _mission_mode(ap: Autopilot) -> int:
    return px4_custom_mode(PX4_AUTO, PX4_AUTO_MISSION) if ap.flavor == "px4" else AC_AUTO


def _in_mission_mode(ap: Autopilot) -> bool:
    return ap.custom_mode == _mission_mode(ap)


def _position_ned_from_home(ap: Autopilot) -> tuple[float, float, float]:
    i = ap.index
    d = ap.world.fleet.p[i] - ap.world.home_enu[i]
    return (float(d[1]), float(d[0]), -float(d[2]))


def _mission_current_period(ap: Autopilot) -> float:
    """PX4 streams it by default; ArduPilot sends it with the EXTENDED_STATUS group only."""
    if ap.flavor == "px4":
        return PX4_MISSION_CURRENT_PERIOD_S
    rate = float(ap.params["MAV1_EXT_STAT"]) if "MAV1_EXT_STAT" in ap.params else 0.0
    return 1.0 / rate if rate > 0 else math.inf


def _begin_flying(ap: Autopilot, now: float) -> None:
    vm: VehicleMission = ap.mission
    vm.executor.limits = FlightLimits.from_params(ap.flavor, ap.params)
    vm.executor.defaults = vm.executor.limits
    if vm.start(now, _position_ned_from_home(ap), ap.landed):
        ap.world.set_limits(ap.index, *ap.cruise_limits())
        ap.phase = Phase.MISSION
        ap.has_taken_off = ap.has_taken_off or not ap.landed


def attach(ap: Autopilot) -> None:
    """Give ``ap`` a VehicleMission and fill its mission hooks."""
    home = tuple(float(v) for v in ap.world.home_geodetic[ap.index])
    vm = VehicleMission(ap.sysid, COMPID, ap.flavor, home)  # type: ignore[arg-type]
    ap.mission = vm
    state: dict[str, float] = {"last_current_s": -math.inf, "errors": 0}
    ap.mission_errors = state  # type: ignore[attr-defined]

    def mission_handle(self: Autopilot, msg: Any, now: float) -> list[Any]:
        return vm.handle(msg, now)

    def mission_command(
        self: Autopilot, command: int, p: tuple[float, ...], now: float, out: list[Any]
    ) -> int:
        result, msgs = vm.command(command, p, now)
        out.extend(msgs)
        if command == mav.MAV_CMD_MISSION_START and result == mav.MAV_RESULT_ACCEPTED:
            self.custom_mode = _mission_mode(self)
            self.failsafe = ""
            if self.armed:
                _begin_flying(self, now)
            else:
                self.hold_here()  # armed later in this mode: the tick starts the mission
        return int(result)

    def mission_tick(self: Autopilot, now: float, out: list[Any]) -> None:
        try:
            step = vm.update(now, _position_ned_from_home(self), self.landed)
        except Exception:  # a mission bug must not stop the vehicle: hold and say so
            log.exception("vehicle %d: mission executor failed; holding", self.sysid)
            state["errors"] += 1
            vm.stop()
            self.enter_hold_mode()
            return
        v = step.velocity_ned
        self.world.follow_velocity(self.index, np.array([v[1], v[0], -v[2]]))
        out.extend(step.messages)

    base_change_speed = ap.cmd_change_speed

    def cmd_change_speed(speed: float) -> int:
        result = base_change_speed(speed)
        if result == mav.MAV_RESULT_ACCEPTED:
            vm.executor.set_speed(speed)  # AUTO flies at the new speed too
        return result

    base_tick = ap.tick

    def tick(now: float) -> list[Any]:
        out = base_tick(now)
        try:
            _mission_housekeeping(now, out)
        except Exception:  # counted and logged, never fatal to the emulator loop
            log.exception("vehicle %d: mission housekeeping failed", ap.sysid)
            state["errors"] += 1
        return out

    def _mission_housekeeping(now: float, out: list[Any]) -> None:
        if vm.executor.active and ap.phase != Phase.MISSION:
            vm.stop()  # a mode change or failsafe took over
        if (
            ap.armed
            and ap.phase == Phase.GROUND
            and _in_mission_mode(ap)
            and not vm.executor.active
            and vm.has_mission()
            and not vm.server.mission_complete
        ):
            _begin_flying(ap, now)  # armed while already in mission mode
        out.extend(vm.poll(now))
        period = _mission_current_period(ap)
        if now - state["last_current_s"] >= period:
            state["last_current_s"] = now
            out.extend(vm.server.periodic_messages())

    ap.mission_handle = types.MethodType(mission_handle, ap)  # type: ignore[method-assign]
    ap.mission_command = types.MethodType(mission_command, ap)  # type: ignore[method-assign]
    ap.mission_tick = types.MethodType(mission_tick, ap)  # type: ignore[method-assign]
    ap.tick = tick  # type: ignore[method-assign]
    ap.cmd_change_speed = cmd_change_speed  # type: ignore[method-assign]

"""AUTO mission execution: flying one vehicle's stored MISSION items.

Sans-IO like the server: the autopilot hands in the simulated time and the vehicle's
position, and gets back a velocity setpoint and the messages to send.

Interface for the autopilot::

    executor = MissionExecutor(server, limits=FlightLimits.for_flavour(flavour))
    executor.start(now, position_ned_m, landed)     # on entering AUTO / MISSION mode
    step = executor.update(now, position_ned_m, landed)  # every physics tick while in AUTO
    fleet.set_velocity(ENU of step.velocity_ned) ; send step.messages
    executor.stop()                                 # on leaving AUTO

``VehicleMission(sysid, compid, flavour, home)`` bundles server and executor for an
autopilot's hooks:
``handle``, ``poll``, ``command`` (MAV_CMD_MISSION_START / DO_SET_MISSION_CURRENT -> MAV_RESULT),
``start``, ``update``, ``stop``, ``mission_current_message``; ``sim_vehicle_stub.autopilot``
holds one per vehicle.

``position_ned_m`` is the vehicle's position in metres north/east/down from its own home (the
same frame as its LOCAL_POSITION_NED). ``step.landed_final`` tells the autopilot that a LAND /
RTL item has touched down (it disarms as its flavour does); ``step.complete`` that the mission
is finished (PX4 and ArduPilot both hold at the last position if it did not land).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_vehicle_stub.geo import geodetic_to_enu
from sim_vehicle_stub.mission_items import (
    CMD_CHANGE_SPEED,
    CMD_LAND,
    CMD_LOITER_TIME,
    CMD_LOITER_UNLIM,
    CMD_RTL,
    CMD_SET_MISSION_CURRENT,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    CURRENT_POSITION_OK,
    GLOBAL_ABS,
    MISSION,
    PX4,
    MissionItem,
    statustext,
)
from sim_vehicle_stub.mission_server import MissionServer


@dataclass(frozen=True)
class FlightLimits:
    """Speeds and radii of AUTO flight; defaults are the flavours' parameter defaults."""

    cruise_mps: float  # PX4 MPC_XY_CRUISE, ArduPilot WPNAV_SPEED
    climb_mps: float  # PX4 MPC_TKO_SPEED / MPC_Z_VEL_MAX_UP, ArduPilot WPNAV_SPEED_UP
    descent_mps: float  # PX4 MPC_Z_VEL_MAX_DN, ArduPilot WPNAV_SPEED_DN
    land_mps: float  # final descent: PX4 MPC_LAND_SPEED, ArduPilot LAND_SPEED
    land_slow_alt_m: float  # below this height the final land speed applies
    acceptance_radius_m: float  # PX4 NAV_ACC_RAD, ArduPilot WPNAV_RADIUS
    altitude_acceptance_m: float  # PX4 NAV_MC_ALT_RAD
    rtl_alt_m: float  # PX4 RTL_RETURN_ALT, ArduPilot RTL_ALT
    takeoff_mps: float = 0.0  # NAV_TAKEOFF climb (PX4 MPC_TKO_SPEED); 0: climb_mps
    position_gain_per_s: float = 1.0  # P gain from position error to velocity

    @classmethod
    def for_flavour(cls, flavour: str) -> FlightLimits:
        if flavour == PX4:
            return cls(5.0, 3.0, 1.5, 0.7, 5.0, 2.0, 0.8, 30.0, takeoff_mps=1.5)
        return cls(10.0, 2.5, 1.5, 0.5, 10.0, 2.0, 0.8, 15.0)

    @classmethod
    def from_params(cls, flavour: str, params: Any) -> FlightLimits:
        """Flavour defaults overridden by whichever of the named parameters ``params`` has.

        ``params`` maps parameter names to values (``in`` and ``[]``); ArduPilot's are in cm.
        """
        base = cls.for_flavour(flavour)
        names = (
            {
                "cruise_mps": ("MPC_XY_CRUISE", 1.0),
                "climb_mps": ("MPC_Z_VEL_MAX_UP", 1.0),
                "descent_mps": ("MPC_Z_VEL_MAX_DN", 1.0),
                "land_mps": ("MPC_LAND_SPEED", 1.0),
                "acceptance_radius_m": ("NAV_ACC_RAD", 1.0),
                "altitude_acceptance_m": ("NAV_MC_ALT_RAD", 1.0),
                "rtl_alt_m": ("RTL_RETURN_ALT", 1.0),
                "takeoff_mps": ("MPC_TKO_SPEED", 1.0),
            }
            if flavour == PX4
            else {
                "cruise_mps": ("WPNAV_SPEED", 0.01),
                "climb_mps": ("WPNAV_SPEED_UP", 0.01),
                "descent_mps": ("WPNAV_SPEED_DN", 0.01),
                "land_mps": ("LAND_SPEED", 0.01),
                "acceptance_radius_m": ("WPNAV_RADIUS", 0.01),
                "rtl_alt_m": ("RTL_ALT", 0.01),
            }
        )
        values = {
            key: float(params[name]) * scale
            for key, (name, scale) in names.items()
            if name in params and float(params[name]) > 0
        }
        return replace(base, **values)


@dataclass
class MissionStep:
    """What the autopilot should do this tick."""

    velocity_ned: np.ndarray  # m/s setpoint for the dynamics (north, east, down)
    messages: list[mav.MAVLink_message]  # MISSION_ITEM_REACHED, MISSION_CURRENT, STATUSTEXT
    phase: str  # idle, takeoff, waypoint, do, land, rtl_climb, rtl_return, paused, complete
    target_ned: np.ndarray | None = None  # where the vehicle is heading (home-relative)
    landed_final: bool = False  # a LAND/RTL item touched down: disarm per flavour
    complete: bool = False


class MissionExecutor:
    """Flies the stored MISSION items in AUTO: one state machine, velocity setpoints out."""

    def __init__(self, server: MissionServer, limits: FlightLimits | None = None) -> None:
        self.server = server
        self.defaults = limits or FlightLimits.for_flavour(server.flavour)
        self.limits = self.defaults
        self.active = False
        self._version = -1
        self._seq = -1
        self._phase = "idle"
        self._target: np.ndarray | None = None
        self._hold_until: float | None = None
        self._hold_point: np.ndarray | None = None
        self._rtl_alt_up = 0.0

    # ------------------------------------------------------------------ lifecycle

    def start(self, now: float, position_ned_m: Sequence[float], landed: bool) -> bool:
        """Enter AUTO: fly from the server's current item. False if there is nothing to fly."""
        items = self.server.items(MISSION)
        first = self.server.first_flyable_seq
        if len(items) <= first:
            return False
        if self.server.current_seq < first:
            self.server.current_seq = first
        self.active = True
        self.server.mission_running = True
        self._version = self.server.mission_version
        pos = np.asarray(position_ned_m, float)
        if self.server.mission_complete:  # finished before: hold until a client resets it
            self._phase, self._hold_point = "complete", pos.copy()
            self._seq = self.server.current_seq
            return True
        self._activate(self.server.current_seq, pos, now)
        return True

    def stop(self) -> None:
        """Leave AUTO (mode change): the mission keeps its current item for a later resume."""
        self.active = False
        self.server.mission_running = False
        self._phase = "idle"

    def set_speed(self, cruise_mps: float) -> None:
        """Cruise speed from outside (e.g. a parameter or MAV_CMD_DO_CHANGE_SPEED command)."""
        if cruise_mps > 0:
            self.limits = replace(self.limits, cruise_mps=float(cruise_mps))

    # ------------------------------------------------------------------ tick

    def update(self, now: float, position_ned_m: Sequence[float], landed: bool) -> MissionStep:
        """One control tick: advance through reached items, return the velocity setpoint."""
        pos = np.asarray(position_ned_m, dtype=float)
        messages: list[mav.MAVLink_message] = []
        if not self.active:
            return MissionStep(np.zeros(3), messages, "idle")
        server = self.server
        items = server.items(MISSION)
        if self._version != server.mission_version:  # re-uploaded or cleared in flight
            self._version = server.mission_version
            self._activate(server.current_seq, pos, now)
        elif server.current_seq != self._seq or (
            self._phase == "complete" and not server.mission_complete
        ):  # a client set the current item (also restarts a finished mission)
            self._activate(server.current_seq, pos, now)

        for _ in range(len(items) + 1):  # positionless items complete within the same tick
            if self._phase in ("complete", "idle", "paused"):
                break
            item = items[self._seq]
            reached, landed_final = self._progress(item, pos, landed, now)
            if not reached:
                break
            messages.append(server.note_reached(item.seq))
            if landed_final and self._seq == len(items) - 1:
                self._finish(messages, pos, "Mission complete: landed")
                return MissionStep(np.zeros(3), messages, "complete", None, True, True)
            if landed_final:
                self._advance(items, pos, now, messages)
                return MissionStep(np.zeros(3), messages, self._phase, None, True, False)
            if not item.autocontinue and server.flavour == PX4 and self._seq < len(items) - 1:
                # PX4 waits at an item without autocontinue until a client sets the next one
                self._phase = "paused"
                self._hold_point = self._target.copy() if self._target is not None else pos
                break
            self._advance(items, pos, now, messages)

        if self._phase in ("complete", "paused"):
            hold = self._hold_point if self._hold_point is not None else pos
            vel = np.zeros(3) if landed else self._toward(pos, hold)
            done = self._phase == "complete"
            return MissionStep(vel, messages, self._phase, hold, landed and done, done)
        vel = self._command(pos, landed)
        return MissionStep(vel, messages, self._phase, self._target)

    # ------------------------------------------------------------------ internals

    def _advance(
        self, items: list[MissionItem], pos: np.ndarray, now: float, messages: list
    ) -> None:
        if self._seq + 1 >= len(items):
            final = self._target if self._target is not None else pos
            self._finish(messages, final, "Mission complete")
            return
        self._activate(self._seq + 1, pos, now)
        messages.append(self.server.mission_current_message())

    def _finish(self, messages: list, hold: np.ndarray, text: str) -> None:
        self._phase = "complete"
        self._hold_point = np.array(hold, dtype=float)
        self.server.mission_complete = True
        messages.append(self.server.mission_current_message())
        messages.append(statustext(mav.MAV_SEVERITY_INFO, text))

    def _activate(self, seq: int, pos: np.ndarray, now: float) -> None:
        """Make ``seq`` the item being flown and work out its target."""
        items = self.server.items(MISSION)
        seq = max(seq, self.server.first_flyable_seq)
        self._hold_until = None
        if seq >= len(items):  # nothing (left) to fly: hold where we are
            self._phase, self._hold_point = "complete", pos.copy()
            self._seq = self.server.current_seq
            return
        self._seq = seq
        self.server.current_seq = seq
        self.server.mission_complete = False
        item = items[seq]
        cmd = item.command
        if cmd == CMD_TAKEOFF:
            self._phase = "takeoff"
            self._target = np.array([pos[0], pos[1], -self._altitude_up(item)])
        elif cmd in (CMD_WAYPOINT, CMD_LOITER_TIME, CMD_LOITER_UNLIM):
            self._phase = "waypoint"
            self._target = self._item_ned(item, pos)
        elif cmd == CMD_LAND:
            self._phase = "land"
            tgt = self._item_ned(item, pos)
            self._target = np.array([tgt[0], tgt[1], pos[2]])  # fly there at this height
        elif cmd == CMD_RTL:
            self._phase = "rtl_climb"
            self._rtl_alt_up = max(-pos[2], self.limits.rtl_alt_m)
            self._target = np.array([pos[0], pos[1], -self._rtl_alt_up])
        else:  # DO_ items have no position: keep flying towards the previous target
            self._phase = "do"
            if self._target is None:
                self._target = pos.copy()

    def _altitude_up(self, item: MissionItem) -> float:
        """Item altitude as metres above home."""
        if item.frame in GLOBAL_ABS:
            home_alt = self.server.home[2] if self.server.home else 0.0
            return item.z - home_alt
        return item.z

    def _item_ned(self, item: MissionItem, pos: np.ndarray) -> np.ndarray:
        """Item position as NED metres from home; lat/lon 0 means the current position."""
        up = self._altitude_up(item)
        if item.x == 0 and item.y == 0 and item.command in CURRENT_POSITION_OK:
            return np.array([pos[0], pos[1], -up])
        home = self.server.home
        if home is None:
            raise RuntimeError("MissionServer.set_home() must be called before AUTO")
        enu = geodetic_to_enu(home[0], home[1], home[2], item.lat_deg, item.lon_deg, home[2])
        return np.array([float(enu[1]), float(enu[0]), -up])

    def _progress(
        self, item: MissionItem, pos: np.ndarray, landed: bool, now: float
    ) -> tuple[bool, bool]:
        """(item reached, touched down) for the item being flown; moves RTL through its legs."""
        lim = self.limits
        tgt = self._target
        phase = self._phase
        if phase == "do":
            self._apply_do(item)
            return True, False
        if phase == "takeoff":
            return (-pos[2] >= -tgt[2] - lim.altitude_acceptance_m), False
        if phase == "waypoint":
            if item.command == CMD_LOITER_UNLIM:
                return False, False
            radius = item.param2 if item.command == CMD_WAYPOINT and item.param2 > 0 else 0.0
            radius = radius or lim.acceptance_radius_m
            if self._hold_until is None:
                inside = (
                    math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= radius
                    and abs(pos[2] - tgt[2]) <= lim.altitude_acceptance_m
                )
                if not inside:
                    return False, False
                hold = item.param1 if math.isfinite(item.param1) else 0.0
                self._hold_until = now + max(0.0, hold)
            return now >= self._hold_until, False
        if phase == "rtl_climb":
            if -pos[2] >= self._rtl_alt_up - lim.altitude_acceptance_m:
                self._phase = "rtl_return"
                self._target = np.array([0.0, 0.0, -self._rtl_alt_up])
            return False, False
        if phase == "rtl_return":
            if math.hypot(pos[0], pos[1]) <= 0.5:
                self._phase = "land"
                self._target = np.array([0.0, 0.0, pos[2]])
            return False, False
        if phase == "land":
            at_point = math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= 1.0
            return (landed and at_point), (landed and at_point)
        return False, False

    def _apply_do(self, item: MissionItem) -> None:
        if item.command == CMD_CHANGE_SPEED:
            kind = 1 if math.isnan(item.param1) else int(item.param1)
            speed = item.param2
            if speed == -2 or not math.isfinite(speed):  # -2: back to the default
                field_default = {2: "climb_mps", 3: "descent_mps"}.get(kind, "cruise_mps")
                self.limits = replace(
                    self.limits, **{field_default: getattr(self.defaults, field_default)}
                )
            elif speed > 0:
                name = {2: "climb_mps", 3: "descent_mps"}.get(kind, "cruise_mps")
                self.limits = replace(self.limits, **{name: float(speed)})

    def _command(self, pos: np.ndarray, landed: bool) -> np.ndarray:
        """Velocity setpoint for the active phase."""
        tgt = self._target if self._target is not None else pos
        lim = self.limits
        if self._phase == "land":
            vel = self._toward(pos, np.array([tgt[0], tgt[1], pos[2]]))
            if math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= 0.5:  # over the point: descend
                vel[2] = lim.land_mps if -pos[2] <= lim.land_slow_alt_m else lim.descent_mps
            return vel
        vel = self._toward(pos, tgt)
        if self._phase == "takeoff" and lim.takeoff_mps > 0:
            vel[2] = max(vel[2], -lim.takeoff_mps)
        if tgt[2] < pos[2] - 0.05 and (landed or -pos[2] < 1.0):
            vel[:2] = 0.0  # climb clear of the ground before moving sideways
            vel[2] = min(vel[2], -0.5)
        return vel

    def _toward(self, pos: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """P control toward ``tgt``, saturated by the cruise / climb / descent speeds."""
        lim = self.limits
        k = lim.position_gain_per_s
        err = tgt - pos
        vel = k * err
        h = math.hypot(vel[0], vel[1])
        if h > lim.cruise_mps:
            vel[:2] *= lim.cruise_mps / h
        vel[2] = float(np.clip(vel[2], -lim.climb_mps, lim.descent_mps))
        return vel


# ====================================================================== one vehicle's facade


class VehicleMission:
    """Server and executor of one vehicle behind the few calls an autopilot's hooks make.

    ``handle``/``poll`` for the protocol, ``command`` for MAV_CMD_MISSION_START and
    MAV_CMD_DO_SET_MISSION_CURRENT (the caller sends the COMMAND_ACK with the result), and
    ``start``/``update``/``stop`` around the time the vehicle is in its AUTO mission mode.
    """

    def __init__(
        self,
        sysid: int,
        compid: int,
        flavour: str,
        home: tuple[float, float, float],
        limits: FlightLimits | None = None,
    ) -> None:
        self.server = MissionServer(sysid, compid, flavour, home=home)
        self.executor = MissionExecutor(self.server, limits)

    def handle(self, msg: mav.MAVLink_message, now: float) -> list[mav.MAVLink_message]:
        return self.server.handle(msg, now)

    def poll(self, now: float) -> list[mav.MAVLink_message]:
        return self.server.poll(now)

    def mission_current_message(self) -> mav.MAVLink_mission_current_message:
        return self.server.mission_current_message()

    def has_mission(self) -> bool:
        """True when there is at least one item AUTO could fly."""
        return len(self.server.items(MISSION)) > self.server.first_flyable_seq

    def command(
        self, command: int, params: Sequence[float], now: float
    ) -> tuple[int, list[mav.MAVLink_message]]:
        """MAV_RESULT and extra messages for a mission command.

        MAV_CMD_MISSION_START (param1 = first item, 0 keeps the current one) only checks
        that there is a mission and picks the item; switching to the AUTO mission mode and
        calling :meth:`start` stay with the autopilot, which owns the modes.
        """
        p1 = params[0] if params else 0.0
        p2 = params[1] if len(params) > 1 else 0.0
        if command == CMD_SET_MISSION_CURRENT:
            return self.server.set_current_command(p1, p2)
        if command == mav.MAV_CMD_MISSION_START:
            if not self.has_mission():
                return mav.MAV_RESULT_DENIED, [
                    statustext(mav.MAV_SEVERITY_CRITICAL, "Mission start denied: no mission")
                ]
            if math.isfinite(p1) and int(p1) > 0 and not self.server.set_current(int(p1)):
                return mav.MAV_RESULT_DENIED, []
            return mav.MAV_RESULT_ACCEPTED, []
        return mav.MAV_RESULT_UNSUPPORTED, []

    def start(self, now: float, position_ned_m: Sequence[float], landed: bool) -> bool:
        return self.executor.start(now, position_ned_m, landed)

    def update(self, now: float, position_ned_m: Sequence[float], landed: bool) -> MissionStep:
        return self.executor.update(now, position_ned_m, landed)

    def stop(self) -> None:
        self.executor.stop()

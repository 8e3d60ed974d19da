"""One script of MAVLink exchanges a GCS runs against a PX4, recording what it sees.

The same ``run_script`` drives real PX4 SITL (SIH) and the emulator's PX4 flavour, so
tests/system/test_conformance_px4.py can compare the two observations. As in
``tests.support.ardupilot_script`` (whose ``Session`` it uses), everything is timed in the
vehicle's own clock (``time_boot_ms``); wall time only bounds the waits.
``run_mavsdk_mission`` is the second half: MAVSDK uploads a mission, arms, starts
AUTO.MISSION and waits for it to finish.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import struct
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.support.ardupilot_script import (
    Observation,
    Session,
    _rate,
    download_mission,
    upload_mission,
)

CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
OFFBOARD = 6  # PX4 main mode
CLIMB_M = 5.0
EAST_MPS = 2.0
M_PER_DEG_LAT = 111_195.0


class Px4Session(Session):
    """A ``Session`` that sends a ground station's HEARTBEAT once a second of wall time, as
    every GCS does (PX4 sends its STATUSTEXTs to a link only once it hears one there)."""

    def __init__(self, url: str, sysid: int, speedup: float) -> None:
        super().__init__(url, sysid, speedup)
        self._next_heartbeat = 0.0

    def pump(self, sim_s: float, until: Any = None) -> Any:
        def tick(msg: Any) -> bool:
            self._beat()
            return until is not None and until(msg)

        self._beat()
        return super().pump(sim_s, tick)

    def _beat(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            gcs, invalid = mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID
            self.conn.mav.heartbeat_send(gcs, invalid, 0, 0, 0)


def mode_name(custom_mode: int) -> str:
    """PX4's custom_mode as "main.sub" (4.3 = AUTO.LOITER, 4.6 = AUTO.LAND, 6.0 = OFFBOARD)."""
    return f"{(custom_mode >> 16) & 0xFF}.{(custom_mode >> 24) & 0xFF}"


def run_script(url: str, sysid: int, speedup: float = 1.0) -> Observation:
    """Run the whole script of exchanges against the PX4 at ``url``; observe."""
    obs = Observation()
    s = Px4Session(url, sysid, speedup)
    try:
        _boot_and_streams(s, obs)
        _params(s, obs)
        _ready(s, obs)
        _offboard_entry(s, obs)
        _climb_and_track(s, obs)
        _offboard_loss(s, obs)
        _land(s, obs)
        _mission(s, obs)
    finally:
        # HEARTBEAT is 1 Hz: its rate over the whole run, not a few seconds' worth
        beats = [t for t, m in s.log if m.get_type() == "HEARTBEAT"]
        obs["hb_rate_hz"] = (len(beats) - 1) / (beats[-1] - beats[0]) if len(beats) > 2 else None
        obs.texts = list(s.texts)
        obs["types_seen"] = sorted(s.types_seen)
        s.close()
    return obs


def _first_heartbeat(s: Px4Session) -> Any:
    wall_end = time.monotonic() + 30.0
    while time.monotonic() < wall_end:
        msg = s.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None and msg.get_srcSystem() == s.sysid and msg.get_srcComponent() == 1:
            s._take(msg)
            # the vehicle's clock comes from time_boot_ms, which HEARTBEAT lacks
            while s.t == 0.0 and time.monotonic() < wall_end:
                m = s.conn.recv_match(blocking=True, timeout=0.5)
                if m is not None:
                    s._take(m)
            return msg
    raise AssertionError("no HEARTBEAT from the vehicle")


def _boot_and_streams(s: Session, obs: Observation) -> None:
    hb = _first_heartbeat(s)
    obs["hb_type"] = hb.type
    obs["hb_autopilot"] = hb.autopilot
    obs["hb_custom_flag"] = bool(hb.base_mode & CUSTOM)
    obs["hb_first_mode"] = mode_name(hb.custom_mode)
    # PX4 streams a default set on its API link from boot: position and state among them
    t0 = s.t
    s.pump(3.0)
    seen = {m.get_type() for t, m in s.log if t >= t0}
    obs["default_streams"] = sorted(
        seen
        & {
            "HEARTBEAT",
            "SYS_STATUS",
            "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED",
            "EXTENDED_SYS_STATE",
            "HOME_POSITION",
            "ATTITUDE",
            "BATTERY_STATUS",
        }
    )
    # with the stock airframe EKF2 aligns for ~34 s before PX4 has a global position and
    # sends GLOBAL_POSITION_INT at all (HOME_POSITION and LOCAL_POSITION_NED come much earlier)
    gpi = s.wait_for("GLOBAL_POSITION_INT", 60.0)
    obs["gpi_first_s"] = None if gpi is None else round(s.t, 1)
    # what a ground station asks: position at 20 Hz, one unread stream stopped
    obs["ack_interval_gpi"] = s.interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20.0)
    obs["ack_interval_local"] = s.interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0)
    obs["ack_stop_attitude"] = s.command(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1
    )
    t1 = s.t
    s.pump(3.0)
    obs["gpi_rate_hz"] = _rate(s, "GLOBAL_POSITION_INT", t1 + 1.0, s.t)
    obs["local_rate_hz"] = _rate(s, "LOCAL_POSITION_NED", t1 + 1.0, s.t)
    obs["attitude_rate_hz"] = _rate(s, "ATTITUDE", t1 + 1.0, s.t)


PARAMS = (
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "NAV_DLL_ACT",
    "COM_DISARM_LAND",
    "MPC_LAND_SPEED",
    "MPC_LAND_ALT2",
    "MPC_Z_VEL_MAX_UP",
)


def _params(s: Session, obs: Observation) -> None:
    """Values and types of the parameters a swarm GCS reads (PX4 integers are bytewise)."""
    for name in PARAMS:
        p = s.param(name)
        obs[f"param_{name}"] = None if p is None else (_param_value(p), p.param_type)


def _param_value(p: Any) -> float:
    """A PARAM_VALUE's value, integer types decoded bytewise as PX4 sends them."""
    raw = struct.pack("<f", p.param_value)
    if p.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", raw)[0])
    return round(float(p.param_value), 4)


def _prearm(m: Any) -> bool:
    return bool(m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)


def _ready(s: Session, obs: Observation) -> None:
    """Wait for the pre-arm bit; note the mode PX4 starts in and its landed state."""
    ok = s.wait_for("SYS_STATUS", 60.0, _prearm)
    obs["prearm_healthy"] = ok is not None
    obs["prearm_s"] = None if ok is None else round(s.t, 1)
    ess = s.of_type("EXTENDED_SYS_STATE")
    obs["ground_landed_state"] = sorted({m.landed_state for _, m in ess[-3:]})
    obs["boot_mode"] = mode_name(s.custom_mode)
    gpi = [m for _, m in s.of_type("GLOBAL_POSITION_INT", s.t - 1.0)]
    obs["ground_rel_alt_m"] = statistics.fmean(m.relative_alt / 1000 for m in gpi) if gpi else None
    local = [m for _, m in s.of_type("LOCAL_POSITION_NED", s.t - 1.0)]
    obs["ground_local_z_m"] = round(statistics.fmean(m.z for m in local), 3) if local else None
    homes = s.of_type("HOME_POSITION")
    obs["home_seen"] = bool(homes)
    # HOME_POSITION's x/y/z: home in the local frame, whose origin is the EKF's, not home
    h = homes[-1][1] if homes else None
    obs["home_local_m"] = None if h is None else [round(v, 2) for v in (h.x, h.y, h.z)]


def _stream(s: Session, vn: float, ve: float, vd: float, sim_s: float) -> None:
    """Velocity setpoints at 20 Hz of vehicle time for ``sim_s``."""
    end = s.t + sim_s
    while s.t < end:
        s.velocity(vn, ve, vd)
        s.pump(0.05)


def _set_mode(s: Session, main: int, sub: int = 0) -> int | None:
    return s.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, main, sub)


def _offboard_entry(s: Session, obs: Observation) -> None:
    """OFFBOARD without a setpoint stream is refused; with one it is taken; then arming."""
    t0 = s.t
    obs["offboard_without_stream"] = _set_mode(s, OFFBOARD)
    s.pump(0.5)
    obs["mode_after_refusal"] = mode_name(s.custom_mode)
    obs["offboard_refusal_text"] = any("ffboard" in text for t, text in s.texts if t >= t0)
    # does the request stand once a stream starts (PX4 keeps the user's intention)?
    _stream(s, 0.0, 0.0, 0.0, 2.5)
    obs["mode_once_streaming"] = mode_name(s.custom_mode)
    obs["offboard_with_stream"] = _set_mode(s, OFFBOARD)
    _stream(s, 0.0, 0.0, 0.0, 0.5)
    obs["mode_in_offboard"] = mode_name(s.custom_mode)
    s.velocity(0.0, 0.0, 0.0)
    obs["ack_arm"] = s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _stream(s, 0.0, 0.0, 0.0, 1.0)
    obs["armed_after_arm"] = s.armed


def _climb_and_track(s: Session, obs: Observation) -> None:
    """Climb at 1 m/s to CLIMB_M, hold, then 2 m/s east for 5 s."""
    t0 = s.t
    end = s.t + 20.0
    reached = None
    while s.t < end:
        s.velocity(0.0, 0.0, -1.0)
        m = s.pump(0.05, lambda m: m.get_type() == "GLOBAL_POSITION_INT")
        if m is not None and m.relative_alt > CLIMB_M * 1000:
            reached = s.t - t0
            break
    obs["climb_s"] = reached
    _stream(s, 0.0, 0.0, 0.0, 3.0)
    ess = [m.landed_state for _, m in s.of_type("EXTENDED_SYS_STATE", t0)]
    obs["air_landed_states"] = sorted(set(ess))
    t1 = s.t
    _stream(s, 0.0, EAST_MPS, 0.0, 5.0)
    local = [(t - t1, m) for t, m in s.of_type("LOCAL_POSITION_NED", t1)]
    obs["track_vy_1s"] = _mean_vy(local, 0.5, 1.5)
    obs["track_vy_3s"] = _mean_vy(local, 2.5, 3.5)
    obs["track_vy_end"] = _mean_vy(local, 4.0, 5.0)


def _mean_vy(samples: list[tuple[float, Any]], a: float, b: float) -> float | None:
    vy = [m.vy for dt, m in samples if a <= dt <= b]
    return round(statistics.fmean(vy), 3) if vy else None


def _offboard_loss(s: Session, obs: Observation) -> None:
    """Stop the stream in flight: how long until PX4's failsafe takes over, into what mode."""
    t0 = s.t
    hb = s.wait_for("HEARTBEAT", 10.0, lambda m: mode_name(m.custom_mode) != f"{OFFBOARD}.0")
    obs["loss_mode_change_s"] = None if hb is None else round(s.t - t0, 2)
    obs["mode_after_loss"] = None if hb is None else mode_name(hb.custom_mode)
    obs["loss_failsafe_text"] = any("ailsafe" in text for t, text in s.texts if t >= t0)
    s.pump(4.0)
    local = [m for _, m in s.of_type("LOCAL_POSITION_NED", s.t - 1.0)]
    obs["loss_hspeed_after_4s"] = (
        round(statistics.fmean(math.hypot(m.vx, m.vy) for m in local), 2) if local else None
    )
    obs["armed_after_loss"] = s.armed


def _land(s: Session, obs: Observation) -> None:
    t0 = s.t
    obs["ack_land"] = s.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan)
    # the mode shows in the next 1 Hz HEARTBEAT
    hb = s.wait_for("HEARTBEAT", 2.5, lambda m: mode_name(m.custom_mode) == "4.6")
    obs["mode_landing"] = mode_name(s.custom_mode if hb is None else hb.custom_mode)
    down = s.wait_for("GLOBAL_POSITION_INT", 40.0, lambda m: m.relative_alt < 300)
    obs["land_touch_s"] = None if down is None else s.t - t0
    hb = s.wait_for("HEARTBEAT", 40.0, lambda m: not m.base_mode & 128)
    obs["land_disarm_s"] = None if hb is None else s.t - t0
    obs["disarmed_by_landing_text"] = any("by land" in text.lower() for t, text in s.texts)
    s.pump(2.0)
    # EXTENDED_SYS_STATE comes at 1 Hz: a window of exactly 1 s held none when a packet came a
    # hair late (CI, 12-22); 1.5 s of the 2 s after disarming always holds one
    ess = [m.landed_state for _, m in s.of_type("EXTENDED_SYS_STATE", s.t - 1.5)]
    obs["landed_states"] = sorted(set(ess))


MISSION = [  # (command, frame, north m, east m, alt m) from home, relative altitude
    (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0.0, 0.0, 5.0),
    (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 15.0, 0.0, 5.0),
    (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 15.0, 12.0, 7.0),
    (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0.0, 12.0, 0.0),
]


def _home(s: Session) -> tuple[float, float]:
    homes = s.of_type("HOME_POSITION")
    assert homes, "no HOME_POSITION from the vehicle"
    h = homes[-1][1]
    return h.latitude * 1e-7, h.longitude * 1e-7


def _latlon(home: tuple[float, float], north: float, east: float) -> tuple[int, int]:
    lat = home[0] + north / M_PER_DEG_LAT
    lon = home[1] + east / (M_PER_DEG_LAT * math.cos(math.radians(home[0])))
    return round(lat * 1e7), round(lon * 1e7)


def _mission(s: Session, obs: Observation) -> None:
    """Upload with MISSION_ITEM_INT, download and compare (PX4 keeps no home at seq 0)."""
    home = _home(s)
    mt = mavlink.MAV_MISSION_TYPE_MISSION

    def send_item(seq: int) -> None:
        cmd, frame, north, east, alt = MISSION[seq]
        lat, lon = _latlon(home, north, east)
        s.conn.mav.mission_item_int_send(
            s.sysid, 1, seq, frame, cmd, int(seq == 0), 1, 0, 0, 0, math.nan, lat, lon, alt, mt
        )

    requests, ack = upload_mission(s, len(MISSION), send_item)
    obs["mission_request_types"] = sorted(set(requests))
    obs["mission_requests"] = requests
    obs["mission_ack"] = None if ack is None else ack.type
    count, items = download_mission(s)
    obs["mission_count"] = count
    got = [(m.command, m.frame, m.x, m.y, round(m.z, 2), m.autocontinue) for m in items]
    sent = [(c, f, *_latlon(home, n, e), a, 1) for c, f, n, e, a in MISSION]
    obs["mission_read_back_equal"] = got == sent
    obs["mission_download"] = got


async def _mavsdk_mission(
    url: str, sysid: int, home: tuple[float, float], timeout_s: float
) -> dict[str, Any]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.mission_raw import MissionItem

    out: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        assert system is not None, f"MAVSDK found no autopilot at {url}"
        assert (found := await system.get_system_id()) == sysid, found
        mission = MissionRawAsync(system)
        action = ActionAsync(system)
        items = []
        for seq, (cmd, frame, north, east, alt) in enumerate(MISSION):
            lat, lon = _latlon(home, north, east)
            items.append(
                MissionItem(seq, frame, cmd, int(seq == 0), 1, 0.0, 0.0, 0.0, math.nan,
                            lat, lon, alt, 0)
            )  # fmt: skip
        await mission.upload_mission(items)
        out["downloaded_equal"] = [_raw(i) for i in await mission.download_mission()] == [
            _raw(i) for i in items
        ]
        progress: list[tuple[int, int]] = []

        async def watch() -> None:
            async for p in mission.subscribe_mission_progress():
                progress.append((p.current, p.total))

        watcher = asyncio.create_task(watch())
        out["arm_errors"] = []
        for _ in range(30):  # a GCS retries while the estimator aligns (~36 s after boot)
            try:
                await action.arm()
                break
            except Exception as exc:
                out["arm_errors"].append(str(exc))
                await asyncio.sleep(2.0)
        t0 = time.monotonic()
        try:
            await mission.start_mission()
        except Exception as exc:
            out["start_error"] = str(exc)
        finished = False
        while time.monotonic() < t0 + timeout_s and not finished:
            finished = bool(await mission.is_mission_finished())
            await asyncio.sleep(0.5)
        out["mission_finished"] = finished
        out["mission_wall_s"] = round(time.monotonic() - t0, 1)
        watcher.cancel()
        out["progress_reached_all"] = (len(MISSION), len(MISSION)) in progress
    return out


def _raw(item: Any) -> tuple:
    return (item.seq, item.frame, item.command, item.current, item.autocontinue, item.x,
            item.y, round(item.z, 2), item.mission_type)  # fmt: skip


def run_mavsdk_mission(
    url: str, sysid: int, home: tuple[float, float], timeout_s: float = 120.0
) -> dict[str, Any]:
    """MAVSDK uploads ``MISSION`` around ``home`` (lat, lon), reads it back, arms and flies it
    in AUTO.MISSION until MAVSDK says it is finished. Returns what it saw."""
    return asyncio.run(_mavsdk_mission(url, sysid, home, timeout_s))

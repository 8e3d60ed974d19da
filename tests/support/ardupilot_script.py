"""One script of MAVLink exchanges a GCS runs against an ArduCopter, recording what it sees.

The same ``run_script`` drives real ArduCopter SITL and the emulator's ArduPilot flavour, so
tests/system/test_conformance_ardupilot.py can compare the two observations. Everything is timed in
the vehicle's own simulated time (``time_boot_ms`` of its telemetry), so the script works at
any SITL/emulator speedup; wall time only bounds how long a wait may take.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.support.emulator_client import connect

VELOCITY_ONLY = 3527
GUIDED, LAND = 4, 9
TAKEOFF_M = 5.0
EAST_MPS = 2.0
HOME_TOLERANCE_DEG = 1e-4
GROUND_REST_S = 3.0  # on the ground with the estimate up, before the arm that counts


@dataclass
class Observation:
    """What the GCS saw: plain values, so two runs compare field by field."""

    values: dict[str, Any] = field(default_factory=dict)
    texts: list[tuple[float, str]] = field(default_factory=list)

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def __setitem__(self, key: str, value: Any) -> None:
        self.values[key] = value


class Session:
    """A pymavlink link plus the vehicle's simulated clock as seen in its telemetry."""

    def __init__(self, url: str, sysid: int, speedup: float) -> None:
        self.conn = connect(url)
        self.sysid = sysid
        self.speedup = speedup
        self.t = 0.0  # vehicle time, s since its boot (latest time_boot_ms seen)
        self.armed = False
        self.custom_mode = -1
        self.texts: list[tuple[float, str]] = []
        self.log: list[tuple[float, Any]] = []  # (vehicle time, message) since last clear
        self.types_seen: dict[str, int] = {}

    def close(self) -> None:
        self.conn.close()

    def _take(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.sysid:
            return
        name = msg.get_type()
        if name == "BAD_DATA":
            return
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            self.t = max(self.t, tb / 1000.0)
        if name == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.custom_mode = msg.custom_mode
        if name == "STATUSTEXT":
            self.texts.append((self.t, msg.text))
        self.types_seen[name] = self.types_seen.get(name, 0) + 1
        self.log.append((self.t, msg))

    def pump(self, sim_s: float, until: Any = None) -> Any:
        """Read for ``sim_s`` of vehicle time or until ``until(msg)`` holds (returns that msg)."""
        end_t = self.t + sim_s
        wall_end = time.monotonic() + sim_s / self.speedup * 3.0 + 5.0
        while self.t < end_t and time.monotonic() < wall_end:
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            self._take(msg)
            if until is not None and msg.get_srcSystem() == self.sysid and until(msg):
                return msg
        return None

    def wait_for(self, msg_type: str, sim_s: float, cond: Any = None) -> Any:
        def match(m: Any) -> bool:
            return m.get_type() == msg_type and (cond is None or cond(m))

        return self.pump(sim_s, match)

    def command(self, cmd: int, *params: float, sim_s: float = 1.0, tries: int = 4) -> int | None:
        """COMMAND_LONG to component 1 with retries: the ACK result or None."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for k in range(tries):
            self.conn.mav.command_long_send(self.sysid, 1, cmd, k, *p)
            ack = self.wait_for("COMMAND_ACK", sim_s, lambda m: m.command == cmd)
            if ack is not None:
                return int(ack.result)
        return None

    def interval(self, msg_id: int, hz: float) -> int | None:
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def param(self, name: str, sim_s: float = 1.0) -> Any:
        for _ in range(3):
            self.conn.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
            p = self.wait_for("PARAM_VALUE", sim_s, lambda m: m.param_id == name)
            if p is not None:
                return p
        return None

    def velocity(self, vn: float, ve: float, vd: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
            0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def of_type(self, name: str, since: float = -1.0) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.log if m.get_type() == name and t >= since]


def _rate(sess: Session, name: str, t0: float, t1: float) -> float:
    """Messages per vehicle-second of ``name`` between t0 and t1."""
    n = sum(1 for t, m in sess.log if m.get_type() == name and t0 < t <= t1)
    return n / max(t1 - t0, 1e-9)


def _speed_stats(samples: list[Any]) -> dict[str, float]:
    """Horizontal speed (LOCAL_POSITION_NED vx, vy) and position spread of a hover."""
    hs = [math.hypot(m.vx, m.vy) for m in samples]
    xs = [m.x for m in samples]
    ys = [m.y for m in samples]
    zs = [m.z for m in samples]
    return {
        "n": float(len(samples)),
        "hspeed_mean": statistics.fmean(hs),
        "hspeed_min": min(hs),
        "hspeed_max": max(hs),
        "vz_abs_mean": statistics.fmean(abs(m.vz) for m in samples),
        "xy_range": max(max(xs) - min(xs), max(ys) - min(ys)),
        "z_range": max(zs) - min(zs),
    }


def run_script(
    url: str, sysid: int, speedup: float, home: tuple[float, float, float]
) -> Observation:
    """Run the whole script of exchanges against the ArduCopter at ``url``; observe."""
    obs = Observation()
    s = Session(url, sysid, speedup)
    try:
        _boot_and_streams(s, obs, home)
        _params(s, obs)
        _arm_while_booting(s, obs, home)
        _takeoff_hover_velocity(s, obs)
        _land(s, obs)
        _mission(s, obs, home)
        _whole_run(s, obs)
    finally:
        obs.texts = list(s.texts)
        obs["types_seen"] = sorted(s.types_seen)
        s.close()
    return obs


def _boot_and_streams(s: Session, obs: Observation, home: tuple[float, float, float]) -> None:
    hb = None
    wall_end = time.monotonic() + 30.0
    while hb is None and time.monotonic() < wall_end:
        msg = s.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None and msg.get_srcSystem() == s.sysid and msg.get_srcComponent() == 1:
            hb = msg
    assert hb is not None, "no HEARTBEAT from the vehicle"
    obs["hb_type"] = hb.type
    obs["hb_autopilot"] = hb.autopilot
    obs["hb_custom_mode"] = hb.custom_mode
    obs["hb_system_status"] = hb.system_status
    # ask for the position right away (so the pre-fix zeros are seen), nothing else yet
    obs["ack_interval_gpi"] = s.interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0)
    gpi = s.wait_for("GLOBAL_POSITION_INT", 3.0)
    obs["gpi_first_t"] = s.t if gpi is not None else None
    obs["gpi_first_zero"] = gpi is not None and gpi.lat == 0 and gpi.lon == 0 and gpi.alt == 0
    # a few seconds of listening: nothing but HEARTBEAT, what we asked for, and texts
    t0 = s.t
    s.pump(3.0)
    unasked = {m.get_type() for t, m in s.log if t >= t0} - {
        "HEARTBEAT",
        "GLOBAL_POSITION_INT",
        "STATUSTEXT",
        "COMMAND_ACK",
        "TIMESYNC",
        "PARAM_VALUE",
    }
    obs["unasked_types"] = sorted(unasked)
    obs["gpi_rate_hz"] = _rate(s, "GLOBAL_POSITION_INT", t0, s.t)
    obs["hb_rate_hz"] = _rate(s, "HEARTBEAT", t0, s.t)
    # now everything else the script reads: modern intervals and one legacy group
    obs["ack_interval_local"] = s.interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0)
    obs["ack_interval_ext_sys_state"] = s.interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0)
    obs["ack_interval_home"] = s.interval(mavlink.MAVLINK_MSG_ID_HOME_POSITION, 1.0)
    obs["ack_interval_sys_status"] = s.interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0)
    s.conn.mav.request_data_stream_send(s.sysid, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1)
    t1 = s.t
    s.pump(4.0)
    obs["attitude_rate_hz"] = _rate(s, "ATTITUDE", t1 + 1.0, s.t)
    obs["local_rate_hz"] = _rate(s, "LOCAL_POSITION_NED", t1 + 1.0, s.t)
    obs["gpi_rate2_hz"] = _rate(s, "GLOBAL_POSITION_INT", t1 + 1.0, s.t)


def _whole_run(s: Session, obs: Observation) -> None:
    """Facts over the whole log: when the position came, what came before it."""
    gpis = s.of_type("GLOBAL_POSITION_INT")
    zeros = [t for t, m in gpis if m.lat == 0 and m.lon == 0]
    fixed = [(t, m) for t, m in gpis if m.lat != 0]
    obs["gpi_zero_all_fields"] = all(
        m.alt == 0 and m.relative_alt == 0 for t, m in gpis if m.lat == 0 and m.lon == 0
    )
    obs["gpi_zero_until_t"] = max(zeros) if zeros else None
    obs["gpi_fix_t"] = fixed[0][0] if fixed else None
    locals_ = s.of_type("LOCAL_POSITION_NED")
    obs["local_first_t"] = locals_[0][0] if locals_ else None


def _params(s: Session, obs: Observation) -> None:
    p = s.param("MAV1_EXTRA1")
    obs["mav1_extra1"] = None if p is None else p.param_value
    p = s.param("MAV_SYSID")
    obs["mav_sysid"] = None if p is None else p.param_value
    p = s.param("GUID_TIMEOUT")
    obs["guid_timeout"] = None if p is None else p.param_value
    p = s.param("SYSID_THISMAV")
    obs["old_sysid_name_answered"] = p is not None
    p = s.param("WPNAV_SPEED")
    obs["wpnav_speed"] = None if p is None else p.param_value
    s.conn.mav.param_set_send(s.sysid, 1, b"WPNAV_SPEED", 800.0, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = s.wait_for("PARAM_VALUE", 1.0, lambda m: m.param_id == "WPNAV_SPEED")
    obs["param_set_echo"] = None if echo is None else echo.param_value
    p = s.param("WPNAV_SPEED")
    obs["param_set_readback"] = None if p is None else p.param_value
    s.conn.mav.param_set_send(s.sysid, 1, b"WPNAV_SPEED", 1000.0, mavlink.MAV_PARAM_TYPE_REAL32)
    s.wait_for("PARAM_VALUE", 1.0, lambda m: m.param_id == "WPNAV_SPEED")


def _gps_in_use_t(s: Session) -> float | None:
    """Vehicle time of the EKF's first 'is using GPS' report, or None before it."""
    return next((t for t, text in s.texts if text.endswith("is using GPS")), None)


def _arm_while_booting(s: Session, obs: Observation, home: tuple[float, float, float]) -> None:
    """GUIDED, then arm, retrying every 2 s of vehicle time as a patient GCS would.

    Once the EKF reports that it uses GPS, the script rests ``GROUND_REST_S`` on the ground
    before its next attempt, so the ground facts below always see a settled estimate (without
    this, an attempt falling just after GPS fusion began saw only the zero velocity and the
    stale pre-arm bit of the seconds before it). Should an arm slip through before the rest, it
    disarms, rests and arms again.
    """
    mode_results: list[tuple[float, int | None]] = []
    arm_results: list[tuple[float, int | None]] = []
    deadline = s.t + 70.0
    mode_ok = False
    while s.t < deadline:
        if not mode_ok:
            r = s.command(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED)
            mode_results.append((s.t, r))
            mode_ok = r == mavlink.MAV_RESULT_ACCEPTED
        if mode_ok:
            gps_t = _gps_in_use_t(s)
            if gps_t is not None and s.t < gps_t + GROUND_REST_S:
                s.pump(gps_t + GROUND_REST_S - s.t)
            r = s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            arm_results.append((s.t, r))
            if r == mavlink.MAV_RESULT_ACCEPTED:
                gps_t = _gps_in_use_t(s)
                if gps_t is None or s.t >= gps_t + GROUND_REST_S:
                    break
                s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                continue
        s.pump(2.0)
    gps_t = _gps_in_use_t(s)
    obs["ground_rest_s"] = None if gps_t is None else s.t - gps_t
    obs["mode_results"] = sorted({r for _, r in mode_results}, key=str)
    obs["mode_ok_t"] = next((t for t, r in mode_results if r == 0), None)
    obs["arm_results"] = sorted({r for _, r in arm_results}, key=str)
    obs["arm_ok_t"] = next((t for t, r in arm_results if r == 0), None)
    obs["arm_refusals"] = sum(1 for _, r in arm_results if r != 0)
    homes = s.of_type("HOME_POSITION")
    obs["home_first_t"] = homes[0][0] if homes else None
    fixes = [t for t, m in s.of_type("GLOBAL_POSITION_INT") if m.lat != 0]
    obs["home_before_fix"] = bool(homes) and (not fixes or homes[0][0] < fixes[0])
    obs["home_alt_m"] = homes[0][1].altitude / 1000 if homes else None
    if homes:
        h = homes[0][1]
        obs["home_near_setup"] = (
            abs(h.latitude * 1e-7 - home[0]) < HOME_TOLERANCE_DEG
            and abs(h.longitude * 1e-7 - home[1]) < HOME_TOLERANCE_DEG
        )
    # resting on the ground with the estimate up (from GPS use to arming, at least
    # GROUND_REST_S): what altitude and state it reports
    t_end = s.t
    t_rest = t_end - GROUND_REST_S
    ground = [m for t, m in s.of_type("GLOBAL_POSITION_INT", t_rest) if m.lat != 0]
    local = [m for t, m in s.of_type("LOCAL_POSITION_NED", t_rest)]
    ess = [m for t, m in s.of_type("EXTENDED_SYS_STATE", t_rest)]
    obs["ground_rel_alt_m"] = (
        statistics.fmean(m.relative_alt / 1000 for m in ground) if ground else None
    )
    obs["ground_alt_amsl_m"] = statistics.fmean(m.alt / 1000 for m in ground) if ground else None
    obs["ground_local_z_m"] = statistics.fmean(m.z for m in local) if local else None
    obs["ground_local_hspeed"] = (
        statistics.fmean(math.hypot(m.vx, m.vy) for m in local) if local else None
    )
    obs["ground_landed_state"] = sorted({m.landed_state for m in ess})
    sys_status = s.of_type("SYS_STATUS")
    if sys_status:
        m = sys_status[-1][1]
        # the health bit follows ArduPilot's 1 Hz pre-arm checks, so it lags the estimate:
        # healthy when any report of the rest before arming says so
        late = [m for t, m in s.of_type("SYS_STATUS", t_rest)] or [m]
        obs["sys_status_prearm_bits"] = (
            bool(m.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK),
            bool(m.onboard_control_sensors_enabled & mavlink.MAV_SYS_STATUS_PREARM_CHECK),
            any(
                bool(x.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
                for x in late
            ),
        )
        first = sys_status[0][1]
        obs["sys_status_prearm_healthy_at_start"] = bool(
            first.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        )


def _takeoff_hover_velocity(s: Session, obs: Observation) -> None:
    t0 = s.t
    obs["ack_takeoff"] = s.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
    lift = s.wait_for("GLOBAL_POSITION_INT", 25.0, lambda m: m.relative_alt > 500)
    obs["takeoff_liftoff_s"] = None if lift is None else s.t - t0
    up = s.wait_for("GLOBAL_POSITION_INT", 25.0, lambda m: m.relative_alt > 0.94 * TAKEOFF_M * 1000)
    obs["takeoff_reached_s"] = None if up is None else s.t - t0
    ess = [m.landed_state for t, m in s.of_type("EXTENDED_SYS_STATE", t0)]
    obs["takeoff_landed_states"] = sorted(set(ess))
    s.pump(3.0)  # settle
    t1 = s.t
    s.pump(6.0)
    hover = [m for t, m in s.of_type("LOCAL_POSITION_NED", t1)]
    obs["hover"] = _speed_stats(hover) if len(hover) > 5 else None
    gpi = [m for t, m in s.of_type("GLOBAL_POSITION_INT", t1)]
    obs["hover_rel_alt_m"] = statistics.fmean(m.relative_alt / 1000 for m in gpi) if gpi else None
    obs["hover_gpi_hspeed_cms"] = (
        statistics.fmean(math.hypot(m.vx, m.vy) for m in gpi) if gpi else None
    )
    # velocity east 2 m/s for 5 s, setpoints every 0.1 s of vehicle time
    t2 = s.t
    while s.t < t2 + 5.0:
        s.velocity(0.0, EAST_MPS, 0.0)
        s.pump(0.1)
    t_last = s.t
    tracked = [m.vy for t, m in s.of_type("LOCAL_POSITION_NED", t2 + 3.0)]
    obs["track_vy_mean"] = statistics.fmean(tracked) if tracked else None
    # no more setpoints: when does it slow, when is it stopped
    s.pump(8.0)
    after = [(t - t_last, m) for t, m in s.of_type("LOCAL_POSITION_NED", t_last)]
    slow = next((dt for dt, m in after if math.hypot(m.vx, m.vy) < 0.9 * EAST_MPS), None)
    stop = next((dt for dt, m in after if math.hypot(m.vx, m.vy) < 0.2), None)
    obs["guid_keep_s"] = slow
    obs["guid_stop_s"] = stop
    obs["mode_after_timeout"] = s.custom_mode


def _land(s: Session, obs: Observation) -> None:
    t0 = s.t
    obs["ack_land"] = s.command(mavlink.MAV_CMD_DO_SET_MODE, 1, LAND)
    down = s.wait_for("GLOBAL_POSITION_INT", 40.0, lambda m: m.relative_alt < 300)
    obs["land_touch_s"] = None if down is None else s.t - t0
    t_touch = s.t
    hb = s.wait_for("HEARTBEAT", 40.0, lambda m: not m.base_mode & 128)
    obs["land_disarm_s"] = None if hb is None else s.t - t0
    obs["land_disarm_after_touch_s"] = None if hb is None else s.t - t_touch
    obs["mode_after_land"] = s.custom_mode
    t1 = s.t
    s.pump(4.0)
    gpi = [m for t, m in s.of_type("GLOBAL_POSITION_INT", t1 + 1.0)]
    obs["landed_rel_alt_m"] = statistics.fmean(m.relative_alt / 1000 for m in gpi) if gpi else None
    local = [m for t, m in s.of_type("LOCAL_POSITION_NED", t1 + 1.0)]
    obs["landed_local_hspeed"] = (
        statistics.fmean(math.hypot(m.vx, m.vy) for m in local) if local else None
    )
    ess = [m.landed_state for t, m in s.of_type("EXTENDED_SYS_STATE", t1 + 1.0)]
    obs["landed_states"] = sorted(set(ess))


MISSION = [  # (command, frame, lat offset deg, lon offset deg, alt m) after home
    (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0.0, 0.0, 10.0),
    (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2e-4, 0.0, 10.0),
    (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2e-4, 3e-4, 12.0),
    (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 0, 0),
]


def upload_mission(
    s: Session, count: int, send_item: Any, sim_s: float = 15.0
) -> tuple[list[str], Any]:
    """MISSION_COUNT, then ``send_item(seq)`` for each item the vehicle asks for, until its
    MISSION_ACK: returns the request types seen, in order, and the ACK (None if none came)."""
    mt = mavlink.MAV_MISSION_TYPE_MISSION
    s.conn.mav.mission_count_send(s.sysid, 1, count, mt)
    kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
    requests: list[str] = []
    end = s.t + sim_s
    while s.t < end:
        msg = s.pump(2.0, lambda m: m.get_type() in kinds)
        if msg is None:
            return requests, None
        if msg.get_type() == "MISSION_ACK":
            return requests, msg
        requests.append(msg.get_type())
        send_item(msg.seq)
    return requests, None


def download_mission(s: Session) -> tuple[int | None, list[Any]]:
    """MISSION_REQUEST_LIST, then each item with MISSION_REQUEST_INT (three tries), then the
    ACK: the count the vehicle gave (None if it gave none) and the MISSION_ITEM_INTs read."""
    mt = mavlink.MAV_MISSION_TYPE_MISSION
    s.conn.mav.mission_request_list_send(s.sysid, 1, mt)
    count = s.wait_for("MISSION_COUNT", 2.0)
    if count is None:
        return None, []
    items = []
    for seq in range(count.count):
        item = None
        for _ in range(3):
            s.conn.mav.mission_request_int_send(s.sysid, 1, seq, mt)
            item = s.wait_for("MISSION_ITEM_INT", 1.0, lambda m, q=seq: m.seq == q)
            if item is not None:
                break
        if item is None:
            break
        items.append(item)
    s.conn.mav.mission_ack_send(s.sysid, 1, mavlink.MAV_MISSION_ACCEPTED, mt)
    return int(count.count), items


def _mission(s: Session, obs: Observation, home: tuple[float, float, float]) -> None:
    """Upload home + 4 items with MISSION_ITEM_INT, then download and compare."""
    lat0, lon0 = home[0], home[1]
    items = [(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_INT, 0.0, 0.0, 0.0)]
    items += MISSION
    mt = mavlink.MAV_MISSION_TYPE_MISSION

    def send_item(seq: int) -> None:
        cmd, frame, dlat, dlon, alt = items[seq]
        lat = round((lat0 + dlat) * 1e7) if cmd != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH else 0
        lon = round((lon0 + dlon) * 1e7) if cmd != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH else 0
        s.conn.mav.mission_item_int_send(
            s.sysid, 1, seq, frame, cmd, 0, 1, 0, 0, 0, 0, lat, lon, alt, mt
        )

    requests, ack = upload_mission(s, len(items), send_item)
    obs["mission_request_types"] = sorted(set(requests))
    obs["mission_requests"] = len(requests)
    obs["mission_ack"] = None if ack is None else ack.type
    count, items_back = download_mission(s)
    obs["mission_count"] = count
    got = [(m.command, m.frame, m.x * 1e-7 - lat0, m.y * 1e-7 - lon0, m.z) for m in items_back]
    obs["mission_download"] = [
        (c, f, round(dlat, 5) if c != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH else 0.0,
         round(dlon, 5) if c != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH else 0.0, round(z, 1))
        for c, f, dlat, dlon, z in got[1:]
    ]  # fmt: skip
    obs["mission_item0_frame"] = got[0][1] if got else None
    obs["mission_item0_is_home"] = bool(got) and abs(got[0][2]) < 1e-5 and abs(got[0][3]) < 1e-5

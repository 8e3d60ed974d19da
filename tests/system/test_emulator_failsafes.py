"""PX4 flight modes that take the vehicle home or down: RTL, low-battery failsafe, arming checks."""

from __future__ import annotations

import math

import pytest

from sim_vehicle_stub import SimClock, VehicleSetup
from tests.support.emulator_client import (
    HOME,
    command,
    mavlink,
    px4_on_udp,
    recv,
    send_velocity_ned,
    set_px4_int_param,
    sim_sleep,
    wait_until,
)

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.mark.timeout(60)
def test_rtl_climbs_returns_home_lands_and_disarms() -> None:
    clock = SimClock(4.0)
    with px4_on_udp(clock=clock) as (emu, conn):
        conn.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 6.0, mavlink.MAV_PARAM_TYPE_REAL32)
        assert wait_until(lambda: emu.autopilot(1).params["RTL_RETURN_ALT"] == 6.0, 3.0)
        assert command(conn, 1, ARM, 1)[0] == 0
        for _ in range(5):
            send_velocity_ned(conn, 1, 0.0, 0.0, -1.0)
            sim_sleep(clock, 0.1)
        assert command(conn, 1, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)[0] == 0  # OFFBOARD
        for _ in range(30):  # up 1 m/s and east 3 m/s for 3 s
            send_velocity_ned(conn, 1, 0.0, 3.0, -1.0)
            sim_sleep(clock, 0.1)
        away = emu.state(1).position_from_home_ned
        assert away[1] > 6.0 and away[2] < -2.0

        # DO_REPOSITION (COMMAND_INT, as MAVSDK's goto_location sends it): hold mode, fly there
        lat = int((HOME[0] + 10.0 / 111_195.0) * 1e7)
        conn.mav.command_int_send(
            1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
            -1, 0, 0, math.nan, lat, int(HOME[1] * 1e7), HOME[2] + 4.0,
        )  # fmt: skip
        ack = recv(conn, "COMMAND_ACK", 3.0, sysid=1, cond=lambda m: m.command == 192)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert emu.state(1).mode == "AUTO.LOITER"

        def at_reposition() -> bool:
            n, e, d = emu.state(1).position_from_home_ned
            return abs(n - 10.0) < 0.3 and abs(e) < 0.3 and abs(d + 4.0) < 0.3

        assert wait_until(at_reposition, 15.0)

        assert command(conn, 1, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == 0
        assert emu.state(1).mode == "AUTO.RTL"
        assert wait_until(lambda: emu.state(1).position_from_home_ned[2] < -5.5, 10.0)
        assert wait_until(lambda: not emu.state(1).armed, 30.0)
        final = emu.state(1).position_from_home_ned
        assert math.hypot(final[0], final[1]) < 0.6 and abs(final[2]) < 0.05
        conn.close()


@pytest.mark.timeout(60)
def test_low_battery_failsafe_lands_at_critical_threshold() -> None:
    clock = SimClock(4.0)
    vehicles = [VehicleSetup(1, *HOME, battery_pct=7.6), VehicleSetup(2, *HOME, battery_pct=5.0)]
    with px4_on_udp(vehicles, transport="shared-udp", clock=clock) as (emu, conn):
        # below BAT_CRIT_THR (7 %) arming is refused, with the reason
        result, _ = command(conn, 2, ARM, 1)
        assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert not emu.state(2).armed

        set_px4_int_param(conn, 1, b"COM_LOW_BAT_ACT", 2)  # land at the critical level
        assert wait_until(lambda: emu.autopilot(1).params["COM_LOW_BAT_ACT"] == 2, 3.0)
        assert command(conn, 1, ARM, 1)[0] == 0
        takeoff = command(conn, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, HOME[2] + 5.0)
        assert takeoff[0] == 0
        texts: list[str] = []

        def failsafe_seen() -> bool:
            # keep reading while waiting, or the socket buffer drops what the vehicle said
            while (m := conn.recv_match(type="STATUSTEXT", blocking=False)) is not None:
                texts.append(m.text)
            return emu.state(1).failsafe == "battery"

        assert wait_until(failsafe_seen, 30.0)
        st = emu.state(1)
        assert st.mode == "AUTO.LAND" and st.battery_pct < 7.0 and not st.landed
        text = recv(conn, "STATUSTEXT", 3.0, sysid=1, cond=lambda m: "Critical battery" in m.text)
        assert text is not None or any("Critical battery" in t for t in texts)
        assert wait_until(lambda: not emu.state(1).armed, 30.0)
        assert emu.state(1).landed
        conn.close()

"""pymavlink flies the emulated ArduCopter over TCP the way it flies a real ArduCopter 4.7 SITL."""

from __future__ import annotations

import math

import pytest

from sim_vehicle_stub import Emulator, SimClock, VehicleSetup
from tests.support.emulator_client import (
    command,
    command_until,
    connect,
    mavlink,
    recv,
    send_velocity_ned,
    sim_sleep,
    speed,
    wait_until,
)
from tests.support.netutil import free_tcp_port

HOME = (47.397742, 8.545594, 488.0)
SPEEDUP = 3.0
BOOT_S = 6.0


@pytest.mark.timeout(90)
def test_guided_takeoff_velocity_and_guid_timeout_stop() -> None:
    port = free_tcp_port()
    clock = SimClock(SPEEDUP)
    emu = Emulator(
        [VehicleSetup(7, *HOME)],
        flavour="ardupilot",
        base_port=port,
        clock=clock,
        boot_time_s=BOOT_S,
    )
    with emu.run_in_thread():
        conn = connect(f"tcp:127.0.0.1:{port}")
        hb = recv(conn, "HEARTBEAT", 5.0, sysid=7)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.custom_mode == 0  # STABILIZE

        # fresh parameter store: nothing but HEARTBEAT until the GCS asks for streams
        assert recv(conn, ["GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS"], 1.0) is None

        # arming right after boot is refused with the reasons a GCS shows
        result, _ = command(conn, 7, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert result == mavlink.MAV_RESULT_FAILED
        text = recv(conn, "STATUSTEXT", 2.0, sysid=7)
        # ArduCopter 4.7 SITL answers an arm command with "Arm: <failing check>"
        assert text is not None and text.text in (
            "Arm: AHRS: waiting for home",
            "Arm: Need Position Estimate",
        )
        assert not emu.state(7).armed

        # the 4.7 parameter names, with their values
        conn.mav.param_request_read_send(7, 1, b"MAV_SYSID", -1)
        p = recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "MAV_SYSID")
        assert p is not None and p.param_value == 7
        conn.mav.param_request_read_send(7, 1, b"GUID_TIMEOUT", -1)
        p = recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUID_TIMEOUT")
        assert p is not None and p.param_value == pytest.approx(3.0)

        # ask for position at 10 Hz, the modern way, and for attitude with the legacy groups
        interval_us = 100_000
        assert command(
            conn, 7, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, interval_us,
        )[0] == mavlink.MAV_RESULT_ACCEPTED  # fmt: skip
        conn.mav.request_data_stream_send(7, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1)
        assert recv(conn, "GLOBAL_POSITION_INT", 2.0, sysid=7) is not None
        assert recv(conn, "ATTITUDE", 2.0, sysid=7) is not None
        conn.mav.param_request_read_send(7, 1, b"MAV1_EXTRA1", -1)
        p = recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "MAV1_EXTRA1")
        assert p is not None and p.param_value == 4  # the requested rate is remembered

        # GUIDED, then arm (retrying while the EKF waits for GPS), then take off to 5 m
        assert command_until(conn, 7, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
        assert command_until(conn, 7, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert emu.state(7).armed and emu.state(7).mode == "GUIDED"
        result, _ = command(conn, 7, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        assert wait_until(lambda: emu.state(7).position_from_home_ned[2] < -4.6, 15.0)
        # telemetry (10 Hz asked) shows the climb too
        gpi = recv(conn, "GLOBAL_POSITION_INT", 3.0, sysid=7, cond=lambda m: m.relative_alt > 4000)
        assert gpi is not None

        # velocity setpoints east at 2 m/s, tracked
        start_east = emu.state(7).position_enu[0]
        for _ in range(int(3.0 * 5)):  # 3 simulated seconds of setpoints at 5 Hz sim
            send_velocity_ned(conn, 7, 0.0, 2.0, 0.0)
            sim_sleep(clock, 0.2)
        st = emu.state(7)
        assert st.velocity_enu[0] == pytest.approx(2.0, abs=0.15)
        assert st.position_enu[0] - start_east > 4.0
        last_setpoint = clock.now()

        # no more setpoints: the copter keeps its velocity ~GUID_TIMEOUT, then brakes and holds
        sim_sleep(clock, 2.0)
        assert emu.state(7).velocity_enu[0] == pytest.approx(2.0, abs=0.15)
        assert wait_until(lambda: speed(emu.state(7).velocity_enu) < 0.1, 10.0, period=0.01)
        stopped_after = clock.now() - last_setpoint
        assert 3.0 + 0.8 <= stopped_after <= 3.0 + 2.5  # GUID_TIMEOUT, then a ~1.5 s brake
        held = emu.state(7).position_enu
        sim_sleep(clock, 1.0)
        assert math.dist(held, emu.state(7).position_enu) < 0.2
        assert emu.state(7).mode == "GUIDED"

        # LAND lands and disarms by itself
        assert command(conn, 7, mavlink.MAV_CMD_DO_SET_MODE, 1, 9)[0] == 0
        assert wait_until(lambda: not emu.state(7).armed, 25.0)
        assert emu.state(7).landed and emu.state(7).position_from_home_ned[2] == pytest.approx(
            0.0, abs=0.05
        )
        conn.close()


@pytest.mark.timeout(30)
def test_tcp_port_serves_one_client_and_ack_codes() -> None:
    port = free_tcp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], flavour="ardupilot", base_port=port, boot_time_s=0.0)
    with emu.run_in_thread():
        first = connect(f"tcp:127.0.0.1:{port}")
        assert recv(first, "HEARTBEAT", 5.0, sysid=1) is not None
        second = connect(f"tcp:127.0.0.1:{port}")
        assert recv(second, "HEARTBEAT", 1.5) is None  # like SITL: a second client gets nothing
        second.close()
        # an unknown command is UNSUPPORTED, takeoff outside GUIDED/disarmed FAILED,
        # an unknown mode FAILED; commands to component 0 are accepted
        assert command(first, 1, 31337)[0] == mavlink.MAV_RESULT_UNSUPPORTED
        assert command(first, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)[0] == 4
        assert command(first, 1, mavlink.MAV_CMD_DO_SET_MODE, 1, 99)[0] == 4
        first.mav.command_long_send(1, 0, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
        ack = recv(first, "COMMAND_ACK", 2.0, sysid=1)
        assert ack is not None and ack.result == 0
        assert wait_until(lambda: emu.state(1).mode == "LOITER", 2.0)
        first.close()


@pytest.mark.timeout(60)
def test_global_position_target_and_gcs_failsafe_rtl() -> None:
    port = free_tcp_port()
    clock = SimClock(8.0)
    emu = Emulator(
        [VehicleSetup(2, *HOME)], flavour="ardupilot", base_port=port, clock=clock, boot_time_s=0.0
    )
    with emu.run_in_thread():
        conn = connect(f"tcp:127.0.0.1:{port}")
        assert recv(conn, "HEARTBEAT", 5.0, sysid=2) is not None

        def gcs_heartbeat() -> None:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

        gcs_heartbeat()
        conn.mav.param_set_send(2, 1, b"FS_GCS_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT32)
        conn.mav.param_set_send(2, 1, b"RTL_ALT", 800, mavlink.MAV_PARAM_TYPE_REAL32)
        assert wait_until(lambda: emu.autopilot(2).params["RTL_ALT"] == 800, 3.0)
        assert emu.autopilot(2).params["FS_GCS_ENABLE"] == 1  # ArduPilot ints travel as floats
        assert command(conn, 2, mavlink.MAV_CMD_DO_SET_MODE, 1, 4)[0] == 0
        assert command(conn, 2, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert command(conn, 2, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0)[0] == 0

        def climbed() -> bool:
            gcs_heartbeat()  # a GCS keeps its heartbeat going through the spool-up and climb
            return emu.state(2).position_from_home_ned[2] < -3.6

        assert wait_until(climbed, 15.0, period=0.2)

        # a global position target 20 m north, 6 m above home (relative-altitude frame)
        lat = int((HOME[0] + 20.0 / 111_195.0) * 1e7)
        lon = int(HOME[1] * 1e7)
        conn.mav.set_position_target_global_int_send(
            0, 2, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
            lat, lon, 6.0, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

        def arrived() -> bool:
            gcs_heartbeat()
            n, e, d = emu.state(2).position_from_home_ned
            return abs(n - 20.0) < 0.3 and abs(e) < 0.3 and abs(d + 6.0) < 0.3

        assert wait_until(arrived, 20.0, period=0.2)

        # the GCS goes quiet: after FS_GCS_TIMEOUT the copter returns home and lands
        quiet_from = clock.now()
        assert wait_until(lambda: emu.state(2).failsafe == "gcs_loss", 20.0)
        assert clock.now() - quiet_from >= 5.0
        assert emu.state(2).mode == "RTL"
        assert wait_until(lambda: not emu.state(2).armed, 40.0)
        n, e, d = emu.state(2).position_from_home_ned
        assert math.hypot(n, e) < 0.6 and abs(d) < 0.05
        conn.close()

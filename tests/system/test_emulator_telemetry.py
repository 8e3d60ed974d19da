"""Telemetry rates and their control, parameters that change behaviour, simulated timestamps."""

from __future__ import annotations

import asyncio
import itertools
import logging
import struct
import time

import pytest

from sim_vehicle_stub import Emulator, SimClock, VehicleSetup
from tests.support.emulator_client import (
    HOME,
    command,
    connect,
    mavlink,
    px4_on_udp,
    recv,
    send_velocity_ned,
    sim_sleep,
    wait_peer,
    wait_until,
)
from tests.support.netutil import free_udp_port

GPI = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


def _count(conn, msg_type: str, clock: SimClock, sim_seconds: float) -> int:
    """Messages of one type received during a simulated interval."""
    while conn.recv_match(blocking=False) is not None:
        pass
    n = 0
    start = clock.now()
    while clock.now() - start < sim_seconds:
        msg = conn.recv_match(type=msg_type, blocking=True, timeout=0.05)
        if msg is not None:
            n += 1
    return n


@pytest.mark.timeout(60)
def test_px4_default_rates_message_interval_request_message_and_sim_timestamps() -> None:
    clock = SimClock(2.0)
    with px4_on_udp(clock=clock) as (_emu, conn):
        # PX4 streams from boot: the listed set arrives without asking
        wanted = {"HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "GLOBAL_POSITION_INT",
                  "LOCAL_POSITION_NED", "ATTITUDE", "EXTENDED_SYS_STATE", "GPS_RAW_INT",
                  "HOME_POSITION", "SYSTEM_TIME"}  # fmt: skip
        seen: set[str] = set()
        assert wait_until(lambda: _drain_types(conn, seen) >= wanted, 8.0)
        hb = recv(conn, "HEARTBEAT", 3.0, sysid=1)
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.system_status == mavlink.MAV_STATE_STANDBY

        # default 5 Hz; 20 Hz asked -> about 20 Hz seen (simulated time); then switched off
        n_default = _count(conn, "GLOBAL_POSITION_INT", clock, 2.0)
        assert 7 <= n_default <= 12
        result, _ = command(conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 50_000)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        n = _count(conn, "GLOBAL_POSITION_INT", clock, 2.0)
        assert 30 <= n <= 42
        assert command(conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, -1)[0] == 0
        assert _count(conn, "GLOBAL_POSITION_INT", clock, 1.0) <= 1

        # time_boot_ms follows the simulated clock, not the wall clock
        a = recv(conn, "ATTITUDE", 2.0, sysid=1)
        sim_a = clock.now()
        sim_sleep(clock, 2.0)
        while conn.recv_match(blocking=False) is not None:
            pass
        b = recv(conn, "ATTITUDE", 2.0, sysid=1)
        sim_b = clock.now()
        assert (b.time_boot_ms - a.time_boot_ms) / 1000.0 == pytest.approx(sim_b - sim_a, abs=0.4)

        # REQUEST_MESSAGE: ACK then the message; unknown ones are refused
        result, _ = command(conn, 1, mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # fmt: skip
        assert result == mavlink.MAV_RESULT_ACCEPTED
        ver = recv(conn, "AUTOPILOT_VERSION", 2.0, sysid=1)
        assert ver is not None and ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert command(conn, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)[0] in (
            mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_DENIED,
        )  # fmt: skip
        conn.close()


def _drain_types(conn, seen: set[str]) -> set[str]:
    while (msg := conn.recv_match(blocking=False)) is not None:
        seen.add(msg.get_type())
    return seen


@pytest.mark.timeout(60)
def test_px4_params_list_encoding_and_speed_limit_changes_flight() -> None:
    clock = SimClock(3.0)
    with px4_on_udp([VehicleSetup(4, *HOME)], clock=clock) as (emu, conn):
        conn.mav.param_request_list_send(4, 1)
        values = {}
        total = None
        while (m := recv(conn, "PARAM_VALUE", 1.0, sysid=4)) is not None:
            values[m.param_id] = m
            total = m.param_count
            if len(values) == total:
                break
        assert total is not None and len(values) == total
        assert {"MAV_SYS_ID", "COM_OF_LOSS_T", "MPC_XY_VEL_MAX", "COM_OBL_RC_ACT"} <= set(values)
        sysid_param = values["MAV_SYS_ID"]
        assert sysid_param.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", sysid_param.param_value))[0] == 4  # bytewise

        # MPC_XY_VEL_MAX caps what offboard velocity setpoints can ask
        conn.mav.param_set_send(4, 1, b"MPC_XY_VEL_MAX", 2.0, mavlink.MAV_PARAM_TYPE_REAL32)
        echo = recv(
            conn, "PARAM_VALUE", 2.0, sysid=4, cond=lambda m: m.param_id == "MPC_XY_VEL_MAX"
        )
        assert echo is not None and echo.param_value == pytest.approx(2.0)
        assert command(conn, 4, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        for _ in range(5):
            send_velocity_ned(conn, 4, 0.0, 0.0, -1.0)
            sim_sleep(clock, 0.1)
        assert command(conn, 4, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)[0] == 0
        for _ in range(20):
            send_velocity_ned(conn, 4, 0.0, 0.0, -1.0)
            sim_sleep(clock, 0.1)
        for _ in range(30):
            send_velocity_ned(conn, 4, 8.0, 0.0, 0.0)
            sim_sleep(clock, 0.1)
        vn = emu.state(4).velocity_enu[1]
        assert vn == pytest.approx(2.0, abs=0.1)
        conn.close()


def _stamps_at_speedup_10() -> tuple[list[int], int]:
    """GLOBAL_POSITION_INT stamps over 10 simulated s at 25 Hz, and the emulator's count of
    wake-ups it thinned because it was overloaded."""
    clock = SimClock(10.0)
    with px4_on_udp(clock=clock) as (emu, conn):
        result, _ = command(conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 40_000)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        sim_sleep(clock, 1.0)
        while conn.recv_match(blocking=False) is not None:
            pass
        thinned0 = emu.stats.thinned_wakeups
        stamps: list[int] = []
        start = clock.now()
        while clock.now() - start < 10.0:
            msg = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.05)
            if msg is not None:
                stamps.append(msg.time_boot_ms)
        return stamps, emu.stats.thinned_wakeups - thinned0


@pytest.mark.timeout(120)
def test_asked_rate_and_spacing_hold_in_simulated_time_at_speedup_10() -> None:
    """At --speedup 10 a 25 Hz GLOBAL_POSITION_INT arrives at 25 Hz of simulated time, each
    message 40 simulated ms after the one before (not bunched to the loop's wake-ups).

    A sustained CPU overload makes the emulator thin telemetry on purpose (and say so); a
    measurement it reports thinned is taken again, up to three times."""
    for _attempt in range(3):
        stamps, thinned = _stamps_at_speedup_10()
        if thinned == 0:
            break
    assert thinned == 0, f"the machine was overloaded in all three attempts ({thinned} wake-ups)"
    assert len(stamps) > 100
    span_s = (stamps[-1] - stamps[0]) / 1000.0
    assert (len(stamps) - 1) / span_s == pytest.approx(25.0, rel=0.05)
    gaps = sorted(b - a for a, b in itertools.pairwise(stamps))
    assert gaps[len(gaps) // 2] == pytest.approx(40, abs=10)
    # nothing lost or bunched: a gap of two intervals is an emulator stall of > 6 wall ms; a
    # loaded 2-core CI machine gives a few of those, bunching to the loop would give many
    doubled = [g for g in gaps if g > 60]
    assert len(doubled) <= len(gaps) // 50, doubled


@pytest.mark.timeout(60)
def test_a_one_off_stall_of_the_emulator_loses_no_telemetry() -> None:
    """A single 200 ms stall of the emulator's loop (a GC pause, the scheduler) is caught up in
    full: every GLOBAL_POSITION_INT that fell due during it still arrives, stamped when it fell
    due; only a sustained overload thins telemetry."""
    port = free_udp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], base_port=port, boot_time_s=0.0)
    with emu.run_in_thread() as runner:
        conn = connect(f"udpin:127.0.0.1:{port}")
        try:
            assert wait_peer(conn)
            result, _ = command(conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 40_000)
            assert result == mavlink.MAV_RESULT_ACCEPTED
            time.sleep(0.5)
            while conn.recv_match(blocking=False) is not None:
                pass
            stamps: list[int] = []
            start = time.monotonic()
            stalled = False
            while time.monotonic() - start < 2.0:
                if not stalled and time.monotonic() - start > 0.8:
                    runner.call(time.sleep, 0.2)  # blocks the emulator's loop once
                    stalled = True
                msg = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.05)
                if msg is not None:
                    stamps.append(msg.time_boot_ms)
        finally:
            conn.close()
    assert len(stamps) > 40
    assert max(b - a for a, b in itertools.pairwise(stamps)) <= 60, stamps
    assert emu.stats.thinned_wakeups == 0


@pytest.mark.parametrize(("speedup", "warned"), [(10.0, False), (50.0, True)])
def test_warns_when_the_loop_floor_makes_inputs_coarser_than_50_hz(
    speedup: float, warned: bool, caplog: pytest.LogCaptureFixture
) -> None:
    """At speedup 50 the 2 ms wall floor means 100 ms of simulated time between wake-ups:
    the emulator says so at start; at speedup 10 (20 ms) it does not."""
    emu = Emulator([VehicleSetup(1, *HOME)], base_port=free_udp_port(), clock=SimClock(speedup))

    async def start_stop() -> None:
        await emu.start()
        await emu.stop()

    with caplog.at_level(logging.WARNING, logger="sim_vehicle_stub"):
        asyncio.run(start_stop())
    messages = [r.getMessage() for r in caplog.records if r.name == "sim_vehicle_stub"]
    assert any("setpoints and commands take effect only every" in m for m in messages) == warned
    assert emu.loop_sim_period_s() == pytest.approx(max(0.01, 0.002 * speedup))

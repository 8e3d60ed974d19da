"""Fault injection: lossy links, link cuts (offboard-loss failsafe), silent vehicles, garbage."""

from __future__ import annotations

import os
import socket

import pytest

from sim_vehicle_stub import Emulator, FaultConfig, SimClock, VehicleSetup
from tests.support.emulator_client import (
    HOME,
    command,
    connect,
    mavlink,
    px4_on_udp,
    recv,
    send_velocity_ned,
    set_px4_int_param,
    sim_sleep,
    wait_until,
)
from tests.support.netutil import free_tcp_port, free_udp_port

PX4_LAND = (4 << 16) | (6 << 24)
PX4_OFFBOARD = 6 << 16


@pytest.mark.timeout(60)
def test_commands_acknowledged_after_retries_under_30pct_loss() -> None:
    faults = FaultConfig(loss_in_pct=30.0, loss_out_pct=30.0, seed=3)
    with px4_on_udp(faults=faults) as (emu, conn):
        attempts_used = []
        for k in range(12):
            interval_us = 200_000 + 10_000 * k
            result, attempts = command(
                conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                mavlink.MAVLINK_MSG_ID_ATTITUDE, interval_us, timeout=0.3, attempts=15,
            )  # fmt: skip
            assert result == mavlink.MAV_RESULT_ACCEPTED, f"command {k} never acknowledged"
            attempts_used.append(attempts)
        # the last interval asked is the one in force
        assert emu.telemetry.rate_hz(0, mavlink.MAVLINK_MSG_ID_ATTITUDE) == pytest.approx(
            1e6 / (200_000 + 10_000 * 11)
        )
        c = emu.counters()
        assert c["rx_dropped_fault"] > 0 and c["tx_dropped_fault"] > 0
        assert max(attempts_used) > 1  # some commands or ACKs were lost and retried
        conn.close()


@pytest.mark.timeout(60)
def test_link_cut_triggers_offboard_loss_failsafe_with_configured_action() -> None:
    clock = SimClock(2.0)
    with px4_on_udp(clock=clock) as (emu, conn):
        # COM_OBL_RC_ACT = 4: land when the offboard stream is lost (PX4 sends ints bytewise)
        set_px4_int_param(conn, 1, b"COM_OBL_RC_ACT", 4)
        assert wait_until(lambda: emu.autopilot(1).params["COM_OBL_RC_ACT"] == 4, 3.0)

        # without a setpoint stream OFFBOARD is ACKed but not entered (PX4 1.15 SITL does so:
        # it keeps the request and enters OFFBOARD once setpoints arrive) ...
        result, _ = command(conn, 1, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        assert emu.state(1).mode == "AUTO.LOITER"
        # ... and accepted while setpoints stream (> 2 Hz)
        assert command(conn, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        for _ in range(5):
            send_velocity_ned(conn, 1, 0.0, 0.0, -1.0)
            sim_sleep(clock, 0.1)
        assert command(conn, 1, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)[0] == 0
        for _ in range(30):  # 3 s climbing at 1 m/s
            send_velocity_ned(conn, 1, 0.0, 0.0, -1.0)
            sim_sleep(clock, 0.1)
        st = emu.state(1)
        assert st.mode == "OFFBOARD" and st.position_from_home_ned[2] < -2.0

        emu.cut_link(3.0, sysid=1)  # the GCS keeps streaming; nothing gets through
        cut_at = clock.now()
        while clock.now() - cut_at < 3.0:
            send_velocity_ned(conn, 1, 0.0, 0.0, -1.0)
            sim_sleep(clock, 0.1)
        st = emu.state(1)
        assert st.failsafe == "offboard_loss" and st.mode == "AUTO.LAND"
        # after the cut the GCS sees the failsafe in telemetry and the vehicle lands
        hb = recv(conn, "HEARTBEAT", 3.0, sysid=1, cond=lambda m: m.custom_mode == PX4_LAND)
        assert hb is not None and hb.system_status == mavlink.MAV_STATE_CRITICAL
        assert wait_until(lambda: not emu.state(1).armed, 15.0)
        assert emu.state(1).landed
        assert "Failsafe activated" in emu.autopilot(1).log  # PX4 1.15 names no reason
        conn.close()


@pytest.mark.timeout(30)
def test_silent_vehicle_stops_answering_and_comes_back() -> None:
    port = free_udp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], base_port=port, boot_time_s=0.0)
    with emu.run_in_thread():
        conn = connect(f"udpin:127.0.0.1:{port}")
        assert recv(conn, "HEARTBEAT", 5.0, sysid=1) is not None
        emu.set_silent(1)
        while conn.recv_match(blocking=False) is not None:
            pass  # what was already on its way
        assert recv(conn, ["HEARTBEAT", "ATTITUDE"], 1.5) is None
        assert command(conn, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, attempts=1)[0] is None
        assert not emu.state(1).armed
        emu.set_silent(1, False)
        assert recv(conn, "HEARTBEAT", 3.0, sysid=1) is not None
        assert command(conn, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        conn.close()


@pytest.mark.timeout(40)
def test_garbage_and_truncated_packets_counted_skipped_vehicle_keeps_flying() -> None:
    clock = SimClock(2.0)
    with px4_on_udp(clock=clock) as (emu, conn):
        assert command(conn, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        takeoff = command(conn, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, HOME[2] + 4.0)
        assert takeoff[0] == 0
        assert wait_until(lambda: emu.state(1).position_from_home_ned[2] < -3.5, 10.0)

        vehicle_addr = emu.addresses()[1]
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        valid = conn.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                             mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                             0, 0, 0, 0, 0, 0).pack(conn.mav)  # fmt: skip
        bad_crc = bytearray(valid)
        bad_crc[-1] ^= 0xFF
        header_only = b"\xfd\x09\x00\x00\x00\xff\xbe\xff\xff\xff" + b"\x01" * 5
        junk = [bytes(range(40)), b"\x00" * 64, os.urandom(40), bytes(valid[: len(valid) // 2]),
                bytes(bad_crc), header_only]  # fmt: skip
        for packet in junk * 4:
            raw.sendto(packet, vehicle_addr)
        raw.close()

        link = emu.link(1)
        assert wait_until(lambda: link.counters.rx_malformed >= 8, 3.0)
        # the vehicle is unharmed: holding altitude, armed, and still answering commands
        sim_sleep(clock, 1.0)
        st = emu.state(1)
        assert st.armed and st.position_from_home_ned[2] == pytest.approx(-4.0, abs=0.3)
        result, _ = command(conn, 1, mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # fmt: skip
        assert result == mavlink.MAV_RESULT_ACCEPTED
        assert recv(conn, "AUTOPILOT_VERSION", 2.0, sysid=1) is not None
        assert recv(conn, "HEARTBEAT", 2.0, sysid=1) is not None
        assert emu.handler_errors == 0
        conn.close()


@pytest.mark.timeout(30)
def test_latency_delays_replies_and_duplication_repeats_packets() -> None:
    clock = SimClock(2.0)
    faults = FaultConfig(latency_s=0.4, jitter_s=0.1, duplicate_pct=100.0)
    with px4_on_udp(clock=clock, faults=faults) as (_emu, conn):
        # every outgoing datagram arrives twice: the same sequence numbers show up twice
        seqs = []
        while len(seqs) < 6:
            hb = recv(conn, "HEARTBEAT", 3.0, sysid=1)
            assert hb is not None
            seqs.append(hb.get_seq())
        assert len(set(seqs)) <= len(seqs) // 2
        # a command's ACK takes at least the latency both ways (simulated seconds)
        while conn.recv_match(blocking=False) is not None:
            pass
        sent = clock.now()
        conn.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = recv(conn, "COMMAND_ACK", 5.0, sysid=1)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert clock.now() - sent >= 0.8
        conn.close()


@pytest.mark.timeout(30)
def test_garbage_in_the_tcp_stream_is_skipped_and_parsing_resyncs() -> None:
    port = free_tcp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], flavour="ardupilot", base_port=port, boot_time_s=0.0)
    with emu.run_in_thread():
        conn = connect(f"tcp:127.0.0.1:{port}")
        assert recv(conn, "HEARTBEAT", 5.0, sysid=1) is not None
        valid = conn.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                             1, 5, 0, 0, 0, 0, 0).pack(conn.mav)  # fmt: skip
        bad_crc = bytearray(valid)
        bad_crc[-2] ^= 0x55
        # noise, a packet cut short (its claimed length swallowed by padding), a corrupted
        # packet, then the real command, all in one stream
        noise = bytes(b for b in range(256) if b not in (0xFD, 0xFE))
        pad = b"\x00" * 300
        conn.write(noise + bytes(valid[:9]) + pad + bytes(bad_crc) + pad + valid)
        ack = recv(conn, "COMMAND_ACK", 3.0, sysid=1)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert emu.state(1).mode == "LOITER"
        assert emu.link(1).counters.rx_malformed >= 2
        assert emu.handler_errors == 0
        conn.close()

"""MAVLink 2 signing: with a key the emulated PX4 obeys only correctly signed commands."""

from __future__ import annotations

import pytest

from sim_vehicle_stub import Emulator, VehicleSetup
from tests.support.emulator_client import command, connect, mavlink, recv, wait_peer
from tests.support.netutil import free_udp_port

HOME = (47.397742, 8.545594, 488.0)
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.mark.timeout(30)
def test_unsigned_and_wrongly_signed_arm_rejected_signed_arm_accepted() -> None:
    port = free_udp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], base_port=port, boot_time_s=0.0, signing_key=KEY)
    with emu.run_in_thread():
        link = emu.link(1)

        # what the vehicle sends is signed with the key (a keyed client verifies it)
        good = connect(f"udpin:127.0.0.1:{port}", key=KEY)
        hb = recv(good, "HEARTBEAT", 5.0, sysid=1)
        assert hb is not None and hb.get_signed()
        good.close()

        # unsigned ARM: ignored (no ACK), counted, vehicle stays disarmed
        plain = connect(f"udpin:127.0.0.1:{port}")
        assert recv(plain, "HEARTBEAT", 5.0, sysid=1) is not None
        plain.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        result, _ = command(plain, 1, ARM, 1, timeout=0.5, attempts=2)
        assert result is None
        assert not emu.state(1).armed
        assert link.counters.rx_rejected_signature >= 2
        # an unsigned HEARTBEAT is still accepted (like PX4), so the GCS is seen
        assert emu.autopilot(1).gcs_seen
        plain.close()

        # signed with the wrong key: rejected the same way
        wrong = connect(f"udpin:127.0.0.1:{port}", key=WRONG_KEY)
        assert wait_peer(wrong)  # it hears packets but cannot verify them
        assert recv(wrong, "HEARTBEAT", 1.5, sysid=1) is None
        rejected_before = link.counters.rx_rejected_signature
        result, _ = command(wrong, 1, ARM, 1, timeout=0.5, attempts=2)
        assert result is None and not emu.state(1).armed
        assert link.counters.rx_rejected_signature >= rejected_before + 2
        wrong.close()

        # correctly signed: accepted and acknowledged (the ACK itself signed)
        good = connect(f"udpin:127.0.0.1:{port}", key=KEY)
        assert recv(good, "HEARTBEAT", 5.0, sysid=1) is not None
        good.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv(good, "COMMAND_ACK", 3.0, sysid=1, cond=lambda m: m.command == ARM)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.get_signed()
        assert emu.state(1).armed
        good.close()


@pytest.mark.timeout(30)
def test_replayed_signed_packet_is_rejected() -> None:
    port = free_udp_port()
    emu = Emulator([VehicleSetup(1, *HOME)], base_port=port, boot_time_s=0.0, signing_key=KEY)
    with emu.run_in_thread():
        good = connect(f"udpin:127.0.0.1:{port}", key=KEY)
        assert recv(good, "HEARTBEAT", 5.0, sysid=1) is not None
        msg = good.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        packet = msg.pack(good.mav)
        good.write(packet)
        assert recv(good, "COMMAND_ACK", 3.0, sysid=1) is not None
        assert emu.state(1).armed
        # disarm properly, then replay the captured ARM packet byte for byte
        good.mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv(good, "COMMAND_ACK", 3.0, sysid=1) is not None
        assert not emu.state(1).armed
        before = emu.link(1).counters.rx_rejected_signature
        good.write(packet)
        assert recv(good, "COMMAND_ACK", 1.0, sysid=1) is None
        assert not emu.state(1).armed
        assert emu.link(1).counters.rx_rejected_signature == before + 1
        good.close()

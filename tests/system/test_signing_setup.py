"""Provisioning a signing key with SETUP_SIGNING: against the emulated ArduPilot (everywhere)
and against real ArduCopter SITL (where it is installed), with `gcs signing setup` and from
Python. After it, signed commands are obeyed, unsigned ones are not, and the vehicle's signed
telemetry passes our own signature check."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.frames import Origin
from gcs.link.protocol.command import CommandStatus
from gcs.link.session.signing_setup import SigningSetupError, setup_signing, setup_signing_on_link
from gcs.link.session.station import GroundStation
from gcs.link.session.station_errors import CommandError
from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.netutil import LOOPBACK, free_port_block
from tests.support.sitl import ardupilot_sitl

ROOT = Path(__file__).resolve().parents[2]
HOME = (47.397742, 8.545594, 488.0)
KEY = bytes(range(40, 72))
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ALT_HOLD, STABILIZE, LOITER = 2, 0, 5


def ardupilot_emulator(base: int, boot_time_s: float = 0.0) -> Emulator:
    return Emulator(
        [VehicleSetup(1, *HOME)],
        "ardupilot",
        "tcp",
        base_port=base,
        clock=SimClock(1.0),
        boot_time_s=boot_time_s,
    )


async def _run_cli(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "gcs",
        "signing",
        "setup",
        *args,
        cwd=ROOT,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(proc.communicate(), 60)
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


def test_cli_gives_the_emulated_ardupilot_a_key_then_only_signed_commands_work() -> None:
    async def run() -> None:
        base = free_port_block(1, "tcp")
        url = f"tcp:{LOOPBACK}:{base}"
        emu = ardupilot_emulator(base)
        async with emu:
            code, out, err = await _run_cli("--connect", url, "--key", KEY.hex(), "--timeout", "20")
            assert code == 0, err
            assert "vehicle 1" in out and "now signs with key" in out
            assert KEY.hex() not in out  # the key itself is never printed
            # signed with the key: obeyed, and what the vehicle sends passes our check
            async with GroundStation(Origin(*HOME), signing_key=KEY) as station:
                link = await station.add_link(url)
                (veh,) = await station.wait_for_vehicles(1, timeout_s=10)
                assert (await station.command(veh, SET_MODE, CUSTOM, LOITER)).ok
                assert emu.autopilot(1).custom_mode == LOITER
                assert link.verifier is not None and link.verifier.peers[1].good > 0
                assert link.stats.bad_signature == 0
            # unsigned: ignored, and the error says why
            async with GroundStation(Origin(*HOME)) as station:
                await station.add_link(url)
                (veh,) = await station.wait_for_vehicles(1, timeout_s=10)
                with pytest.raises(CommandError, match="vehicle 1 signs its packets"):
                    await station.command(veh, SET_MODE, CUSTOM, ALT_HOLD, timeout_s=0.3, retries=1)
                assert emu.autopilot(1).custom_mode == LOITER

    asyncio.run(run())


def test_an_armed_vehicle_is_refused_by_the_gcs_and_by_the_emulated_ardupilot() -> None:
    async def run() -> None:
        base = free_port_block(1, "tcp")
        emu = ardupilot_emulator(base)
        async with emu, GroundStation(Origin(*HOME)) as station:
            link = await station.add_link(f"tcp:{LOOPBACK}:{base}")
            (veh,) = await station.wait_for_vehicles(1, timeout_s=10)
            await station.command(veh, ARM, 1)
            for _ in range(100):
                if station.registry.armed(veh):
                    break
                await asyncio.sleep(0.02)
            with pytest.raises(SigningSetupError, match="armed"):
                await setup_signing(station, veh, KEY)
            # sent anyway (bypassing the GCS's own check): the vehicle refuses it, as ArduPilot
            with pytest.raises(SigningSetupError, match="did not start signing"):
                await setup_signing_on_link(link, 1, KEY, timeout_s=1.5)
            assert "ERROR: Won't setup signing when armed" in emu.autopilot(1).log

    asyncio.run(run())


def test_cli_rejects_bad_input_with_exit_2() -> None:
    for args, fragment in (
        (["--connect", "tcp:127.0.0.1:9", "--key", "00" * 32], "all-zero"),
        (["--connect", "tcp:127.0.0.1:9", "--key", "abc"], "signing key"),
        (["--connect", "nowhere", "--key", KEY.hex()], "connection"),
    ):
        res = subprocess.run(
            [sys.executable, "-m", "gcs", "signing", "setup", *args],
            capture_output=True,
            text=True,
            timeout=30,
            cwd=ROOT,
        )
        assert res.returncode == 2 and fragment in res.stderr, (args, res.stderr)


# --- real ArduCopter SITL ---------------------------------------------------------------------


async def _param(station: GroundStation, veh: Any, name: str, timeout_s: float = 5.0) -> Any | None:
    """PARAM_REQUEST_READ by name; the PARAM_VALUE that answers it (None if none came)."""
    link = station.link_of(veh)
    got: list[Any] = []
    dispatch = link.on_message
    assert dispatch is not None

    def observe(ln: Any, m: Any) -> None:
        if m.get_type() == "PARAM_VALUE" and m.param_id == name:
            got.append(m)
        dispatch(ln, m)

    link.on_message = observe
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not got:
            req = mavlink.MAVLink_param_request_read_message(
                veh.sysid, veh.component, name.encode(), -1
            )
            link.send(req, veh.sysid)
            for _ in range(25):
                if got:
                    break
                await asyncio.sleep(0.04)
        return got[0] if got else None
    finally:
        link.on_message = dispatch


async def _mode_change_seen(
    station: GroundStation, veh: Any, mode: int, timeout_s: float = 5.0
) -> bool:
    """Command ``mode``; whether it is ACKed and a HEARTBEAT of ``veh`` then reports it. Raw
    heartbeats, watched from before the command: a disarmed SITL leaves ALT_HOLD again within
    half a second (its immediate heartbeat shows the change), faster than the registry, which
    believes a mode only after two heartbeats in a row."""
    link = station.link_of(veh)
    dispatch = link.on_message
    assert dispatch is not None
    seen: list[int] = []

    def observe(ln: Any, m: Any) -> None:
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == veh.sysid:
            seen.append(int(m.custom_mode))
        dispatch(ln, m)

    link.on_message = observe
    try:
        if not (await station.command(veh, SET_MODE, CUSTOM, mode)).ok:
            return False
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if mode in seen:
                return True
            await asyncio.sleep(0.05)
        return False
    finally:
        link.on_message = dispatch


@pytest.mark.timeout(240)
def test_real_ardupilot_takes_the_key_and_then_obeys_only_signed_commands() -> None:
    with ardupilot_sitl(1, speedup=1.0) as sitl:
        serial0 = sitl.connect[0]
        port0 = int(serial0.rsplit(":", 1)[1])
        serial1 = f"tcp:{LOOPBACK}:{port0 + 2}"  # SERIAL1: signing is enforced there

        async def run() -> None:
            # provision over SERIAL0 (ArduPilot's trusted port), from Python
            async with GroundStation(Origin(*HOME)) as station:
                link = await station.add_link(serial0)
                (veh,) = await station.wait_for_vehicles(sysids=[1], timeout_s=60)
                report = await setup_signing(station, veh, KEY, timeout_s=15)
                assert report.sysid == 1 and report.verified_packets >= 2
                assert link.signed and link.verifier is not None
                assert link.verifier.peers[1].bad_signature == 0
            # signed on SERIAL1: a parameter read and a mode change are obeyed, and SITL's
            # signed telemetry passes our signature check
            async with GroundStation(Origin(*HOME), signing_key=KEY) as station:
                link = await station.add_link(serial1)
                (veh,) = await station.wait_for_vehicles(sysids=[1], timeout_s=30)
                value = await _param(station, veh, "MAV_SYSID")
                assert value is not None and value.param_value == 1 and value.get_signed()
                assert await _mode_change_seen(station, veh, ALT_HOLD)
                assert (await station.command(veh, SET_MODE, CUSTOM, STABILIZE)).ok
                # telemetry asked for with signed SET_MESSAGE_INTERVAL arrives, signed
                positions: list[Any] = []
                dispatch = link.on_message
                assert dispatch is not None

                def observe(ln: Any, m: Any) -> None:
                    if m.get_type() == "GLOBAL_POSITION_INT":
                        positions.append(m)
                    dispatch(ln, m)

                link.on_message = observe
                assert await station.request_telemetry(veh, 5.0)
                for _ in range(200):
                    if len(positions) >= 5:
                        break
                    await asyncio.sleep(0.05)
                link.on_message = dispatch
                assert len(positions) >= 5 and all(m.get_signed() for m in positions)
                v = link.verifier
                assert v is not None and v.peers[1].good >= 3  # heartbeats, PARAM_VALUE, ACKs
                assert v.peers[1].bad_signature == 0 and link.stats.unsigned_rejected == 0
            # unsigned on SERIAL1: refused (no ACK, no PARAM_VALUE), and the error says why
            async with GroundStation(Origin(*HOME)) as station:
                link = await station.add_link(serial1)
                (veh,) = await station.wait_for_vehicles(sysids=[1], timeout_s=30)
                out = await station.command(
                    veh, SET_MODE, CUSTOM, ALT_HOLD, timeout_s=1.0, retries=2, check=False
                )
                assert out.status is CommandStatus.TIMED_OUT
                assert await _param(station, veh, "MAV_SYSID", timeout_s=2.0) is None
                assert link.signed_unverified.get(1, 0) > 0
                assert any("vehicle 1 signs its packets" in t for t in link.signing_trouble())

        asyncio.run(run())

"""`gcs upload --signing-key` (and `gcs fly`) against an emulator with another key, or with a
key on one side only: the error names the signing trouble, not just a timeout (console entry
point in a subprocess, emulator on loopback)."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.demo import emulator_setups
from gcs.scenario.loading import load_scenario
from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.netutil import LOOPBACK, free_port_block

ROOT = Path(__file__).resolve().parents[2]
WAYPOINTS = ROOT / "missions" / "examples" / "survey-square.waypoints"
PAPER = ROOT / "missions" / "paper-scenario-1"
KEY_A = "ab" * 32
KEY_B = "cd" * 32


async def _upload(vehicle_key: str | None, gcs_key: str | None, flavour: str) -> tuple[int, str]:
    transport = "udp" if flavour == "px4" else "tcp"
    base = free_port_block(1, transport)
    emu = Emulator(
        [VehicleSetup(3, 47.3977420, 8.5455940, 488.0)],
        flavour,
        transport,
        base_port=base,
        clock=SimClock(1.0),
        signing_key=bytes.fromhex(vehicle_key) if vehicle_key else None,
    )
    url = f"udpin:{LOOPBACK}:{base}" if flavour == "px4" else f"tcp:{LOOPBACK}:{base}"
    args = [str(WAYPOINTS), "--connect", url, "--timeout", "3"]
    if gcs_key:
        args += ["--signing-key", gcs_key]
    async with emu:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "gcs",
            "upload",
            *args,
            cwd=ROOT,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        _, err = await asyncio.wait_for(proc.communicate(), 90)
        stored = len(emu.autopilot(3).mission.server.items(0))
    assert proc.returncode is not None
    assert stored == 0  # nothing got through
    return proc.returncode, err.decode()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_another_key_on_the_vehicle_is_named(flavour: str) -> None:
    code, err = asyncio.run(_upload(KEY_B, KEY_A, flavour))
    assert code == 1
    (line,) = err.strip().splitlines()
    assert "no heartbeat" in line
    assert "vehicle 3 answers, but its packets are signed with another key" in line


def test_vehicle_without_a_key_is_named() -> None:
    code, err = asyncio.run(_upload(None, KEY_A, "px4"))
    assert code == 1
    (line,) = err.strip().splitlines()
    assert "vehicle 3 answers, but its packets are unsigned" in line


def test_gcs_without_a_key_is_named_when_the_vehicle_ignores_it() -> None:
    code, err = asyncio.run(_upload(KEY_A, None, "px4"))
    assert code == 1
    (line,) = err.strip().splitlines()
    assert "timed out waiting for a MISSION_REQUEST" in line  # the transfer timed out ...
    assert "vehicle 3 signs its packets" in line and "no signing key" in line  # ... and why


def test_gcs_fly_with_another_key_says_so_instead_of_only_no_heartbeat(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    base = free_port_block(1, "udp")
    emu = Emulator(
        emulator_setups(scenario),
        "px4",
        "shared-udp",
        base_port=base,
        clock=SimClock(1.0),
        signing_key=bytes.fromhex(KEY_B),
        boot_time_s=0.0,
    )
    with emu.run_in_thread():
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "gcs",
                "fly",
                str(PAPER),
                "--connect",
                f"udpin:{LOOPBACK}:{base}",
                "--signing-key",
                KEY_A,
                "--discovery-timeout",
                "3",
                "--out",
                str(tmp_path / "run"),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
    assert proc.returncode == 2
    assert "sent no HEARTBEAT" in proc.stderr
    for sysid in (1, 2, 3, 4, 5):
        assert f"vehicle {sysid} answers, but its packets are signed with another key" in (
            proc.stderr
        )

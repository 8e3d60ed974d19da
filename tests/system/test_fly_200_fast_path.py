"""`gcs fly` of 200 emulated vehicles over the fast setpoint path (swarm_base.wire.codec).

Two `sim-vehicle` processes of 100 vehicles each (one shared UDP link apiece, as a router or
a mesh radio would carry them; on the second both ends batch many vehicles' packets per
datagram: `sim-vehicle --coalesce`, `udpin:...?coalesce=1400`) and one ground station:
discovery, streams, arm, climb to the start points, flight, landing. Every vehicle must
arrive, nothing may collide, every vehicle must end landed and disarmed, and every setpoint
the ground station wrote must be counted as received by the emulated autopilots (their
``stats`` line at exit). No timing asserts.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.scenario.model import Scenario
from gcs.scenario.random_crossings import random_crossing
from gcs.scenario.saving import save_scenario
from sim_vehicle_stub.process import start_sim_vehicle, stop_sim_vehicle
from tests.support.netutil import free_udp_port

ROWS, COLS, GAP_M = 10, 20, 1.2
MISSIONS = ("medicine", "food", "water", "monitoring", "clothes")


def two_streams() -> Scenario:
    """200 drones on a 10 x 20 grid 1.2 m apart at 1 m; even rows fly one gap east, odd rows
    one gap west, so neighbouring rows pass each other in opposite streams."""
    base = random_crossing(ROWS * COLS, seed=3)
    vehicles = []
    for k, spec in enumerate(base.vehicles):
        r, c = divmod(k, COLS)
        start = np.array([c * GAP_M, r * GAP_M, 1.0])
        step = GAP_M if r % 2 == 0 else -GAP_M
        target = start + np.array([step, 0.0, 0.0])
        vehicles.append(
            replace(
                spec,
                sysid=k + 1,
                mission=MISSIONS[k % len(MISSIONS)],
                start=start,
                route=target[None, :],
                cruise_speed_mps=0.3,
            )
        )
    return replace(base, name="two-streams-200", vehicles=vehicles)


def start_emulator(scenario_dir: Path, *extra: str) -> tuple[subprocess.Popen[str], int]:
    port = free_udp_port()
    proc = start_sim_vehicle(
        *("--scenario", str(scenario_dir), "--flavour", "px4", "--transport", "shared-udp"),
        *("--base-port", str(port), "--boot-time", "1", *extra),
    )
    return proc, port


def stop_emulator(proc: subprocess.Popen[str]) -> dict:
    """SIGTERM, then the figures of its ``stats`` line (a clean exit prints one)."""
    stats = stop_sim_vehicle(proc)
    assert proc.returncode == 0 and stats, proc.returncode
    return stats


@pytest.mark.timeout(600)
def test_200_vehicles_fly_over_the_fast_path_and_every_setpoint_is_received(
    tmp_path: Path,
) -> None:
    scenario = two_streams()
    gcs_dir = save_scenario(scenario, tmp_path / "all").parent
    procs = []
    try:
        for half in range(2):
            part = replace(scenario, vehicles=scenario.vehicles[half * 100 : (half + 1) * 100])
            # the second link batches its 100 vehicles' packets into shared datagrams
            extra = ("--coalesce",) if half else ()
            procs.append(
                start_emulator(save_scenario(part, tmp_path / f"half{half}").parent, *extra)
            )
        args = [str(gcs_dir), "--method", "priority", "--json", "--out", str(tmp_path / "run")]
        for half, (_, port) in enumerate(procs):
            # and the ground station batches its setpoints on that link too (a link option)
            option = "?coalesce=1400" if half else ""
            args += ["--connect", f"udpin:127.0.0.1:{port}{option}"]
        proc = subprocess.run(
            [sys.executable, "-m", "gcs", "fly", *args],
            capture_output=True,
            text=True,
            timeout=540,
        )
    finally:
        emulated = [stop_emulator(p) for p, _ in procs]
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(proc.stdout)["runs"]["priority"]
    assert len(run["vehicles"]) == 200
    assert run["collisions"] == 0
    assert run["min_separation_m"] > scenario.collision_distance_m
    for v in run["vehicles"]:
        assert v["arrived"], v
        assert v["end"]["armed"] is False and v["end"]["phase"] == "landed", v["end"]
    flight = json.loads((tmp_path / "run" / "summary.json").read_text())["flights"]["priority"]
    sent = flight["flight_phase"]["setpoints_sent_total"]
    received = sum(e["setpoints_received"] for e in emulated)
    print(f"setpoints sent {sent}, received {received}; flight phase {flight['flight_phase']}")
    print(f"emulators: {emulated}")
    # loopback UDP: what the ground station wrote, the autopilots read (a datagram dropped
    # by a full socket buffer would show here)
    assert sent > 200 * 20 and received == sent, (sent, received, emulated)

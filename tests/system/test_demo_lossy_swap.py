"""The hard case over real MAVLink: a circle swap flown by `gcs demo` with 30 % packet loss.

Eight drones on a circle each fly to the opposite point, so all meet in the middle at once;
one packet in three is lost both ways. With the separation filter as the law's last stage,
nobody comes within the collision distance and everyone arrives (before the runner fix this
run also never ended: a retry deadline a hair away never came on the virtual-time loop).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.scenario.families import circle_swap
from gcs.scenario.saving import save_scenario


@pytest.mark.timeout(300)
def test_circle_swap_of_eight_with_30_percent_loss_keeps_apart_and_arrives(
    tmp_path: Path,
) -> None:
    scenario = circle_swap(8, seed=0, battery_pct=(60.0, 100.0))
    directory = save_scenario(scenario, tmp_path / "swap8").parent
    args = ["--method", "priority", "--speedup", "10", "--loss", "30", "--json"]
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "demo", str(directory), *args, "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(proc.stdout)["runs"]["priority"]
    assert run["collisions"] == 0, run
    assert run["min_separation_m"] > scenario.collision_distance_m
    assert all(v["arrived"] for v in run["vehicles"]), run["vehicles"]
    for v in run["vehicles"]:
        assert v["end"]["armed"] is False and v["end"]["phase"] == "landed", v["end"]


def test_demo_loss_must_be_a_percentage(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "demo", "--loss", "120", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--loss" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1

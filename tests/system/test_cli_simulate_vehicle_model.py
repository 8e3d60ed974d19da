"""`gcs simulate --vehicle-model`: a measured profile changes the prediction, a typo is exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
X10 = ROOT / "missions" / "paper-scenario-1-x10"


def simulate_json(*extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs", "simulate", str(X10), "-m", "priority", *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_px4_profile_flies_slower_than_the_point_mass_and_default_is_unchanged() -> None:
    default = simulate_json("--json")
    named = simulate_json("--json", "--vehicle-model", "point-mass")
    px4 = simulate_json("--json", "--vehicle-model", "px4-sih")
    assert default.returncode == named.returncode == px4.returncode == 0, px4.stderr
    assert json.loads(default.stdout) == json.loads(named.stdout)
    base = json.loads(default.stdout)["runs"]["priority"]["vehicles"]
    slow = json.loads(px4.stdout)["runs"]["priority"]["vehicles"]
    for a, b in zip(base, slow, strict=True):
        assert b["arrived"]
        # PX4's slow velocity loop: every drone takes longer (measured 9-17 % on this scenario)
        assert 1.05 * a["travel_time_s"] < b["travel_time_s"] < 1.3 * a["travel_time_s"], (a, b)


def test_unknown_vehicle_model_is_bad_input() -> None:
    proc = simulate_json("--vehicle-model", "gazebo")
    assert proc.returncode == 2
    assert "unknown vehicle model 'gazebo'" in proc.stderr and "px4-sih" in proc.stderr

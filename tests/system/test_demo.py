"""`gcs demo` end to end: the console script, the emulator on loopback, the offline reference.

The MAVLink flight must agree with `gcs simulate` (same scenario, same method, same law) on
every vehicle's travel time and distance within 5 %.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.results.summary_schema import FlightFacts, RunSummary, SummaryFile, VehicleSummary

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "missions" / "paper-scenario-1"
TOLERANCE = 0.05


def _run_json(args: list[str], cwd: Path, timeout: float = 150) -> tuple[int, dict, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"--json must print exactly one line, got: {proc.stdout!r}"
    return proc.returncode, json.loads(lines[0]), proc.stderr


def assert_agrees(flown: dict, reference: dict, label: str) -> None:
    """Every vehicle arrived in both, and time and distance agree within TOLERANCE."""
    assert flown["collisions"] == 0, label
    ref = {v["sysid"]: v for v in reference["vehicles"]}
    assert {v["sysid"] for v in flown["vehicles"]} == set(ref)
    for v in flown["vehicles"]:
        r = ref[v["sysid"]]
        assert v["arrived"] and r["arrived"], f"{label}: vehicle {v['sysid']} did not arrive"
        for key in ("travel_time_s", "travel_distance_m"):
            rel = abs(v[key] - r[key]) / r[key]
            assert rel <= TOLERANCE, (
                f"{label}: vehicle {v['sysid']} {key} {v[key]:.3f} vs simulate {r[key]:.3f} "
                f"({100 * rel:.1f} % apart)"
            )


@pytest.mark.timeout(240)
def test_demo_both_methods_agree_with_simulate(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc, demo, err = _run_json(
        ["demo", "--method", "both", "--speedup", "10", "--json", "--out", str(out)], ROOT
    )
    assert rc == 0, err
    assert demo["scenario"] == "paper-scenario-1"
    assert set(demo["runs"]) == {"classic", "priority"}
    rc_sim, sim, err_sim = _run_json(
        ["simulate", str(SCENARIO), "--method", "both", "--json"], ROOT
    )
    assert rc_sim == 0, err_sim
    for method in ("classic", "priority"):
        assert_agrees(demo["runs"][method], sim["runs"][method], method)

    # the run directory: one tlog per method, readable by pymavlink, and the summary
    saved = json.loads((out / "summary.json").read_text())
    assert saved["runs"] == demo["runs"]
    assert Path(saved["scenario_path"]) == (SCENARIO / "scenario.toml").resolve()
    # ... in the layout gcs.results.summary_schema declares, field for field
    assert saved.keys() == SummaryFile.__required_keys__ | {"scenario_path"}
    for method in ("classic", "priority"):
        assert saved["flights"][method].keys() == FlightFacts.__required_keys__
        assert saved["runs"][method].keys() == RunSummary.__required_keys__
        for row in saved["runs"][method]["vehicles"]:
            assert VehicleSummary.__required_keys__ <= row.keys() <= (
                VehicleSummary.__required_keys__ | VehicleSummary.__optional_keys__
            )
    for method in ("classic", "priority"):
        log = mavutil.mavlink_connection(str(out / f"{method}.tlog"))
        kinds: set[str] = set()
        while (m := log.recv_match()) is not None:
            kinds.add(m.get_type())
        # both directions are logged: vehicle telemetry and the GCS's setpoints/commands
        assert {"GLOBAL_POSITION_INT", "HEARTBEAT", "COMMAND_ACK"} <= kinds
        assert {"SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"} <= kinds


def test_demo_bad_input_exits_2_without_flying(tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "scenario.toml").write_text("name = 'x'\n[origin]\nlat_deg = 'north'\n")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "demo",
            str(bad),
            "--json",
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "scenario.toml" in err[0]
    assert not (tmp_path / "r" / "summary.json").exists()

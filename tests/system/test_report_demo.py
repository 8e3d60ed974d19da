"""The report of a MAVLink flight's telemetry log agrees with `gcs simulate` of the same
scenario: the paper scenario flown by the real ground station against the in-process emulator
on loopback (both laws, speedup 10), then reported from its run directory alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.offline import simulate
from gcs.report.build import report_run
from gcs.results.metrics import summarize
from gcs.results.tlog import read_tlog
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import Scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
METRICS = ("real_distance_m", "travel_distance_m", "real_time_s", "travel_time_s")


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """`gcs demo --method both --speedup 10 --out RUN --json`, in-process: the run directory
    (classic.tlog, priority.tlog, summary.json) and the ground station's own summaries."""
    run = tmp_path_factory.mktemp("demo") / "run"
    args = ["demo", str(PAPER), "--method", "both", "--speedup", "10", "--json"]
    res = CliRunner().invoke(app, [*args, "--out", str(run)])
    assert res.exit_code == 0, res.stderr
    return run, json.loads(res.stdout)["runs"]


def _by_sysid(run: dict) -> dict[int, dict]:
    return {v["sysid"]: v for v in run["vehicles"]}


@pytest.fixture(scope="module")
def reported(flown: tuple[Path, dict]) -> dict:
    """`gcs report RUN` on the run directory alone (no scenario given): its metrics."""
    html_path = report_run(flown[0])
    return json.loads((html_path.parent / "report_summary.json").read_text())


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_report_of_the_demo_tlog_agrees_with_simulate_within_5_percent(
    scenario: Scenario, reported: dict, method: str
) -> None:
    got = _by_sysid(reported["runs"][method])
    expected = _by_sysid(summarize(simulate(scenario, method)))
    assert set(got) == set(expected)
    for sysid, ref in expected.items():
        assert got[sysid]["arrived"], sysid
        assert got[sysid]["mission"] == ref["mission"]  # named through summary.json
        for key in ("travel_distance_m", "travel_time_s", "real_time_s"):
            assert got[sysid][key] == pytest.approx(ref[key], rel=0.05), (sysid, key)
        # without the scenario the route is start -> where the drone ended up
        assert got[sysid]["real_distance_m"] == pytest.approx(ref["real_distance_m"], rel=0.05)
    assert reported["runs"][method]["collisions"] == 0


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_tlog_with_scenario_agrees_with_what_the_ground_station_saw(
    scenario: Scenario, flown: tuple[Path, dict], method: str
) -> None:
    run_dir, gcs_runs = flown
    record = read_tlog(run_dir / f"{method}.tlog", scenario=scenario)
    assert record.extra["time_base"] == "boot"  # autopilot clocks: simulated, not wall, time
    assert record.extra["tlog_stats"]["bad"] == 0
    got = _by_sysid(summarize(record))
    for sysid, ref in _by_sysid(gcs_runs[method]).items():
        for key in METRICS:
            assert got[sysid][key] == pytest.approx(ref[key], rel=0.05), (sysid, key)

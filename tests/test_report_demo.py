"""The report of a MAVLink flight's telemetry log agrees with `gcs simulate` of the same
scenario: the paper scenario flown by the real ground station against the in-process emulator
on loopback (priority law, speedup 10), then reported from its run directory alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.metrics import summarize
from gcs.report import report_run
from gcs.scenario import Scenario, load_scenario
from gcs.sim import simulate
from gcs.tlog import read_tlog

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "missions" / "paper-scenario-1"
METRICS = ("real_distance_m", "travel_distance_m", "real_time_s", "travel_time_s")
RUN_FIGURES = ("paths_3d", "top_view", "side_views", "altitude", "speed", "separation")


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, Path]:
    """`gcs demo --method priority --speedup 10 --out RUN --plots PLOTS --json`, in-process:
    the run directory (priority.tlog + summary.json), the ground station's own per-run
    summary, and the --plots directory it wrote from its own record."""
    base = tmp_path_factory.mktemp("demo")
    run, plots = base / "run", base / "plots"
    args = ["demo", str(PAPER), "--method", "priority", "--speedup", "10", "--json"]
    res = CliRunner().invoke(app, [*args, "--out", str(run), "--plots", str(plots)])
    assert res.exit_code == 0, res.stderr
    printed = json.loads(res.stdout)
    return run, printed["runs"]["priority"], plots


def _by_sysid(run: dict) -> dict[int, dict]:
    return {v["sysid"]: v for v in run["vehicles"]}


def test_report_of_the_demo_tlog_agrees_with_simulate_within_5_percent(
    scenario: Scenario, flown: tuple[Path, dict, Path]
) -> None:
    run_dir, _, _ = flown
    html_path = report_run(run_dir)  # the run directory alone: no scenario given
    reported = json.loads((html_path.parent / "report_summary.json").read_text())
    got = _by_sysid(reported["runs"]["priority"])
    expected = _by_sysid(summarize(simulate(scenario, "priority")))
    assert set(got) == set(expected)
    for sysid, ref in expected.items():
        assert got[sysid]["arrived"], sysid
        assert got[sysid]["mission"] == ref["mission"]  # named through summary.json
        for key in ("travel_distance_m", "travel_time_s", "real_time_s"):
            assert got[sysid][key] == pytest.approx(ref[key], rel=0.05), (sysid, key)
        # without the scenario the route is start -> where the drone ended up
        assert got[sysid]["real_distance_m"] == pytest.approx(ref["real_distance_m"], rel=0.05)
    assert reported["runs"]["priority"]["collisions"] == 0


def test_tlog_with_scenario_agrees_with_what_the_ground_station_saw(
    scenario: Scenario, flown: tuple[Path, dict, Path]
) -> None:
    run_dir, gcs_run, _ = flown
    record = read_tlog(run_dir / "priority.tlog", scenario=scenario)
    assert record.extra["time_base"] == "boot"  # autopilot clocks: simulated, not wall, time
    assert record.extra["tlog_stats"]["bad"] == 0
    got = _by_sysid(summarize(record))
    for sysid, ref in _by_sysid(gcs_run).items():
        for key in METRICS:
            assert got[sysid][key] == pytest.approx(ref[key], rel=0.05), (sysid, key)


def test_demo_plots_give_the_whole_report(flown: tuple[Path, dict, Path]) -> None:
    """What `gcs demo --plots DIR` wrote from the flight's own record."""
    _, gcs_run, plots = flown
    page = (plots / "report.html").read_text(encoding="utf-8")
    for key in RUN_FIGURES:
        assert f'<figure id="priority_{key}">' in page
        assert (plots / f"priority_{key}.png").is_file()
    reported = json.loads((plots / "report_summary.json").read_text())
    assert reported["runs"]["priority"]["vehicles"] == gcs_run["vehicles"]

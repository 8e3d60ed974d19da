"""`gcs simulate` end to end: the --json summary, the tables, exit codes, --plots."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.scenario.loading import load_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"

VEHICLE_KEYS = {
    "sysid",
    "mission",
    "priority_rank",
    "battery_start",
    "battery_end",
    "real_distance_m",
    "travel_distance_m",
    "real_time_s",
    "travel_time_s",
    "avoids",
    "arrived",
}
RUN_KEYS = {"vehicles", "min_separation_m", "collisions", "duration_s"}


def gcs_command() -> list[str]:
    """The installed console script next to this interpreter, else the module."""
    script = Path(sys.executable).parent / "gcs"
    return [str(script)] if script.exists() else [sys.executable, "-m", "gcs"]


@pytest.fixture(scope="module")
def paper_both_json() -> tuple[int, str, str]:
    """One real `gcs simulate ... --method both --json` run, shared by the checks below."""
    proc = subprocess.run(
        [*gcs_command(), "simulate", "missions/paper-scenario-1", "--method", "both", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,  # the README's command runs from the repo root with a relative path
        timeout=120,
    )
    return proc.returncode, proc.stdout, proc.stderr


def test_json_is_one_object_following_design_8(paper_both_json: tuple[int, str, str]) -> None:
    code, out, err = paper_both_json
    assert code == 0, err
    doc = json.loads(out)  # the whole of stdout is exactly one JSON object
    assert set(doc) == {"scenario", "runs"}
    assert doc["scenario"] == "paper-scenario-1"
    assert set(doc["runs"]) == {"classic", "priority"}
    scenario = load_scenario(PAPER)
    for method, run in doc["runs"].items():
        assert set(run) == RUN_KEYS, method
        assert len(run["vehicles"]) == 5
        assert run["collisions"] == 0
        assert run["min_separation_m"] > scenario.collision_distance_m
        for v, spec in zip(run["vehicles"], scenario.vehicles, strict=True):
            assert set(v) == VEHICLE_KEYS
            assert v["sysid"] == spec.sysid and v["mission"] == spec.mission
            assert v["priority_rank"] == scenario.rank_of(spec.mission)
            assert v["battery_start"] == pytest.approx(spec.battery_pct)
            assert v["battery_end"] < v["battery_start"]  # flying costs battery
            assert v["real_distance_m"] == pytest.approx(spec.real_distance_m, rel=1e-9)
            assert v["arrived"] is True
            assert v["travel_time_s"] > 0 and isinstance(v["avoids"], int)


def test_json_mode_writes_no_json_noise_on_stderr(paper_both_json: tuple[int, str, str]) -> None:
    _code, out, err = paper_both_json
    assert out.count("\n") <= 1 and "{" not in err


def test_tables_print_every_drone_and_the_comparison() -> None:
    result = CliRunner().invoke(app, ["simulate", str(PAPER), "--method", "both"])
    assert result.exit_code == 0, result.stderr
    text = result.stdout
    assert "Classic flocking — paper-scenario-1" in text
    assert "Priority flocking — paper-scenario-1" in text
    assert "Classic vs priority" in text and "Total" in text
    assert text.count("min separation") == 2 and text.count("collisions 0") == 2
    for mission in ("clothes", "food", "water", "medicine", "monitoring"):
        assert text.count(mission) == 2  # one row per method table
    with pytest.raises(json.JSONDecodeError):
        json.loads(text)


def test_single_method_runs_only_that_method() -> None:
    result = CliRunner().invoke(app, ["simulate", str(PAPER), "-m", "priority", "--json"])
    assert result.exit_code == 0, result.stderr
    assert list(json.loads(result.stdout)["runs"]) == ["priority"]


def test_contested_landing_point_exits_1(tmp_path: Path) -> None:
    """Two drones sent to one landing spot cannot both land: the mission failed -> exit 1."""
    (tmp_path / "scenario.toml").write_text(
        """
name = "same-target"
[ranks]
water = 1
[origin]
lat_deg = 47.0
lon_deg = 8.0
alt_m = 400.0
[separation]
collision_distance_m = 0.15
safe_distance_m = 0.5
[[vehicles]]
sysid = 1
mission = "water"
battery_pct = 50.0
start = [0.0, 0.0, 0.5]
target = [2.0, 0.0, 0.0]
cruise_speed_mps = 0.5
[[vehicles]]
sysid = 2
mission = "water"
battery_pct = 60.0
start = [4.0, 0.0, 0.5]
target = [2.0, 0.0, 0.0]
cruise_speed_mps = 0.5
"""
    )
    result = CliRunner().invoke(app, ["simulate", str(tmp_path), "-m", "priority", "--json"])
    assert result.exit_code == 1, result.stderr
    run = json.loads(result.stdout)["runs"]["priority"]
    assert run["collisions"] > 0 or not all(v["arrived"] for v in run["vehicles"])


def test_plots_write_report_and_keep_stdout_json(tmp_path: Path) -> None:
    out = tmp_path / "report"
    result = CliRunner().invoke(
        app, ["simulate", str(PAPER), "-m", "classic", "--json", "--plots", str(out)]
    )
    assert result.exit_code == 0, result.stderr
    assert list(json.loads(result.stdout)["runs"]) == ["classic"]
    assert (out / "report.html").is_file() and any(out.glob("*.png"))


def test_unknown_method_is_bad_input() -> None:
    result = CliRunner().invoke(app, ["simulate", str(PAPER), "--method", "fastest"])
    assert result.exit_code == 2 and result.stdout == ""


def test_law_table_reaches_the_simulator(tmp_path: Path) -> None:
    """A scenario's [law] overrides are applied: a wider arrival radius ends flights earlier."""
    text = (PAPER / "scenario.toml").read_text()
    text = text.replace(
        'priorities = "priorities.toml"', f'priorities = "{PAPER / "priorities.toml"}"'
    )
    (tmp_path / "scenario.toml").write_text(
        text.replace("[separation]", "[law]\narrival_radius = 0.4\n\n[separation]")
    )
    runner = CliRunner()
    default = runner.invoke(app, ["simulate", str(PAPER), "-m", "priority", "--json"])
    wide = runner.invoke(app, ["simulate", str(tmp_path), "-m", "priority", "--json"])
    assert default.exit_code == 0 and wide.exit_code == 0, (default.stderr, wide.stderr)
    t_default = [
        v["travel_time_s"] for v in json.loads(default.stdout)["runs"]["priority"]["vehicles"]
    ]
    t_wide = [v["travel_time_s"] for v in json.loads(wide.stdout)["runs"]["priority"]["vehicles"]]
    assert sum(t_wide) < sum(t_default)


def test_scenario_random_loads_back_equal_and_flies(tmp_path: Path) -> None:
    from gcs.scenario.model import scenarios_equal
    from gcs.scenario.random_crossings import random_crossing

    out = tmp_path / "rand"
    runner = CliRunner()
    made = runner.invoke(
        app, ["scenario", "random", "--vehicles", "8", "--seed", "3", "--out", str(out)]
    )
    assert made.exit_code == 0, made.stderr
    assert (out / "scenario.toml").is_file() and (out / "priorities.toml").is_file()
    loaded = load_scenario(out)
    assert scenarios_equal(loaded, random_crossing(8, 3))
    assert not scenarios_equal(loaded, random_crossing(8, 4))
    flown = runner.invoke(app, ["simulate", str(out), "--method", "priority", "--json"])
    assert flown.exit_code == 0, flown.stdout + flown.stderr
    run = json.loads(flown.stdout)["runs"]["priority"]
    assert len(run["vehicles"]) == 8 and run["collisions"] == 0
    assert all(v["arrived"] for v in run["vehicles"])
    # refuses to overwrite silently; bad counts are bad input
    again = runner.invoke(app, ["scenario", "random", "--vehicles", "8", "--out", str(out)])
    assert again.exit_code == 2 and "already exists" in again.stderr
    for bad in ("0", "256"):
        result = runner.invoke(
            app, ["scenario", "random", "--vehicles", bad, "--out", str(tmp_path / "x")]
        )
        assert result.exit_code == 2 and not (tmp_path / "x").exists()

"""Pieces of the ground station that need no sockets: fence clamp, sysid split, run directory,
live view rendering."""

from __future__ import annotations

import io
import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from rich.console import Console

from gcs.cli.live_view import LiveView, VehicleRow, render_table
from gcs.control.fence import clamp_to_fence
from gcs.results.run_directory import RunDirectory, default_run_dir
from gcs.scenario.loading import load_scenario
from gcs.swarm.discovery import split_global_sysid

ROOT = Path(__file__).resolve().parents[2]


def test_fence_clamp_stops_motion_through_a_wall_only() -> None:
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 5.0])
    p = np.array([[9.9, 5.0, 1.0], [5.0, 5.0, 1.0], [0.05, 5.0, 4.99]])
    v = np.array([[1.0, 0.0, 0.0], [1.0, -1.0, 0.5], [-1.0, 0.3, 1.0]])
    out = clamp_to_fence(p, v, lo, hi, gain=1.0)
    assert out[0, 0] <= 0.1 + 1e-12  # 0.1 m left to the east wall
    np.testing.assert_allclose(out[1], v[1])  # far from every wall: untouched
    assert out[2, 0] >= -0.05 - 1e-12 and out[2, 2] <= 0.01 + 1e-12
    assert out[2, 1] == v[2, 1]
    # moving away from a wall it is touching is always allowed
    away = clamp_to_fence(np.array([[10.0, 5.0, 1.0]]), np.array([[-0.5, 0, 0]]), lo, hi, 1.0)
    assert away[0, 0] == -0.5


def test_global_sysids_map_onto_links() -> None:
    assert split_global_sysid(1) == (0, 1)
    assert split_global_sysid(255) == (0, 255)
    assert split_global_sysid(256) == (1, 1)
    assert split_global_sysid(505) == (1, 250)


def test_priority_file_of_the_paper_scenario() -> None:
    scenario_dir = ROOT / "missions" / "paper-scenario-1"
    sc = load_scenario(scenario_dir)
    path = sc.extra["priorities_path"]
    assert path.name == "priorities.toml" and path.exists()
    assert path == (scenario_dir / "priorities.toml").resolve()


def test_run_directory_layout(tmp_path: Path) -> None:
    when = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    first = default_run_dir(tmp_path, when)
    assert first == tmp_path / "20260102T030405Z"
    first.mkdir()
    assert default_run_dir(tmp_path, when) == tmp_path / "20260102T030405Z-1"
    run = RunDirectory(tmp_path / "r")
    assert run.tlog_path("priority") == tmp_path / "r" / "priority.tlog"
    path = run.write_summary({"scenario": "s", "runs": {"x": {"d": np.float64(1.5)}}})
    assert json.loads(path.read_text()) == {"scenario": "s", "runs": {"x": {"d": 1.5}}}
    # naming the scenario adds its absolute path, for `gcs report` to find origin and distances
    run.write_summary({"scenario": "s", "runs": {}}, scenario_path=tmp_path / "sc" / "a.toml")
    assert json.loads(path.read_text()) == {
        "scenario": "s",
        "runs": {},
        "scenario_path": str((tmp_path / "sc" / "a.toml").resolve()),
    }
    assert [p.name for p in (tmp_path / "r").iterdir()] == ["summary.json"]


def _row(sysid: int, status: str, yielding: tuple[int, ...] = ()) -> VehicleRow:
    return VehicleRow(
        sysid=sysid,
        mission="water",
        mode="OFFBOARD",
        armed=True,
        battery_pct=42.0,
        priority_rank=1,
        yielding_to=yielding,
        distance_to_target_m=1.25,
        speed_mps=0.3,
        link_quality_pct=97.0,
        progress=0.5,
        status=status,
    )


def test_live_table_shows_every_vehicle_and_who_it_yields_to() -> None:
    buf = io.StringIO()
    console = Console(file=buf, width=160, color_system=None)
    console.print(render_table("demo", 3.5, [_row(4, "flying", (3, 5)), _row(3, "lost")], 2))
    text = buf.getvalue()
    for expected in ("OFFBOARD", "3,5", "lost", "1.25", "97", "late ticks 2", "arrived 0/2"):
        assert expected in text, expected


def test_live_view_disabled_is_silent() -> None:
    buf = io.StringIO()
    with LiveView("x", enabled=False, console=Console(file=buf)) as view:
        view.update(1.0, [_row(1, "flying")], force=True)
        assert not view.due()
    assert buf.getvalue() == ""

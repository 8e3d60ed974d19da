"""`gcs report` as a user runs it: a run directory, a lone .tlog, a killed run's truncated log,
and bad input (missing path, a file that is not a tlog) -> exit 2 with one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.results.tlog_writer import write_record_tlog
from tests.support.synthetic_runs import HEAD_ON, ORIGIN, straight_run

ROOT = Path(__file__).resolve().parents[2]


def gcs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory as the ground station leaves it: <method>.tlog + summary.json."""
    d = tmp_path_factory.mktemp("run")
    write_record_tlog(
        straight_run("classic", bumps={1: 0.3, 5: 0.5}, hover_s=1), d / "classic.tlog", ORIGIN
    )
    write_record_tlog(
        straight_run("priority", bumps={5: 0.8}, hover_s=1), d / "priority.tlog", ORIGIN
    )
    vehicles = [
        {"sysid": s, "mission": m, "priority_rank": r, "real_distance_m": 1.0, "real_time_s": 4.0}
        for s, m, r in [(1, "clothes", 3), (2, "food", 3), (3, "water", 1), (4, "medicine", 2)]
    ]  # drone 5 left out on purpose: the report must still name what it can
    runs = {m: {"vehicles": vehicles} for m in ("classic", "priority")}
    (d / "summary.json").write_text(json.dumps({"scenario": "paper-scenario-1", "runs": runs}))
    return d


def test_report_on_a_run_directory(run_dir: Path) -> None:
    res = CliRunner().invoke(app, ["report", str(run_dir)])
    assert res.exit_code == 0, res.stderr
    out = run_dir / "report"
    page = (out / "report.html").read_text(encoding="utf-8")
    for name in ("classic_paths_3d", "priority_top_view", "priority_travel_bars", "comparison"):
        assert (out / f"{name}.png").stat().st_size > 0
        assert f'id="{name}"' in page
    assert "paper-scenario-1" in page and "medicine" in page  # names from summary.json
    summary = json.loads((out / "report_summary.json").read_text())
    water = next(v for v in summary["runs"]["priority"]["vehicles"] if v["sysid"] == 3)
    assert water["mission"] == "water" and water["real_time_s"] == pytest.approx(
        water["real_distance_m"] / 0.25
    )  # cruise speed from summary.json: 1.0 m / 4.0 s


def test_report_on_a_lone_tlog_of_a_killed_run(run_dir: Path, tmp_path: Path) -> None:
    """Through a real process, as a user types it."""
    data = (run_dir / "priority.tlog").read_bytes()
    killed = tmp_path / "flight.tlog"
    killed.write_bytes(data[: len(data) * 2 // 3 + 5])  # cut mid-record
    res = gcs("report", str(killed), "--out", str(tmp_path / "rep"))
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"wrote {tmp_path / 'rep' / 'report.html'}"
    page = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    assert 'id="flight_paths_3d"' in page
    assert "truncated tail" in page
    assert 'id="comparison"' not in page  # one method: no comparison
    assert not (tmp_path / "rep" / "comparison.png").exists()


def _one_line_error(stderr: str, target: Path) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and str(target) in lines[0], stderr


@pytest.mark.parametrize("kind", ["missing", "not-a-tlog", "empty-dir", "bad-summary"])
def test_bad_input_exits_2_with_one_line(tmp_path: Path, kind: str) -> None:
    """In-process (the same CLI code and exit code, no interpreter start-up: keeps the suite
    fast); the killed-run test above goes through a real process."""
    if kind == "missing":
        target = culprit = tmp_path / "nope.tlog"
    elif kind == "not-a-tlog":
        target = tmp_path / "mission.tlog"
        target.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t10\t1\n")
        culprit = target
    elif kind == "empty-dir":
        target = culprit = tmp_path / "run"
        target.mkdir()
    else:
        target = tmp_path / "run"
        write_record_tlog(straight_run(vehicles=HEAD_ON), target / "priority.tlog", ORIGIN)
        culprit = target / "summary.json"
        culprit.write_text('{"scenario": "x",\n "runs": [}')
    res = CliRunner().invoke(app, ["report", str(target)])
    assert res.exit_code == 2
    _one_line_error(res.stderr, culprit)
    assert not list(tmp_path.rglob("report*")) and not list(tmp_path.glob("*_report"))


def test_run_directory_with_one_empty_log_reports_the_other(run_dir: Path, tmp_path: Path) -> None:
    """A run killed before its second flight wrote anything: the first one is still reported,
    and the page says what was left out."""
    run = tmp_path / "killed-run"
    run.mkdir()
    (run / "classic.tlog").write_bytes((run_dir / "classic.tlog").read_bytes())
    (run / "priority.tlog").write_bytes(b"")
    res = CliRunner().invoke(app, ["report", str(run)])
    assert res.exit_code == 0, res.stderr
    page = (run / "report" / "report.html").read_text(encoding="utf-8")
    assert 'id="classic_top_view"' in page and 'id="priority_top_view"' not in page
    assert "left out:" in page and "priority.tlog" in page

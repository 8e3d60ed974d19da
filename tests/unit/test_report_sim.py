"""Reports of `gcs simulate` runs: the whole figure set for classic + priority, and the same
run written as a MAVLink telemetry log reads back to the same metrics (within 5 %)."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import pytest

from gcs.offline import simulate
from gcs.report.build import write_report
from gcs.results.metrics import RunRecord, close_approaches, summarize
from gcs.results.tlog import read_tlog
from gcs.results.tlog_writer import write_record_tlog
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import Scenario

ROOT = Path(__file__).resolve().parents[2]
RUN_FIGURES = (
    "paths_3d",
    "top_view",
    "side_views",
    "altitude",
    "speed",
    "separation",
    "travel_bars",
    "potential_collisions",  # the paper scenario's plan has conflicts
)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "missions" / "paper-scenario-1")


@pytest.fixture(scope="module")
def runs(scenario: Scenario) -> dict[str, RunRecord]:
    return {m: simulate(scenario, m) for m in ("classic", "priority")}


def test_simulated_runs_give_the_whole_report(tmp_path: Path, runs: dict[str, RunRecord]) -> None:
    """What `gcs simulate --method both --plots DIR` writes: every figure as a PNG file and
    the same image inline in one self-contained page, with the tables."""
    html_path = write_report(runs, tmp_path / "out")
    assert html_path == tmp_path / "out" / "report.html"
    page = html_path.read_text(encoding="utf-8")
    ids = set(re.findall(r'<figure id="([^"]+)">', page))
    assert ids == {f"{m}_{k}" for m in runs for k in RUN_FIGURES} | {"comparison"}
    for fig_id in ids:
        png = (tmp_path / "out" / f"{fig_id}.png").read_bytes()
        assert png.startswith(b"\x89PNG")
        match = re.search(
            rf'<figure id="{fig_id}"><img [^>]*src="data:image/png;base64,([^"]+)"', page
        )
        assert match, fig_id
        assert base64.b64decode(match.group(1)) == png  # self-contained: the same image inline
    assert 'src="http' not in page and "<script" not in page
    assert page.count("<table>") == 2 * 3 + 1  # per method: drones, potential, close; comparison
    assert "distance saved (m)" in page and "monitoring" in page
    summary = json.loads((tmp_path / "out" / "report_summary.json").read_text())
    assert set(summary["runs"]) == {"classic", "priority"}
    assert summary["runs"]["priority"] == json.loads(json.dumps(summarize(runs["priority"])))
    # every close approach of every run is listed with its pair
    for method, record in runs.items():
        for c in close_approaches(record):
            assert f"<td>{c.sysid_a}-{c.sysid_b}</td>" in page, method
    for v in summarize(runs["priority"])["vehicles"]:
        assert f"<td>{v['travel_distance_m']:.3f}</td>" in page


@pytest.mark.parametrize("method", ["classic", "priority"])
def test_simulated_run_through_a_tlog_keeps_its_metrics(
    tmp_path: Path, scenario: Scenario, runs: dict[str, RunRecord], method: str
) -> None:
    record = runs[method]
    path = tmp_path / f"{method}.tlog"
    write_record_tlog(record, path, scenario.origin, rate_hz=20.0)
    back = read_tlog(path, scenario=scenario)
    ref, got = summarize(record), summarize(back)
    assert got["collisions"] == ref["collisions"]
    assert got["min_separation_m"] == pytest.approx(ref["min_separation_m"], abs=0.02)
    for a, b in zip(ref["vehicles"], got["vehicles"], strict=True):
        assert a["sysid"] == b["sysid"] and b["arrived"]
        for key in ("real_distance_m", "travel_distance_m", "real_time_s", "travel_time_s"):
            assert b[key] == pytest.approx(a[key], rel=0.05), (a["sysid"], key)
    # close approaches are found in the log too, between the same pairs
    pairs = {(c.sysid_a, c.sysid_b) for c in close_approaches(record)}
    assert {(c.sysid_a, c.sysid_b) for c in close_approaches(back)} == pairs

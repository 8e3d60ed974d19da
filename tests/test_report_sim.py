"""Reports of `gcs simulate` runs: the whole figure set for classic + priority, and the same
run written as a MAVLink telemetry log reads back to the same metrics (within 5 %)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gcs.metrics import RunRecord, close_approaches, summarize
from gcs.report import write_report
from gcs.scenario import Scenario, load_scenario
from gcs.sim import simulate
from gcs.tlog import read_tlog, write_record_tlog

ROOT = Path(__file__).resolve().parent.parent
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
    html_path = write_report(runs, tmp_path)
    page = html_path.read_text(encoding="utf-8")
    ids = set(re.findall(r'<figure id="([^"]+)">', page))
    assert ids == {f"{m}_{k}" for m in runs for k in RUN_FIGURES} | {"comparison"}
    for fig_id in ids:
        assert (tmp_path / f"{fig_id}.png").is_file()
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

"""`gcs evaluate` end to end: the JSON-line schema, dask equals in-process, bad input exits 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.evaluate.runner import evaluate
from gcs.evaluate.runs import ROW_KEYS, SCHEMA, VEHICLE_KEYS, RunSpec


def test_json_lines_have_the_schema_and_the_table_names_each_family(tmp_path: Path) -> None:
    out = tmp_path / "runs.jsonl"
    args = ["evaluate", "-f", "crossing,streams", "-n", "4", "--seeds", "2", "-m", "priority"]
    result = CliRunner().invoke(app, [*args, "--filter", "both", "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 2 * 2 * 2  # families x filters x seeds
    for row in rows:
        assert set(row) == ROW_KEYS and row["schema"] == SCHEMA
        assert row["n"] == 4 and len(row["vehicles"]) == 4
        assert all(set(v) == VEHICLE_KEYS for v in row["vehicles"])
        assert 0.0 <= row["arrival_rate"] <= 1.0
    assert {(r["family"], r["filter"]) for r in rows} == {
        (f, x) for f in ("crossing", "streams") for x in (True, False)
    }
    assert "crossing" in result.output and "streams" in result.output


def _key(row: dict) -> tuple:
    return (row["family"], row["n"], row["seed"], row["method"], row["filter"])


def test_a_dask_local_cluster_gives_the_rows_of_the_in_process_run() -> None:
    specs = [
        RunSpec(f, 6, s, m, loss_p=0.1, latency_ticks=1)
        for f in ("crossing", "circle")
        for m in ("classic", "priority")
        for s in range(2)
    ]
    here = {_key(r): r for r in evaluate(specs, workers=1)}
    # batches of one run on two processes: a different cut of the same runs
    there = {_key(r): r for r in evaluate(specs, workers=2, batch_drones=6)}
    assert here.keys() == there.keys() and len(here) == len(specs)
    for k, a in here.items():
        b = there[k]
        assert a["collisions"] == b["collisions"] and a["arrived"] == b["arrived"]
        assert a["min_separation_m"] == pytest.approx(b["min_separation_m"], abs=1e-6)
        assert [v["arrived"] for v in a["vehicles"]] == [v["arrived"] for v in b["vehicles"]]
        for va, vb in zip(a["vehicles"], b["vehicles"], strict=True):
            if va["arrived"]:
                assert va["delay_s"] == pytest.approx(vb["delay_s"], abs=1e-6)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["-f", "spiral"], "unknown family spiral"),
        (["-n", "1"], "--sizes"),
        (["-n", "12,x"], "--sizes"),
        (["--seeds", "0"], "--seeds"),
        (["--loss", "1.5"], "--loss"),
        (["--workers", "0"], "--workers"),
        (["--scheduler", "nowhere"], "--scheduler"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], needle: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "evaluate", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert proc.stdout == ""


def test_an_existing_scheduler_by_address_runs_the_same_rows() -> None:
    from dask.distributed import LocalCluster

    specs = [RunSpec("overtaking", 4, s, "priority") for s in range(2)]
    here = {_key(r): r for r in evaluate(specs)}
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as cluster:
        there = {_key(r): r for r in evaluate(specs, scheduler=cluster.scheduler_address)}
    assert {k: r["min_separation_m"] for k, r in here.items()} == pytest.approx(
        {k: r["min_separation_m"] for k, r in there.items()}
    )


def test_the_orca_peer_flies_the_same_runs_and_prints_beside_ours(tmp_path: Path) -> None:
    pytest.importorskip("pyrvo", reason='ORCA peer needs pyrvo (pip install ".[orca]")')
    out = tmp_path / "runs.jsonl"
    args = ["evaluate", "-f", "pads,streams", "-n", "6", "--seeds", "2", "-m", "priority"]
    result = CliRunner().invoke(app, [*args, "--peer", "orca", "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    runs = {(r["family"], r["seed"], r["method"]) for r in rows}
    methods = ("priority", "orca")
    assert runs == {(f, s, m) for f in ("pads", "streams") for s in (0, 1) for m in methods}
    assert all(set(r) == ROW_KEYS for r in rows)
    assert "orca" in result.output

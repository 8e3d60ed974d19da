"""A recorded run (tlogs + summary.json) as the page's replay data, every method side by side.

Read through ``gcs.report.build.load_run`` (the same records ``gcs report`` draws), thinned to at
most ``max_frames`` per method, positions as integer centimetres like a live frame. A tlog does
not carry who yielded to whom, so a replay has no yield arrows; the per-vehicle table rows come
from summary.json when the run has one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gcs.report.build import load_run
from gcs.results.metrics import RunRecord
from gcs.scenario.errors import ScenarioError
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import Scenario
from gcs.web.encode import closest_pair, finite_or_none, scaled_ints, scene_dict


def _summary(run: Path) -> dict[str, Any]:
    path = run / "summary.json" if run.is_dir() else run.with_name("summary.json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _scenario(run: Path, summary: dict[str, Any]) -> Scenario | None:
    ref = summary.get("scenario_path")
    if not ref:
        return None
    base = run if run.is_dir() else run.parent
    for candidate in (base / str(ref), Path(str(ref))):
        if candidate.exists():
            try:
                return load_scenario(candidate)
            except ScenarioError:
                return None
    return None


def _run_data(record: RunRecord, rows: list[dict[str, Any]], max_frames: int) -> dict[str, Any]:
    step = max(1, int(np.ceil(record.t.size / max_frames)))
    ks = list(range(0, record.t.size, step))
    if ks and ks[-1] != record.t.size - 1:
        ks.append(record.t.size - 1)  # always end on the last sample: the final positions
    seps = []
    for k in ks:
        pair = closest_pair(record.p[k])
        seps.append(None if pair is None else [round(pair[0], 3), pair[1], pair[2]])
    return {
        "sysid": record.sysid.tolist(),
        "t": [round(float(record.t[k]), 3) for k in ks],
        "p": [scaled_ints(record.p[k], 100.0) for k in ks],
        "b": [scaled_ints(record.battery[k], 1.0) for k in ks],
        "sep": seps,
        "rows": finite_or_none(rows),
    }


def replay_data(
    run: str | Path,
    *,
    max_frames: int = 4000,
    tiles: str | None = None,
    scenario: Scenario | None = None,
) -> dict[str, Any]:
    """The page's whole replay: one scene and, per method flown, its thinned frames."""
    path = Path(run)
    summary = _summary(path)
    if scenario is None:
        scenario = _scenario(path, summary)
    records = load_run(path, scenario=scenario)
    first = next(iter(records.values()))
    fence = scenario.geofence if scenario is not None else None
    origin = first.extra.get("origin")
    runs_summary = summary.get("runs", {}) if isinstance(summary.get("runs"), dict) else {}
    scene = scene_dict(
        name=str(summary.get("scenario") or first.scenario),
        methods=list(records),
        sysids=first.sysid.tolist(),
        missions=first.mission,
        ranks=first.priority_rank.tolist(),
        routes=first.route,
        geofence=None if fence is None else (fence.min_xyz, fence.max_xyz),
        safe_m=first.safe_distance_m,
        collision_m=first.collision_distance_m,
        origin=None if origin is None else (origin[0], origin[1]),
        mode="replay",
        tiles=tiles,
    )
    runs = {}
    for method, record in records.items():
        rows = runs_summary.get(method, {}).get("vehicles", [])
        runs[method] = _run_data(record, rows if isinstance(rows, list) else [], max_frames)
    return {"scene": scene, "runs": runs}

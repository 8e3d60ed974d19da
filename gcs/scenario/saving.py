"""Writing a scenario back out as a directory of TOML files that ``load_scenario`` reads equal."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gcs.scenario.model import PRIORITIES_FILE, SCENARIO_FILE, Scenario


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(_toml_value(x) for x in list(value)) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def save_scenario(scenario: Scenario, out_dir: str | Path) -> Path:
    """Write ``scenario`` as a directory (scenario.toml + priorities.toml) that loads back equal.

    Routes are written out in full (route = [...]); a mission file a route came from is not kept.
    Plain ``extra`` entries other than ``law`` (e.g. a generator's seed) become comments; the
    loaded ``priorities_path`` is not kept (the copy gets its own priorities.toml).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ranks = ["[ranks]"] + [f"{json.dumps(m)} = {r}" for m, r in scenario.ranks.items()]
    (out / PRIORITIES_FILE).write_text("\n".join(ranks) + "\n", encoding="utf-8")
    o = scenario.origin
    notes = [
        f"# {k} = {_toml_value(v)}"
        for k, v in scenario.extra.items()
        if k not in ("law", "priorities_path") and isinstance(v, int | float | str | bool)
    ]
    rows = [
        *notes,
        f"name = {_toml_value(scenario.name)}",
        f"priorities = {_toml_value(PRIORITIES_FILE)}",
        "",
        "[origin]",
        f"lat_deg = {_toml_value(o.lat_deg)}",
        f"lon_deg = {_toml_value(o.lon_deg)}",
        f"alt_m = {_toml_value(o.alt_m)}",
        "",
        "[separation]",
        f"collision_distance_m = {_toml_value(scenario.collision_distance_m)}",
        f"safe_distance_m = {_toml_value(scenario.safe_distance_m)}",
    ]
    if scenario.geofence is not None:
        rows += [
            "",
            "[geofence]",
            f"min = {_toml_value(scenario.geofence.min_xyz)}",
            f"max = {_toml_value(scenario.geofence.max_xyz)}",
        ]
    law = scenario.extra.get("law")
    if law:
        rows += ["", "[law]"] + [f"{k} = {_toml_value(v)}" for k, v in law.items()]
    for v in scenario.vehicles:
        rows += [
            "",
            "[[vehicles]]",
            f"sysid = {_toml_value(v.sysid)}",
            f"mission = {_toml_value(v.mission)}",
            f"battery_pct = {_toml_value(float(v.battery_pct))}",
            f"start = {_toml_value(np.asarray(v.start, dtype=float))}",
        ]
        route = np.asarray(v.route, dtype=float)
        if route.shape[0] == 1:
            rows.append(f"target = {_toml_value(route[0])}")
        else:
            rows.append(f"route = {_toml_value(route)}")
        rows.append(f"cruise_speed_mps = {_toml_value(float(v.cruise_speed_mps))}")
    path = out / SCENARIO_FILE
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path

"""Terminal tables of run results, built from the run summaries (``gcs.results.summary_schema``).

Works on plain dicts (not on records) so `gcs simulate`, `gcs demo` and `gcs fly` print the same
tables from whatever produced the summary. Layout follows the paper: one table per method
(its Tables 1 and 4) and a classic-vs-priority comparison (its Tables 7 and 8).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from rich import box
from rich.console import Console, Group
from rich.table import Table
from rich.text import Text

from gcs.report.compare import comparison_rows

METHOD_TITLES = {"classic": "Classic flocking", "priority": "Priority flocking"}


def _num(value: Any, digits: int) -> str:
    """A number with fixed decimals; missing or non-finite values show as a dash."""
    if value is None:
        return "—"
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return f"{x:.{digits}f}" if math.isfinite(x) else "—"


def run_table(method: str, run: Mapping[str, Any], scenario: str | None = None) -> Table:
    """Per-vehicle table of one run (drone, mission, rank, battery, distances, times, avoids)."""
    title = METHOD_TITLES.get(method, method)
    if scenario:
        title += f" — {scenario}"
    table = Table(
        title=title,
        title_justify="left",
        box=box.SIMPLE_HEAD,
        padding=(0, 0),
        collapse_padding=True,
        pad_edge=False,
    )
    table.add_column("Drone", justify="right", no_wrap=True)
    table.add_column("Mission", no_wrap=True)
    table.add_column("Rank", justify="right", no_wrap=True)
    table.add_column("Battery %\nstart→end", justify="right", no_wrap=True)
    table.add_column("Real\ndist m", justify="right", no_wrap=True)
    table.add_column("Travel\ndist m", justify="right", no_wrap=True)
    table.add_column("Real\ntime s", justify="right", no_wrap=True)
    table.add_column("Travel\ntime s", justify="right", no_wrap=True)
    table.add_column("Avoids", justify="right", no_wrap=True)
    table.add_column("Arrived", justify="center", no_wrap=True)
    for v in run.get("vehicles", []):
        arrived = bool(v.get("arrived"))
        table.add_row(
            str(v.get("sysid")),
            str(v.get("mission")),
            str(v.get("priority_rank")),
            f"{_num(v.get('battery_start'), 1)}→{_num(v.get('battery_end'), 1)}",
            _num(v.get("real_distance_m"), 3),
            _num(v.get("travel_distance_m"), 3),
            _num(v.get("real_time_s"), 2),
            _num(v.get("travel_time_s"), 2),
            str(v.get("avoids")),
            Text("yes", style="green") if arrived else Text("NO", style="bold red"),
        )
    collisions = int(run.get("collisions", 0) or 0)
    table.caption = (
        f"min separation {_num(run.get('min_separation_m'), 3)} m · "
        f"collisions {collisions} · duration {_num(run.get('duration_s'), 2)} s"
    )
    table.caption_justify = "left"
    table.caption_style = "bold red" if collisions else "dim"
    return table


def _total(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [r[key] for r in rows]
    return None if any(v is None for v in values) else float(sum(values))


def _saved(value: float | None, digits: int) -> Text:
    if value is None:
        return Text("—")
    style = "green" if value > 0 else ("red" if value < 0 else "")
    return Text(f"{value:+.{digits}f}", style=style)


def comparison_table(classic: Mapping[str, Any], priority: Mapping[str, Any]) -> Table:
    """Side-by-side travel distance and time, classic vs priority, with the savings and totals."""
    rows = comparison_rows(classic.get("vehicles", []), priority.get("vehicles", []))
    table = Table(
        title="Classic vs priority (saved = classic − priority)",
        title_justify="left",
        show_footer=True,
        box=box.SIMPLE_HEAD,
        padding=(0, 0),
        collapse_padding=True,
        pad_edge=False,
    )
    keys = [
        ("classic_distance_m", "Classic\ndist m", 3),
        ("priority_distance_m", "Priority\ndist m", 3),
        ("distance_saved_m", "Distance\nsaved m", 3),
        ("classic_time_s", "Classic\ntime s", 2),
        ("priority_time_s", "Priority\ntime s", 2),
        ("time_saved_s", "Time\nsaved s", 2),
    ]
    table.add_column("Drone", justify="right", footer="Total")
    for key, header, digits in keys:
        total = _total(rows, key)
        footer = (
            _saved(total, digits)
            if key.endswith("saved_m") or key.endswith("saved_s")
            else (Text(_num(total, digits)))
        )
        table.add_column(header, justify="right", footer=footer)
    for r in rows:
        cells: list[str | Text] = [str(r["sysid"])]
        for key, _header, digits in keys:
            if "saved" in key:
                cells.append(_saved(r[key], digits))  # type: ignore[arg-type]
            else:
                cells.append(_num(r[key], digits))
        table.add_row(*cells)
    return table


def runs_renderable(runs: Mapping[str, Mapping[str, Any]], scenario: str | None = None) -> Group:
    """Every run's table, then the comparison when both classic and priority are present."""
    parts: list[Table] = [run_table(m, r, scenario) for m, r in runs.items()]
    if "classic" in runs and "priority" in runs:
        parts.append(comparison_table(runs["classic"], runs["priority"]))
    return Group(*parts)


def print_runs(
    runs: Mapping[str, Mapping[str, Any]],
    scenario: str | None = None,
    console: Console | None = None,
) -> None:
    """Print ``runs_renderable`` to ``console`` (stdout by default)."""
    (console or Console()).print(runs_renderable(runs, scenario))

"""The terminal tables from run summaries: values, savings, and runs that went wrong."""

from __future__ import annotations

from typing import Any

import pytest
from rich.console import Console

from gcs.report.compare import comparison_rows
from gcs.report.tables import print_runs


def vehicle(sysid: int, dist: float, time: float | None, arrived: bool = True) -> dict[str, Any]:
    return {
        "sysid": sysid, "mission": f"m{sysid}", "priority_rank": sysid, "battery_start": 50.0,
        "battery_end": 48.25, "real_distance_m": 3.0, "travel_distance_m": dist,
        "real_time_s": 10.0, "travel_time_s": time, "avoids": 7 * sysid, "arrived": arrived,
    }  # fmt: skip


def run(vehicles: list[dict[str, Any]], collisions: int = 0) -> dict[str, Any]:
    return {
        "vehicles": vehicles,
        "min_separation_m": 0.4321,
        "collisions": collisions,
        "duration_s": 30.0,
    }


def render(runs: dict[str, dict[str, Any]]) -> str:
    console = Console(width=100, record=True, color_system=None)
    print_runs(runs, "unit", console=console)
    return console.export_text()


def test_comparison_rows_are_classic_minus_priority_matched_by_sysid() -> None:
    classic = run([vehicle(1, 4.6412, 21.5), vehicle(2, 3.5622, 14.8)])
    priority = run([vehicle(2, 3.4022, 12.9), vehicle(1, 4.4212, 17.5)])  # other order
    rows = comparison_rows(classic["vehicles"], priority["vehicles"])
    assert [r["sysid"] for r in rows] == [1, 2]
    assert rows[0]["distance_saved_m"] == pytest.approx(0.22)
    assert rows[0]["time_saved_s"] == pytest.approx(4.0)
    assert rows[1]["distance_saved_m"] == pytest.approx(0.16)
    assert rows[1]["time_saved_s"] == pytest.approx(1.9)


def test_tables_show_values_totals_and_failures() -> None:
    classic = run([vehicle(1, 4.6412, 21.5), vehicle(2, 3.5622, None, arrived=False)], collisions=2)
    priority = run([vehicle(1, 4.4212, 17.5), vehicle(2, 3.4022, 12.9)])
    text = render({"classic": classic, "priority": priority})
    assert "Classic flocking — unit" in text and "Priority flocking — unit" in text
    assert "50.0→48.2" in text  # battery start → end
    assert "4.641" in text and "21.50" in text and "NO" in text
    assert "collisions 2" in text and "collisions 0" in text and "min separation 0.432 m" in text
    total_line = next(line for line in text.splitlines() if line.strip().startswith("Total"))
    assert "8.203" in total_line and "7.823" in total_line and "+0.380" in total_line
    assert "—" in total_line  # drone 2's classic time is unknown, so no time total
    # the per-drone saved time of the drone that did not arrive is a dash, not a number
    row2 = [line for line in text.splitlines() if line.strip().startswith("2 ")][-1]
    assert "+0.160" in row2 and "—" in row2


def test_single_method_has_no_comparison() -> None:
    text = render({"priority": run([vehicle(1, 3.0, 10.0)])})
    assert "Priority flocking" in text and "Classic vs priority" not in text

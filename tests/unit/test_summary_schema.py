"""Real run summaries hold exactly the keys ``gcs.results.summary_schema`` promises."""

from __future__ import annotations

from pathlib import Path
from typing import Any, get_type_hints

from gcs.offline import simulate
from gcs.results.jsonable import jsonable
from gcs.results.metrics import summarize
from gcs.results.summary_schema import RunSummary, VehicleSummary
from gcs.scenario.loading import load_scenario

PAPER = Path(__file__).resolve().parents[2] / "missions" / "paper-scenario-1"


def _keys_fit(obj: dict[str, Any], schema: type) -> list[str]:
    required = set(schema.__required_keys__)  # type: ignore[attr-defined]
    known = required | set(schema.__optional_keys__)  # type: ignore[attr-defined]
    return [f"missing {k}" for k in required - obj.keys()] + [
        f"undeclared {k}" for k in obj.keys() - known
    ]


def test_an_offline_run_summary_has_the_declared_layout() -> None:
    summary = jsonable(summarize(simulate(load_scenario(PAPER), "priority")))
    assert _keys_fit(summary, RunSummary) == []
    assert summary["vehicles"], "the paper scenario has five vehicles"
    for row in summary["vehicles"]:
        assert _keys_fit(row, VehicleSummary) == []
        assert row["arrived"] is True and isinstance(row["travel_time_s"], float)


def test_every_declared_field_has_a_type() -> None:
    for schema in (RunSummary, VehicleSummary):
        assert set(get_type_hints(schema)) == set(schema.__annotations__)

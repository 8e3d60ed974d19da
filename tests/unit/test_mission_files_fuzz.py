"""Property-based: whatever the bytes of a .plan or .waypoints file, the parser either gives
valid mission items or raises its own one-line ``ScenarioError`` — never another exception."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.scenario.errors import ScenarioError
from gcs.scenario.mission_items import (
    FENCE_COMMANDS,
    FLOAT32_MAX,
    GLOBAL_FRAMES,
    INT32_MAX,
    INT32_MIN,
    KNOWN_FRAMES,
    MAV_CMD_NAMES,
    MissionPlan,
)
from gcs.scenario.plan_format import parse_plan
from gcs.scenario.waypoints_format import format_waypoints, parse_waypoints

ROOT = Path(__file__).resolve().parents[2]
PLAN_DOC = json.loads((ROOT / "missions" / "examples" / "survey-square.plan").read_text())
WPL_LINES = (ROOT / "missions" / "examples" / "survey-square.waypoints").read_text().splitlines()

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def assert_valid(plan: MissionPlan) -> None:
    """Everything a parsed plan holds can be sent as MISSION_ITEM_INT and means something."""
    for kind, items, mission_type in (
        ("mission", plan.items, 0),
        ("fence", plan.fence, 1),
        ("rally", plan.rally, 2),
    ):
        assert [it.seq for it in items] == list(range(len(items))), kind
        for it in items:
            assert it.mission_type == mission_type
            assert it.command in MAV_CMD_NAMES and it.frame in KNOWN_FRAMES
            if mission_type == 1:
                assert it.command in FENCE_COMMANDS
            for v in (it.param1, it.param2, it.param3, it.param4, it.z):
                assert math.isnan(v) or abs(v) <= FLOAT32_MAX  # float32, never inf
            assert INT32_MIN <= it.x <= INT32_MAX and INT32_MIN <= it.y <= INT32_MAX
            if it.frame in GLOBAL_FRAMES:
                assert abs(it.x) <= 900_000_000 and abs(it.y) <= 1_800_000_000
            assert it.current in (0, 1) and it.autocontinue in (0, 1)
    if plan.home is not None:
        lat, lon, alt = plan.home
        assert abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt)


def check(parse: Any, text: str) -> MissionPlan | None:
    """Parse ``text``: a valid plan or a one-line ScenarioError naming the file, nothing else
    (no other exception, no numpy overflow warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            plan = parse(text, "fuzz.x")
        except ScenarioError as exc:
            msg = str(exc)
            assert msg.startswith("fuzz.x") and "\n" not in msg and len(msg) < 300, msg
            return None
    assert_valid(plan)
    return plan


# --- .waypoints ----------------------------------------------------------------------------

NUMBER_TEXT = st.one_of(
    st.integers(-(10**12), 10**12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(
        [
            "nan",
            "inf",
            "-inf",
            "1e39",
            "-3.5e38",
            "3.4028235e38",
            "0",
            "-0",
            "",
            "9" * 5000,
            "1" * 400,
            "0x10",
            "1_000",
            "47.3977420",
            "8.5455940",
            "91",
            "-181",
            "16",
            "22",
            "21",
            "178",
            "5001",
            "2",
            "3",
            "0.5",
            "1e-50",
        ]
    ),
    st.text(max_size=8),
)


@st.composite
def waypoint_lines(draw: st.DrawFn) -> str:
    """Mostly well-formed QGC WPL 110 rows with some fields replaced by odd values."""
    rows = [WPL_LINES[0]]
    base = [line.split("\t") for line in WPL_LINES[1:]]
    for cols in draw(st.lists(st.sampled_from(base), min_size=0, max_size=6)):
        cols = list(cols)
        for k in draw(st.lists(st.integers(0, 11), max_size=4)):
            cols[k] = draw(NUMBER_TEXT)
        if draw(st.booleans()):
            cols = cols[: draw(st.integers(0, 12))]
        rows.append("\t".join(cols))
    return "\n".join(rows)


@SETTINGS
@given(st.text())
def test_any_text_as_waypoints(text: str) -> None:
    check(parse_waypoints, text)


@SETTINGS
@given(waypoint_lines())
def test_mutated_waypoints_parse_valid_or_raise_scenario_error(text: str) -> None:
    plan = check(parse_waypoints, text)
    if plan is not None:  # and what parses writes back to the same items
        again = parse_waypoints(format_waypoints(plan), "again")
        assert len(again.nav_items) == len(plan.nav_items)
        for a, b in zip(again.nav_items, plan.nav_items, strict=True):
            assert [d for d in a.differences(b) if not d.startswith("seq:")] == []


# --- .plan ---------------------------------------------------------------------------------

JSON_LEAF = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([1e39, -1e39, 3.4e38, 91.0, -181.0, 0, 16, 22, 21, 5001, 2, 3]),
    st.text(max_size=10),
)
JSON_VALUE = st.recursive(
    JSON_LEAF,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=20,
)


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every place inside the example plan a value can be replaced."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


PLAN_PATHS = _paths(PLAN_DOC)


def _replaced(doc: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    if not isinstance(doc, list | dict):
        raise TypeError("an earlier edit replaced this container")
    copy = list(doc) if isinstance(doc, list) else dict(doc)
    copy[path[0]] = _replaced(doc[path[0]], path[1:], value)
    return copy


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(PLAN_PATHS), JSON_VALUE), min_size=1, max_size=4))
def test_mutated_plan_parses_valid_or_raises_scenario_error(edits: list[tuple]) -> None:
    doc: Any = PLAN_DOC
    for path, value in edits:
        try:
            doc = _replaced(doc, path, value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed that place
    check(parse_plan, json.dumps(doc))


@SETTINGS
@given(st.text())
def test_any_text_as_plan(text: str) -> None:
    check(parse_plan, text)


@SETTINGS
@given(st.integers(1, 3000), st.sampled_from(["[", '{"a":', '[{"b":']))
def test_nesting_depth_never_escapes(depth: int, opener: str) -> None:
    check(parse_plan, opener * depth)


@pytest.mark.parametrize("digits", [310, 400, 401, 5000])  # 7e309 is beyond any float
def test_long_integer_is_named_by_its_field(digits: int) -> None:
    text = json.dumps(PLAN_DOC).replace('"cruiseSpeed": 3.0', f'"cruiseSpeed": {"7" * digits}')
    with pytest.raises(ScenarioError, match=r"mission\.cruiseSpeed"):
        parse_plan(text, "long.plan")

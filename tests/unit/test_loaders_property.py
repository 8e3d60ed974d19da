"""Property tests of the scenario and priority loaders: whatever the file holds, it either loads
or raises ``ScenarioError`` with a one-line message; never another exception.

Two kinds of input: random TOML-ish text, and the paper scenario with some values replaced by
extremes, NaN, infinities, huge integers, wrong types, or deleted. A scenario that does load
must also give a law and a bounded offline run time.
"""

from __future__ import annotations

import copy
import json
import math
import re
import shutil
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from gcs.scenario.errors import ScenarioError
from gcs.scenario.law import law_config
from gcs.scenario.loading import load_priorities, load_scenario
from gcs.scenario.model import MAX_RUN_S, time_budget_s

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
PAPER_SCENARIO = tomllib.loads((PAPER / "scenario.toml").read_text())
PAPER_RANKS = tomllib.loads((PAPER / "priorities.toml").read_text())

SETTINGS = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
DELETE = object()  # a replacement that removes the key


# --- writing TOML (tomllib only reads) --------------------------------------------------------

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict[str, Any]) -> str:
    """Top-level tables as [headers], arrays of tables as [[headers]], the rest inline."""
    plain = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not _is_table(v)]
    rows = plain
    for k, v in data.items():
        if isinstance(v, dict):
            rows += ["", f"[{_key(k)}]"] + [f"{_key(a)} = {_value(b)}" for a, b in v.items()]
        elif _is_table(v):
            for item in v:
                rows += ["", f"[[{_key(k)}]]"]
                rows += [f"{_key(a)} = {_value(b)}" for a, b in item.items()]
    return "\n".join(rows) + "\n"


def _is_table(v: Any) -> bool:
    return isinstance(v, dict) or (
        isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)
    )


def test_writer_round_trips_the_paper_scenario() -> None:
    assert tomllib.loads(to_toml(PAPER_SCENARIO)) == PAPER_SCENARIO
    assert tomllib.loads(to_toml(PAPER_RANKS)) == PAPER_RANKS


# --- the property ------------------------------------------------------------------------------


def assert_loads_or_one_line_error(directory: Path) -> None:
    try:
        scenario = load_scenario(directory)
    except ScenarioError as exc:
        message = str(exc)
        assert message and "\n" not in message and "\r" not in message, repr(message)
        event("refused")
        return
    event("loaded")
    law_config(scenario)  # a loaded scenario is flyable: its law is valid ...
    assert 0 < time_budget_s(scenario) <= MAX_RUN_S  # ... and its offline run is bounded


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("prop") / "scn"
    shutil.copytree(PAPER, d)
    return d


TOKENS = [
    *"[]{}=,.\"'#\n \t-+_0123456789eE",
    "nan",
    "inf",
    "true",
    "vehicles",
    "origin",
    "sysid",
    "start",
    "ranks",
    "lat_deg",
    "cruise_speed_mps",
    "\x00",
    "é",
    "\\u",
]
PAPER_TEXT = (PAPER / "scenario.toml").read_text()


@st.composite
def _spliced_paper(draw: st.DrawFn) -> str:
    """The paper scenario's text with a few random cuts and token insertions."""
    text = PAPER_TEXT
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(text)))
        cut = draw(st.integers(0, 12))
        text = (
            text[:at]
            + "".join(draw(st.lists(st.sampled_from(TOKENS), max_size=4)))
            + text[at + cut :]
        )
    return text


TOML_ISH = st.one_of(
    st.lists(st.sampled_from(TOKENS), max_size=80).map("".join),
    _spliced_paper(),
)  # fmt: skip


@SETTINGS
@given(text=TOML_ISH)
def test_random_text_scenario(workdir: Path, text: str) -> None:
    (workdir / "scenario.toml").write_text(text, encoding="utf-8")
    assert_loads_or_one_line_error(workdir)


@SETTINGS
@given(text=TOML_ISH)
def test_random_text_priorities(workdir: Path, text: str) -> None:
    path = workdir / "random-priorities.toml"
    path.write_text(text, encoding="utf-8")
    try:
        ranks = load_priorities(path)
    except ScenarioError as exc:
        assert "\n" not in str(exc)
        return
    assert ranks and all(isinstance(r, int) and r >= 1 for r in ranks.values())


# values that stress range checks, float conversion and types
EXTREME_FLOATS = st.sampled_from(
    [0.0, -0.0, 1e-308, 5e-324, -1e-9, 1e-9, 1e6, 1e300, -1e300, 1.7976931348623157e308,
     math.nan, math.inf, -math.inf]
)  # fmt: skip
HUGE_INTS = st.sampled_from([0, -1, 1, 255, 256, 2**31, 2**63 - 1, -(2**63), 10**30])
REPLACEMENTS = st.one_of(
    EXTREME_FLOATS,
    HUGE_INTS,
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=8),
    st.booleans(),
    st.just(DELETE),
    st.just([]),
    st.just({}),
    st.lists(st.one_of(EXTREME_FLOATS, HUGE_INTS, st.floats()), min_size=0, max_size=4),
    st.lists(st.lists(EXTREME_FLOATS, min_size=3, max_size=3), min_size=1, max_size=3),
    st.dictionaries(st.sampled_from(["a", "x", "ranks"]), EXTREME_FLOATS, max_size=2),
)


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key/index path in a parsed TOML document (tables, arrays and leaves)."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


SCENARIO_PATHS = [
    *_paths(PAPER_SCENARIO),
    ("vehicles", 0, "route"),
    ("vehicles", 1, "route_file"),
    ("law", "v_max"),
    ("law",),
    ("geofence",),
    ("ranks",),
]
RANK_PATHS = [*_paths(PAPER_RANKS), ("ranks", "new-mission")]


def _apply(doc: dict, path: tuple, value: Any) -> None:
    node: Any = doc
    for part in path[:-1]:
        if isinstance(node, dict) and isinstance(part, str):
            node = node.setdefault(part, {})
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
        else:
            return  # an earlier edit changed the shape; nothing to edit here
    last = path[-1]
    if isinstance(node, dict) and not isinstance(last, str):
        return
    if isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int)):
        if isinstance(node, list) and last >= len(node):
            return
        if value is DELETE:
            if isinstance(node, list) or last in node:
                del node[last]
        else:
            node[last] = copy.deepcopy(value)  # a drawn value may be applied twice


def _copy(doc: Any) -> Any:
    return json.loads(json.dumps(doc))


@SETTINGS
@given(
    edits=st.lists(st.tuples(st.sampled_from(SCENARIO_PATHS), REPLACEMENTS), min_size=1,
                   max_size=3),
    rank_edits=st.lists(st.tuples(st.sampled_from(RANK_PATHS), REPLACEMENTS), max_size=2),
)  # fmt: skip
def test_paper_scenario_with_bad_values(
    workdir: Path, edits: list[tuple[tuple, Any]], rank_edits: list[tuple[tuple, Any]]
) -> None:
    doc, ranks = _copy(PAPER_SCENARIO), _copy(PAPER_RANKS)
    for path, value in edits:
        _apply(doc, path, value)
    for path, value in rank_edits:
        _apply(ranks, path, value)
    (workdir / "scenario.toml").write_text(to_toml(doc), encoding="utf-8")
    (workdir / "priorities.toml").write_text(to_toml(ranks), encoding="utf-8")
    assert_loads_or_one_line_error(workdir)


FILE_NAMES = st.one_of(
    st.text(max_size=20),
    st.sampled_from([".", "..", "/", "priorities.toml", "scenario.toml", "/dev/null",
                     "nope.plan", "x.waypoints", "\x00", "a\x00.plan", "a" * 300]),
)  # fmt: skip


@SETTINGS
@given(
    where=st.sampled_from(["priorities", "route_file", "geofence"]),
    name=FILE_NAMES,
    vehicle=st.integers(0, 4),
)
def test_paper_scenario_with_odd_file_names(
    workdir: Path, where: str, name: str, vehicle: int
) -> None:
    """Files a scenario names (priority file, mission route, .plan fence) that are missing,
    directories, of the wrong kind, or not even valid names."""
    doc = _copy(PAPER_SCENARIO)
    if where == "priorities":
        doc["priorities"] = name
    elif where == "route_file":
        del doc["vehicles"][vehicle]["target"]
        doc["vehicles"][vehicle]["route_file"] = name
    else:
        doc["geofence"] = {"plan": name, "min_z": 0.0, "max_z": 5.0}
    (workdir / "scenario.toml").write_text(to_toml(doc), encoding="utf-8")
    (workdir / "priorities.toml").write_text(to_toml(PAPER_RANKS), encoding="utf-8")
    assert_loads_or_one_line_error(workdir)

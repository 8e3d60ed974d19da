"""QGroundControl .plan and QGC WPL 110 .waypoints: round trips, examples, refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.frames import Origin
from gcs.scenario.errors import ScenarioError
from gcs.scenario.mission_files import load_mission, save_mission
from gcs.scenario.mission_items import MissionItem
from gcs.scenario.plan_format import format_plan, parse_plan
from gcs.scenario.routes import mission_route_enu
from gcs.scenario.waypoints_format import format_waypoints, parse_waypoints

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "missions" / "examples"
PAPER = ROOT / "missions" / "paper-scenario-1"
ORIGIN = Origin(47.397742, 8.545594, 488.0)


def test_example_plan_loads_with_fence_rally_and_speed() -> None:
    plan = load_mission(EXAMPLES / "survey-square.plan")
    commands = [it.command for it in plan.items]
    assert commands == [22, 178, 16, 16, 16, 16, 16, 20]
    assert [it.seq for it in plan.items] == list(range(8))
    takeoff = plan.items[0]
    assert takeoff.frame == 3 and takeoff.z == 10.0 and math.isnan(takeoff.param4)
    assert takeoff.x == 473977420 and takeoff.y == 85455940  # degE7, as MISSION_ITEM_INT
    assert plan.items[1].param2 == 3.0  # DO_CHANGE_SPEED to 3 m/s
    assert len(plan.fence) == 4 and all(it.mission_type == 1 for it in plan.fence)
    assert len(plan.rally) == 1 and plan.rally[0].mission_type == 2
    assert plan.home == pytest.approx((47.397742, 8.545594, 488.0))
    assert plan.cruise_speed_mps == 3.0


def test_example_waypoints_match_the_plan() -> None:
    wp = load_mission(EXAMPLES / "survey-square.waypoints")
    plan = load_mission(EXAMPLES / "survey-square.plan")
    assert wp.home_is_item0 and wp.items[0].current == 1
    assert len(wp.items) == len(plan.items) + 1
    for a, b in zip(wp.nav_items, plan.items, strict=True):
        assert a.differences(b) == [f"seq: {b.seq + 1!r} != {b.seq!r}"]
    start = np.zeros(3)
    np.testing.assert_allclose(
        mission_route_enu(wp, ORIGIN, start), mission_route_enu(plan, ORIGIN, start), atol=1e-9
    )


@pytest.mark.parametrize("suffix", ["plan", "waypoints"])
def test_parse_write_parse_round_trip(tmp_path: Path, suffix: str) -> None:
    first = load_mission(EXAMPLES / f"survey-square.{suffix}")
    out = tmp_path / f"again.{suffix}"
    save_mission(first, out)
    second = load_mission(out)
    assert second == first
    assert [a.differences(b) for a, b in zip(first.items, second.items, strict=True)] == [[]] * len(
        first.items
    )
    # and writing again gives the identical text (stable formatting)
    text = out.read_text()
    save_mission(second, out)
    assert out.read_text() == text


def test_round_trip_keeps_odd_values_exact() -> None:
    """float32 params, negative coordinates, local frames and NaN survive both formats."""
    items = [
        MissionItem(seq=0, frame=0, command=16, current=1, x=-338567123, y=1512137456, z=12.3),
        MissionItem(
            seq=1, frame=3, command=16, param1=2.5, param2=0.1, x=-338567999, y=1512130001, z=7.7
        ),
        MissionItem(
            seq=2,
            frame=6,
            command=19,
            param1=30,
            param3=-5.25,
            param4=math.nan,
            x=-338560000,
            y=1512139999,
            z=0.01,
        ),
        MissionItem(seq=3, frame=2, command=178, param1=1, param2=4.2, param3=-1),
        MissionItem(seq=4, frame=1, command=16, x=123456, y=-7890, z=-3.5),
        MissionItem(seq=5, frame=3, command=21, autocontinue=0),
    ]
    from gcs.scenario.mission_items import MissionPlan

    plan = MissionPlan(items=items, home=(-33.8567123, 151.2137456, 12.3), home_is_item0=True)
    wp = parse_waypoints(format_waypoints(plan), "x.waypoints")
    assert wp.items == items
    back = parse_plan(format_plan(wp), "x.plan")
    assert [it.differences(b) for it, b in zip(back.items, items[1:], strict=True)] == [
        ["seq: 0 != 1"],
        ["seq: 1 != 2"],
        ["seq: 2 != 3"],
        ["seq: 3 != 4"],
        ["seq: 4 != 5"],
    ]
    assert items[1].param2 == pytest.approx(0.1, rel=1e-7) and items[1].param2 != 0.1  # float32


def test_relative_vs_amsl_frames_in_route() -> None:
    """The same place given as relative 10 m and as AMSL 498 m (home 488) is the same point."""
    x, y = 473978319, 85457269
    rel = MissionItem(seq=0, frame=3, command=16, x=x, y=y, z=10.0)
    amsl = MissionItem(seq=1, frame=0, command=16, x=x + 900, y=y, z=498.0)
    from gcs.scenario.mission_items import MissionPlan

    plan = MissionPlan(items=[rel, amsl], home=(47.397742, 8.545594, 488.0))
    route = mission_route_enu(plan, Origin(47.397742, 8.545594, 480.0), np.zeros(3))
    assert route[0][2] == pytest.approx(18.0)  # 10 m above a home 8 m above the origin
    assert route[1][2] == pytest.approx(18.0)
    assert route[1][1] - route[0][1] == pytest.approx(10.0, abs=0.01)  # 900e-7 deg north ~ 10 m


# --- refusals: one line, naming file and line/item, and exit 2 through the CLI --------------

WPL_OK = "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.3977420\t8.5455940\t488\t1\n"
WPL_ROW = "1\t0\t3\t16\t0\t0\t0\t0\t47.3978\t8.5457\t10\t1\n"

WAYPOINT_MISTAKES = [
    ("wrong version line", "QGC WPL 100\n" + WPL_ROW, "line 1: expected 'QGC WPL 110'"),
    ("empty file", "", "line 1: expected 'QGC WPL 110'"),
    (
        "unknown command",
        WPL_OK + WPL_ROW.replace("\t16\t", "\t999\t"),
        "line 3: unknown MAV_CMD 999",
    ),
    (
        "unknown frame",
        WPL_OK + WPL_ROW.replace("1\t0\t3", "1\t0\t42"),
        "line 3: unknown MAV_FRAME 42",
    ),
    (
        "missing coordinates",
        WPL_OK + WPL_ROW.replace("47.3978\t8.5457", "0\t0"),
        "line 3: NAV_WAYPOINT has no coordinates",
    ),
    (
        "nan coordinates",
        WPL_OK + WPL_ROW.replace("47.3978", "nan"),
        "line 3: NAV_WAYPOINT has no coordinates",
    ),
    (
        "wrong field count",
        WPL_OK + "1\t0\t3\t16\t0\t0\t0\t0\t47.3978\t10\t1\n",
        "line 3: expected 12 fields, found 11",
    ),
    (
        "not a number",
        WPL_OK + WPL_ROW.replace("47.3978", "north"),
        "line 3: params and coordinates must be numbers",
    ),
    ("seq gap", WPL_OK + WPL_ROW.replace("1\t0\t3", "5\t0\t3"), "line 3: seq 5, expected 1"),
    ("latitude out of range", WPL_OK + WPL_ROW.replace("47.3978", "97.3978"), "line 3: latitude"),
]


@pytest.mark.parametrize(
    ("what", "text", "expected"), WAYPOINT_MISTAKES, ids=[m[0] for m in WAYPOINT_MISTAKES]
)
def test_malformed_waypoints(tmp_path: Path, what: str, text: str, expected: str) -> None:
    f = tmp_path / "bad.waypoints"
    f.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_mission(f)
    message = str(err.value)
    assert message.startswith(f"{f}: ") and expected in message and "\n" not in message


def _plan_doc() -> dict:
    return json.loads((EXAMPLES / "survey-square.plan").read_text())


def _mutations() -> list[tuple[str, object, str]]:
    def survey(doc: dict) -> None:
        doc["mission"]["items"][3] = {"type": "ComplexItem", "complexItemType": "survey"}

    def unknown_cmd(doc: dict) -> None:
        doc["mission"]["items"][2]["command"] = 4242

    def no_coords(doc: dict) -> None:
        doc["mission"]["items"][4]["params"][4] = None

    def short_params(doc: dict) -> None:
        doc["mission"]["items"][5]["params"] = [0, 0, 0]

    def file_version(doc: dict) -> None:
        doc["version"] = 3

    def mission_version(doc: dict) -> None:
        doc["mission"]["version"] = 7

    def file_type(doc: dict) -> None:
        doc["fileType"] = "Mission"

    def no_items(doc: dict) -> None:
        del doc["mission"]["items"]

    def string_param(doc: dict) -> None:
        doc["mission"]["items"][2]["params"][6] = "ten"

    def bad_fence(doc: dict) -> None:
        doc["geoFence"]["polygons"][0]["polygon"] = [[47.39, 8.54]]

    return [
        ("ComplexItem", survey, "mission.items[3]: ComplexItem 'survey' is not supported"),
        ("unknown command", unknown_cmd, "mission.items[2]: unknown MAV_CMD 4242"),
        ("missing coordinates", no_coords, "mission.items[4]: NAV_WAYPOINT has no coordinates"),
        ("params count", short_params, "mission.items[5]: params: expected a list of 7 values"),
        ("file version", file_version, "version: expected 1, found 3"),
        ("mission version", mission_version, "mission.version: expected 2, found 7"),
        ("file type", file_type, 'fileType: expected "Plan"'),
        ("no items", no_items, "mission.items: missing or not a list"),
        ("string param", string_param, "mission.items[2]: params[6]: expected a number"),
        ("fence polygon", bad_fence, "geoFence.polygons[0].polygon: need >= 3 points"),
    ]


@pytest.mark.parametrize(
    ("what", "mutate", "expected"), _mutations(), ids=[m[0] for m in _mutations()]
)
def test_malformed_plan(tmp_path: Path, what: str, mutate, expected: str) -> None:
    doc = _plan_doc()
    mutate(doc)
    f = tmp_path / "bad.plan"
    f.write_text(json.dumps(doc, indent=2))
    with pytest.raises(ScenarioError) as err:
        load_mission(f)
    message = str(err.value)
    assert message.startswith(f"{f}: ") and expected in message and "\n" not in message


def test_bad_json_names_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.plan"
    text = (EXAMPLES / "survey-square.plan").read_text().splitlines()
    text[20] = text[20] + ","  # a stray comma
    f.write_text("\n".join(text))
    with pytest.raises(ScenarioError, match=r"bad\.plan: line 2[12]: invalid JSON"):
        load_mission(f)


@pytest.mark.parametrize(
    ("suffix", "text", "expected"),
    [
        ("plan", "{ not json", "invalid JSON"),
        ("waypoints", "QGC WPL 120\n", "expected 'QGC WPL 110'"),
        ("waypoints", WPL_OK + WPL_ROW.replace("\t16\t", "\t77\t"), "unknown MAV_CMD 77"),
        ("waypoints", WPL_OK + WPL_ROW.replace("47.3978\t8.5457", "0\t0"), "no coordinates"),
    ],
)
def test_malformed_route_file_exits_2_through_cli(
    tmp_path: Path, suffix: str, text: str, expected: str
) -> None:
    """A scenario whose vehicle route comes from a broken mission file: exit 2, one line."""
    (tmp_path / f"r.{suffix}").write_text(text)
    scn = (PAPER / "scenario.toml").read_text()
    scn = scn.replace(
        'priorities = "priorities.toml"', f'priorities = "{PAPER / "priorities.toml"}"'
    )
    scn = scn.replace("target = [3.0, 4.0, 0.0]", f"route_file = 'r.{suffix}'")
    (tmp_path / "scenario.toml").write_text(scn)
    result = CliRunner().invoke(app, ["simulate", str(tmp_path), "--json"])
    assert result.exit_code == 2 and result.stdout == ""
    line = result.stderr.strip()
    assert "\n" not in line and str(tmp_path / f"r.{suffix}") in line and expected in line


def test_route_refuses_terrain_frames_and_fence_refuses_exclusions(tmp_path: Path) -> None:
    from gcs.scenario.routes import fence_bounds_enu

    doc = _plan_doc()
    doc["mission"]["items"][2]["frame"] = 10  # GLOBAL_TERRAIN_ALT: needs a terrain model
    doc["geoFence"]["polygons"][0]["inclusion"] = False
    f = tmp_path / "t.plan"
    f.write_text(json.dumps(doc))
    plan = load_mission(f)
    with pytest.raises(ScenarioError, match=r"t\.plan: item 2: terrain-relative altitude"):
        mission_route_enu(plan, ORIGIN, np.zeros(3))
    with pytest.raises(
        ScenarioError, match=r"t\.plan: geoFence: exclusion zones are not supported"
    ):
        fence_bounds_enu(plan, ORIGIN)

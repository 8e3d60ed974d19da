"""Scenario and priority files: what loads, and how each kind of mistake is reported."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.scenario.errors import ScenarioError
from gcs.scenario.loading import load_priorities, load_scenario
from gcs.scenario.mission_files import load_mission
from gcs.scenario.model import scenarios_equal
from gcs.scenario.routes import mission_route_enu
from gcs.scenario.saving import save_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
EXAMPLES = ROOT / "missions" / "examples"


@pytest.fixture
def paper_copy(tmp_path: Path) -> Path:
    """A private copy of the paper scenario that a test may break."""
    dest = tmp_path / "scn"
    shutil.copytree(PAPER, dest)
    return dest


def edit(path: Path, old: str, new: str, count: int = 1) -> None:
    text = path.read_text()
    assert old in text, f"test setup: {old!r} not in {path}"
    path.write_text(text.replace(old, new, count))


def line_of(path: Path, needle: str, occurrence: int = 1) -> int:
    """1-based line number of the n-th line containing ``needle``."""
    seen = 0
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if needle in line:
            seen += 1
            if seen == occurrence:
                return i
    raise AssertionError(f"{needle!r} not found")


def run_simulate_bad(target: Path) -> str:
    """Run `gcs simulate` on a broken scenario: it must exit 2 with one line on stderr."""
    result = CliRunner().invoke(app, ["simulate", str(target), "--method", "both", "--json"])
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    assert result.stdout == ""  # nothing on stdout, in particular no JSON
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


# --- what loads ----------------------------------------------------------------------------


def test_paper_scenario_loads_as_designed() -> None:
    s = load_scenario(PAPER)
    assert s.name == "paper-scenario-1"
    assert [v.sysid for v in s.vehicles] == [1, 2, 3, 4, 5]
    assert s.rank_of("water") == 1 and s.rank_of("medicine") == 2 and s.rank_of("food") == 3
    # The reconstruction's straight-line lengths are the paper's real distances.
    real = [round(v.real_distance_m, 4) for v in s.vehicles]
    assert real == [4.3012, 3.0822, 3.2016, 5.0249, 4.3012]
    real_time = [round(v.real_time_s, 2) for v in s.vehicles]
    assert real_time == [17.03, 11.69, 13.90, 21.30, 13.51]
    np.testing.assert_array_equal(s.vehicles[0].start, [1.5, 0.0, 0.5])
    np.testing.assert_array_equal(s.vehicles[0].target, [3.0, 4.0, 0.0])
    assert s.collision_distance_m < s.safe_distance_m


def test_file_path_and_directory_path_give_same_scenario() -> None:
    assert scenarios_equal(load_scenario(PAPER), load_scenario(PAPER / "scenario.toml"))


def test_route_inline_ranks_geofence_and_law_pass_through(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(
        """
name = "routes"
[ranks]
survey = 2
rescue = 1
[origin]
lat_deg = 47.0
lon_deg = 8.0
alt_m = 400.0
[separation]
collision_distance_m = 0.3
safe_distance_m = 1.0
[geofence]
min = [-10.0, -10.0, 0.0]
max = [10.0, 10.0, 5.0]
[law]
k1 = 0.8
alt_max = 4.5
[[vehicles]]
sysid = 7
mission = "survey"
battery_pct = 55
start = [0, 0, 1]
route = [[5, 0, 1], [5, 5, 1], [0, 5, 0]]
cruise_speed_mps = 1.5
"""
    )
    s = load_scenario(f)
    assert s.name == "routes" and s.ranks == {"survey": 2, "rescue": 1}
    assert "priorities_path" not in s.extra  # inline ranks: no file to reload
    v = s.vehicles[0]
    assert v.route.shape == (3, 3)
    assert v.real_distance_m == pytest.approx(5 + 5 + np.hypot(5, 1))
    assert s.extra["law"] == {"k1": 0.8, "alt_max": 4.5}
    assert s.geofence is not None
    np.testing.assert_array_equal(s.geofence.max_xyz, [10, 10, 5])


def test_route_file_from_plan_and_waypoints_agree(tmp_path: Path) -> None:
    for suffix in ("plan", "waypoints"):
        shutil.copy(EXAMPLES / f"survey-square.{suffix}", tmp_path / f"m.{suffix}")
    text = (PAPER / "scenario.toml").read_text().split("[[vehicles]]")[0]
    text = text.replace(
        'priorities = "priorities.toml"', f'priorities = "{PAPER / "priorities.toml"}"'
    )
    text += "[geofence]\nplan = 'm.plan'\nmin_z = -1.0\nmax_z = 20.0\n"
    for sysid, suffix in ((1, "plan"), (2, "waypoints")):
        text += (
            f"[[vehicles]]\nsysid = {sysid}\nmission = 'water'\nbattery_pct = 50.0\n"
            f"start = [0.0, 0.0, 0.0]\nroute_file = 'm.{suffix}'\ncruise_speed_mps = 3.0\n"
        )
    (tmp_path / "scenario.toml").write_text(text)
    s = load_scenario(tmp_path)
    a, b = s.vehicles[0].route, s.vehicles[1].route
    np.testing.assert_allclose(a, b, atol=1e-9)
    # take-off to 10 m above home, a 20 m square at 10 m, return home and land
    assert a[0] == pytest.approx([0.0, 0.0, 10.0], abs=0.01)
    np.testing.assert_allclose(a[1:6, 2], 10.0, atol=1e-6)
    assert a[-1] == pytest.approx([0.0, 0.0, 0.0], abs=0.01)
    assert s.vehicles[0].real_distance_m == pytest.approx(10 + 20 * np.sqrt(2) + 80 + 10, rel=1e-3)
    # the .plan's inclusion polygon (-10..50 m) became the horizontal geofence box
    assert s.geofence is not None
    np.testing.assert_allclose(s.geofence.min_xyz, [-10, -10, -1], atol=0.01)
    np.testing.assert_allclose(s.geofence.max_xyz, [50, 50, 20], atol=0.01)


def test_relative_altitude_is_above_home_not_origin(tmp_path: Path) -> None:
    """A plan whose home sits 12 m above the scenario origin: relative 10 m -> 22 m in ENU."""
    plan = load_mission(EXAMPLES / "survey-square.plan")
    lat, lon, _alt = plan.home
    plan.home = (lat, lon, 500.0)
    from gcs.frames import Origin

    route = mission_route_enu(plan, Origin(lat, lon, 488.0), np.zeros(3))
    assert route[0][2] == pytest.approx(22.0, abs=1e-3)
    assert route[-1][2] == pytest.approx(12.0, abs=1e-3)  # lands at home's ground level


def test_save_scenario_loads_back_equal(tmp_path: Path) -> None:
    s = load_scenario(PAPER)
    save_scenario(s, tmp_path / "copy")
    back = load_scenario(tmp_path / "copy")
    assert scenarios_equal(s, back)
    assert back.path == tmp_path / "copy" / "scenario.toml"
    # each loaded copy names its own priority file, and the saved file does not mention the old
    assert back.extra["priorities_path"] == (tmp_path / "copy" / "priorities.toml").resolve()
    assert str(PAPER) not in (tmp_path / "copy" / "scenario.toml").read_text()


def test_priorities_file() -> None:
    ranks = load_priorities(PAPER / "priorities.toml")
    assert ranks == {"water": 1, "medicine": 2, "food": 3, "clothes": 3, "monitoring": 3}


# --- what is refused, through the real CLI -------------------------------------------------

# (description, old text, new text, expected field, text on the line the message must name)
SCENARIO_MISTAKES = [
    ("wrong type", "battery_pct = 30.0", 'battery_pct = "thirty"', "vehicles[1].battery_pct",
     '"thirty"'),
    ("non-finite", "start = [3.0, 0.0, 0.5]", "start = [nan, 0.0, 0.5]", "vehicles[2].start[0]",
     "start = [nan"),
    ("infinite", "lat_deg = 47.397742", "lat_deg = inf", "origin.lat_deg", "lat_deg = inf"),
    ("unknown mission", 'mission = "food"', 'mission = "fuel"', "vehicles[1].mission", '"fuel"'),
    ("duplicate sysid", "sysid = 4", "sysid = 2  # dup", "vehicles[3].sysid", "# dup"),
    ("sysid zero", "sysid = 1", "sysid = 0", "vehicles[0].sysid", "sysid = 0"),
    ("sysid too big", "sysid = 5", "sysid = 256", "vehicles[4].sysid", "sysid = 256"),
    ("zero cruise speed", "cruise_speed_mps = 0.263661", "cruise_speed_mps = 0.0",
     "vehicles[1].cruise_speed_mps", "cruise_speed_mps = 0.0"),
    ("negative cruise speed", "cruise_speed_mps = 0.318371", "cruise_speed_mps = -1.0",
     "vehicles[4].cruise_speed_mps", "cruise_speed_mps = -1.0"),
    ("battery over 100", "battery_pct = 90.0", "battery_pct = 190.0", "vehicles[3].battery_pct",
     "battery_pct = 190.0"),
    ("typo in a key", "cruise_speed_mps = 0.235911", "cruise_sped_mps = 0.235911",
     "vehicles[3].cruise_sped_mps", "cruise_sped_mps"),
    ("short vector", "target = [0.0, 1.0, 0.0]", "target = [0.0, 1.0]", "vehicles[2].target",
     "target = [0.0, 1.0]"),
    ("collision beyond safe", "collision_distance_m = 0.15", "collision_distance_m = 0.9",
     "separation", "[separation]"),
    ("target equals start", "target = [3.0, 1.5, 0.0]", "target = [0.0, 2.0, 0.5]",
     "vehicles[1].target", "target = [0.0, 2.0, 0.5]"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("what", "old", "new", "field", "line_text"),
    SCENARIO_MISTAKES,
    ids=[m[0] for m in SCENARIO_MISTAKES],
)
def test_malformed_scenario_exit_2_names_file_field_line(
    paper_copy: Path, what: str, old: str, new: str, field: str, line_text: str
) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, old, new)
    message = run_simulate_bad(paper_copy)
    assert str(scn) in message
    assert f"{field}:" in message
    assert f"line {line_of(scn, line_text)}:" in message


def test_missing_field_names_field_and_its_table(paper_copy: Path) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, "cruise_speed_mps = 0.230331  # 3.2016 m / 13.90 s\n", "")
    message = run_simulate_bad(paper_copy)
    assert "vehicles[2].cruise_speed_mps: missing" in message
    assert f"line {line_of(scn, '[[vehicles]]', occurrence=3)}:" in message


def test_missing_origin_table(paper_copy: Path) -> None:
    scn = paper_copy / "scenario.toml"
    text = scn.read_text()
    start = text.index("[origin]")
    scn.write_text(text[:start] + text[text.index("[separation]") :])
    assert "origin: missing" in run_simulate_bad(paper_copy)


def test_toml_syntax_error_gives_parser_line(paper_copy: Path) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, "battery_pct = 20.0", "battery_pct = = 20.0")
    message = run_simulate_bad(paper_copy)
    assert str(scn) in message and "TOML syntax error" in message
    assert f"line {line_of(scn, 'battery_pct = = 20.0')}:" in message


def test_two_route_forms_refused(paper_copy: Path) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, "target = [3.0, 4.0, 0.0]", "target = [3.0, 4.0, 0.0]\nroute = [[3.0, 4.0, 0.0]]")
    message = run_simulate_bad(paper_copy)
    assert "vehicles[0]:" in message and "exactly one of target, route or route_file" in message


def test_start_outside_geofence_refused(paper_copy: Path) -> None:
    scn = paper_copy / "scenario.toml"
    fence = "[geofence]\nmin = [-0.5, -0.5, -0.1]\nmax = [3.5, 4.5, 0.4]\n\n"
    edit(scn, "[separation]", fence + "[separation]")
    message = run_simulate_bad(paper_copy)  # every drone starts at 0.5 m, above the fence
    assert "vehicles[0]: start [1.5, 0.0, 0.5] lies outside the geofence" in message
    assert f"line {line_of(scn, '[[vehicles]]')}:" in message


@pytest.mark.parametrize(
    ("what", "old", "new", "needle"),
    [
        ("rank zero", "water = 1", "water = 0", "ranks.water:"),
        ("rank not an integer", "medicine = 2", 'medicine = "high"', "ranks.medicine:"),
        ("rank is a float", "food = 3", "food = 3.0", "ranks.food:"),
        ("syntax error", "clothes = 3", "clothes 3", "TOML syntax error"),
        ("no ranks table", "[ranks]", "[rank]", "rank:"),
    ],
)
def test_malformed_priority_file_exit_2(
    paper_copy: Path, what: str, old: str, new: str, needle: str
) -> None:
    pri = paper_copy / "priorities.toml"
    edit(pri, old, new)
    message = run_simulate_bad(paper_copy)
    assert str(pri) in message and needle in message
    assert f"line {line_of(pri, new.splitlines()[0])}:" in message


def test_missing_priority_file_and_missing_scenario(paper_copy: Path, tmp_path: Path) -> None:
    (paper_copy / "priorities.toml").unlink()
    message = run_simulate_bad(paper_copy)
    assert str(paper_copy / "priorities.toml") in message and "not found" in message
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "has no scenario.toml" in run_simulate_bad(empty)
    assert "not found" in run_simulate_bad(tmp_path / "nowhere")


def test_bad_route_file_is_reported_with_the_mission_file(paper_copy: Path) -> None:
    (paper_copy / "r.waypoints").write_text(
        "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.3\t8.5\t488\n"
    )
    edit(paper_copy / "scenario.toml", "target = [3.0, 4.0, 0.0]", "route_file = 'r.waypoints'")
    message = run_simulate_bad(paper_copy)
    assert str(paper_copy / "r.waypoints") in message and "line 2" in message
    assert "expected 12 fields, found 11" in message


def test_load_scenario_raises_scenario_error_not_other_exceptions(paper_copy: Path) -> None:
    scn = paper_copy / "scenario.toml"
    scn.write_bytes(b"\xff\xfe garbage")
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(paper_copy)


def test_real_console_script_exit_2(paper_copy: Path) -> None:
    """The installed `gcs` entry point (not only the typer app) behaves the same."""
    edit(paper_copy / "scenario.toml", 'mission = "food"', 'mission = "fuel"')
    gcs = Path(sys.executable).parent / "gcs"
    cmd = [str(gcs)] if gcs.exists() else [sys.executable, "-m", "gcs"]
    proc = subprocess.run(
        [*cmd, "simulate", str(paper_copy), "--json"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "vehicles[1].mission" in proc.stderr


@pytest.mark.parametrize(
    ("law", "field", "expected"),
    [
        ("k_one = 0.5", "law.k_one", "unknown law constant 'k_one'"),
        ('k1 = "fast"', "law.k1", "must be a number"),
        ("v_max = nan", "law.v_max", "must be a finite number"),
        ("r_hard = 5.0", "law.r_hard", "r_hard <= r_avoid"),
        ("v_max = 0", "law.v_max", "v_max must be > 0"),
        ("a_max = -1", "law.a_max", "a_max must be > 0"),
        ("r_close = 1.0\nr_far = 0.8", "law", "r_close <= r_far"),  # fine alone, not together
    ],
)
def test_bad_law_table_exit_2(paper_copy: Path, law: str, field: str, expected: str) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, "[separation]", f"[law]\n{law}\n\n[separation]")
    message = run_simulate_bad(paper_copy)
    assert f"{field}:" in message and expected in message
    line_text = law.splitlines()[0] if field != "law" else "[law]"
    assert f"line {line_of(scn, line_text)}:" in message


def test_save_scenario_keeps_routes_geofence_and_law(tmp_path: Path) -> None:
    src = tmp_path / "src.toml"
    text = (PAPER / "scenario.toml").read_text()
    text = text.replace(
        'priorities = "priorities.toml"', f'priorities = "{PAPER / "priorities.toml"}"'
    )
    text = text.replace("target = [3.0, 4.0, 0.0]", "route = [[2.0, 2.0, 1.0], [3.0, 4.0, 0.0]]")
    fence = "[geofence]\nmin = [-1.0, -1.0, -0.5]\nmax = [4.0, 5.0, 3.0]\n\n[law]\nk1 = 0.15\n\n"
    src.write_text(text.replace("[separation]", fence + "[separation]"))
    original = load_scenario(src)
    save_scenario(original, tmp_path / "out")
    back = load_scenario(tmp_path / "out")
    assert scenarios_equal(original, back)
    assert back.vehicles[0].route.shape == (2, 3) and back.extra["law"] == {"k1": 0.15}
    # and the comparison is not vacuous: a changed battery is noticed
    edit(tmp_path / "out" / "scenario.toml", "battery_pct = 90.0", "battery_pct = 91.0")
    assert not scenarios_equal(original, load_scenario(tmp_path / "out"))


def test_law_scales_with_the_scenario_and_overrides_are_one_set(paper_copy: Path) -> None:
    """A x10 arena gets x10 distances and speeds; an override set that is only valid as a
    whole (r_close above the default r_far, with r_far raised too) is accepted."""
    from gcs.control.config import LawConfig
    from gcs.scenario.law import law_config
    from gcs.scenario.loading import load_scenario

    scn = paper_copy / "scenario.toml"
    edit(scn, "safe_distance_m = 0.5", "safe_distance_m = 5.0")
    text = scn.read_text()
    for line in [ln for ln in text.splitlines() if ln.startswith("cruise_speed_mps")]:
        value = float(line.split("=")[1].split("#")[0])
        text = text.replace(line, f"cruise_speed_mps = {value * 10:.6f}")
    scn.write_text(text)
    base = LawConfig()
    cfg = law_config(load_scenario(paper_copy))
    assert cfg.r_avoid == pytest.approx(10 * base.r_avoid)
    assert cfg.arrival_radius == pytest.approx(10 * base.arrival_radius)
    assert cfg.v_max == pytest.approx(10 * base.v_max, rel=1e-3)
    # accelerations would scale x10 too, but no stock quad brakes at 5 m/s^2
    assert cfg.brake_accel < 2.5 and cfg.a_max <= 2.5
    edit(scn, "[separation]", "[law]\nr_close = 6.0\nr_far = 14.0\n\n[separation]")
    cfg = law_config(load_scenario(paper_copy))
    assert (cfg.r_close, cfg.r_far) == (6.0, 14.0)

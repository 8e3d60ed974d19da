"""Bad input on every command: one line on stderr naming the file/field/line or the option,
exit code 2, nothing sent to a vehicle; and every offline run is bounded in time and memory.

The commands run as real processes (the console entry points); "nothing sent" is checked with a
real UDP socket on loopback standing where the vehicle would be.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import gcs.offline
from gcs.offline import simulate
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import MAX_FLIGHT_S, MAX_RUN_S, Scenario, VehicleSpec, time_budget_s

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
GCS_PROC = [sys.executable, "-m", "gcs"]  # the console entry point, as a process
SIM_VEHICLE_PROC = [sys.executable, "-m", "sim_vehicle_stub"]
GCS = ["gcs"]  # the same typer apps in-process (see one_line_exit_2)
SIM_VEHICLE = ["sim-vehicle"]


@pytest.fixture
def paper_copy(tmp_path: Path) -> Path:
    dest = tmp_path / "scn"
    shutil.copytree(PAPER, dest)
    return dest


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"test setup: {old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


def line_of(path: Path, needle: str) -> int:
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if needle in line:
            return i
    raise AssertionError(f"{needle!r} not found in {path}")


def one_line_exit_2(cmd: list[str], timeout: float = 60) -> str:
    """Run ``cmd``: exit 2, empty stdout, exactly one stderr line (returned), no traceback.

    The console entry points run as processes; for speed, most cases run the same typer app
    in-process (``gcs ...`` / ``sim-vehicle ...`` as the first word)."""
    if cmd[0] in ("gcs", "sim-vehicle"):
        from gcs.cli.app import app as gcs_app
        from sim_vehicle_stub.cli import app as sim_app

        app = gcs_app if cmd[0] == "gcs" else sim_app
        result = CliRunner().invoke(app, cmd[1:])
        code, out, err = result.exit_code, result.stdout, result.stderr
    else:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout)
        code, out, err = proc.returncode, proc.stdout, proc.stderr
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (code, out, err)
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert "ready" not in out and "{" not in out
    return lines[0]


@pytest.fixture
def vehicle_socket() -> socket.socket:
    """A UDP socket on loopback where a vehicle would listen; nothing may ever arrive."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.3)
    yield sock
    sock.close()


def assert_nothing_sent(sock: socket.socket) -> None:
    with pytest.raises(TimeoutError):
        data = sock.recv(4096)
        raise AssertionError(f"a packet was sent to the vehicle: {data[:20]!r}")


# --- gcs fly / demo / upload options ------------------------------------------------------------

FLY_BAD_OPTIONS = [
    (["--speedup", "inf"], "--speedup"),
    (["--speedup", "nan"], "--speedup"),
    (["--speedup", "-2"], "--speedup"),
    (["--rate", "inf"], "--rate"),
    (["--rate", "0"], "--rate"),
    (["--discovery-timeout", "nan"], "--discovery-timeout"),
    (["--discovery-timeout", "inf"], "--discovery-timeout"),
    (["--arm-wait", "-1"], "--arm-wait"),
    (["--bringup-timeout", "inf"], "--bringup-timeout"),
    (["--settle-tolerance", "nan"], "--settle-tolerance"),
    (["--settle-speed", "-0.5"], "--settle-speed"),
]


@pytest.mark.parametrize(("args", "needle"), FLY_BAD_OPTIONS, ids=[" ".join(a) for a, _ in
                                                                    FLY_BAD_OPTIONS])  # fmt: skip
def test_fly_bad_number_options_exit_2_nothing_sent(
    tmp_path: Path, vehicle_socket: socket.socket, args: list[str], needle: str
) -> None:
    port = vehicle_socket.getsockname()[1]
    out = tmp_path / "run"
    msg = one_line_exit_2(
        [*GCS, "fly", str(PAPER), "--connect", f"udpout:127.0.0.1:{port}", "--out", str(out), *args]
    )
    assert needle in msg
    assert_nothing_sent(vehicle_socket)
    assert not out.exists()


def test_fly_out_is_a_file_exit_2_nothing_sent(
    tmp_path: Path, vehicle_socket: socket.socket
) -> None:
    port = vehicle_socket.getsockname()[1]
    blocker = tmp_path / "a-file"
    blocker.write_text("keep me\n")
    msg = one_line_exit_2(
        [*GCS, "fly", str(PAPER), "--connect", f"udpout:127.0.0.1:{port}", "--out", str(blocker)]
    )
    assert str(blocker) in msg and "--out" in msg
    assert blocker.read_text() == "keep me\n"
    assert_nothing_sent(vehicle_socket)


CONSOLE_CASES = [
    ([*GCS_PROC, "fly", str(PAPER), "--connect", "udpout:127.0.0.1:9", "--rate", "fast"],
     "--rate"),  # a click usage error: one line too, not click's framed box
    ([*GCS_PROC, "fly", str(PAPER), "--connect", "udpout:127.0.0.1:9", "--method", "both"],
     "--method"),
    ([*GCS_PROC, "fly", str(PAPER), "--connect", "udpout:127.0.0.1:9", "--speedup", "inf"],
     "--speedup"),
    ([*GCS_PROC, "demo", str(PAPER), "--speedup", "inf"], "--speedup"),
    ([*GCS_PROC, "upload", str(PAPER / "scenario.toml"), "--connect", "udpout:127.0.0.1:9",
      "--timeout", "nan"], "--timeout"),
    ([*GCS_PROC, "no-such-command"], "no-such-command"),
    ([*GCS_PROC, "simulate", str(PAPER), "--seed", "-1"], "--seed"),
    ([*GCS_PROC, "scenario", "random", "-n", "3", "--out", "/nonexistent/x", "--seed", "-5"],
     "--seed"),
    ([*SIM_VEHICLE_PROC, "--speedup", "inf"], "--speedup"),
    ([*SIM_VEHICLE_PROC, "--alt", "nan"], "--alt"),
]  # fmt: skip


@pytest.mark.parametrize(("cmd", "needle"), CONSOLE_CASES, ids=[" ".join(c[3:4] + c[-2:]) for c, _
                                                                in CONSOLE_CASES])  # fmt: skip
def test_console_entry_points_one_line_exit_2(cmd: list[str], needle: str) -> None:
    assert needle in one_line_exit_2(cmd)


def test_priorities_reload_pid_too_large_exit_2() -> None:
    assert "--pid" in one_line_exit_2([*GCS, "priorities", "reload", "--pid", str(10**20)])


@pytest.mark.parametrize("sub", ["", "below"])
def test_demo_out_is_a_file_or_under_one_exit_2(tmp_path: Path, sub: str) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out = blocker / sub if sub else blocker
    msg = one_line_exit_2([*GCS, "demo", str(PAPER), "--out", str(out), "--json"])
    assert str(out) in msg


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--speedup", "inf"], "--speedup"),
        (["--speedup", "nan"], "--speedup"),
        (["--speedup", "1e9"], "--speedup"),
        (["--boot-time", "nan"], "--boot-time"),
        (["--boot-time", "inf"], "--boot-time"),
        (["--boot-time", "-1"], "--boot-time"),
    ],
)
def test_demo_bad_number_options_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    out = tmp_path / "run"
    msg = one_line_exit_2([*GCS, "demo", str(PAPER), "--out", str(out), "--json", *args])
    assert needle in msg
    assert not out.exists()


@pytest.mark.parametrize("value", ["inf", "1e6"])  # nan, 0: click's range check (console cases)
def test_upload_bad_timeout_exit_2_nothing_sent(vehicle_socket: socket.socket, value: str) -> None:
    port = vehicle_socket.getsockname()[1]
    plan = ROOT / "missions" / "examples" / "survey-square.plan"
    msg = one_line_exit_2(
        [*GCS, "upload", str(plan), "--connect", f"udpout:127.0.0.1:{port}", "--timeout", value]
    )
    assert "--timeout" in msg
    assert_nothing_sent(vehicle_socket)


@pytest.mark.parametrize("law", ["v_max = 0", "v_max = -1"])
def test_fly_bad_law_exit_2_nothing_sent(
    paper_copy: Path, vehicle_socket: socket.socket, law: str
) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, "[separation]", f"[law]\n{law}\n\n[separation]")
    port = vehicle_socket.getsockname()[1]
    msg = one_line_exit_2([*GCS, "fly", str(paper_copy), "--connect", f"udpout:127.0.0.1:{port}"])
    assert str(scn) in msg and "law.v_max:" in msg and f"line {line_of(scn, law)}:" in msg
    assert_nothing_sent(vehicle_socket)


# --- scenario limits: what a multicopter swarm can physically do -------------------------------

SCENARIO_LIMITS = [
    ("crawling cruise", "cruise_speed_mps = 0.252566", "cruise_speed_mps = 1e-9",
     "vehicles[0].cruise_speed_mps", "greater than or equal to 0.01"),
    ("supersonic cruise", "cruise_speed_mps = 0.252566", "cruise_speed_mps = 400.0",
     "vehicles[0].cruise_speed_mps", "less than or equal to 30"),
    ("target 1e6 m away", "target = [3.0, 4.0, 0.0]", "target = [1e6, 4.0, 0.0]",
     "vehicles[0].target", "beyond the arena"),
    ("target 1e300 m away", "target = [3.0, 4.0, 0.0]", "target = [3.0, -1e300, 0.0]",
     "vehicles[0].target", "beyond the arena"),
    ("start in orbit", "start = [1.5, 0.0, 0.5]", "start = [1.5, 0.0, 4e5]",
     "vehicles[0].start", "height must be within"),
    ("far route point", "target = [3.0, 4.0, 0.0]",
     "route = [[2.0, 2.0, 0.5], [9e4, 2.0, 0.5], [3.0, 4.0, 0.0]]",
     "vehicles[0].route", "point 1"),
    ("flight longer than a battery", "target = [3.0, 4.0, 0.0]", "target = [3.0, 4.0e4, 0.0]",
     "vehicles[0].cruise_speed_mps", f"more than the {MAX_FLIGHT_S:g} s"),
    ("huge safe distance", "safe_distance_m = 0.5", "safe_distance_m = 1e12",
     "separation.safe_distance_m", "less than or equal to 1000"),
    ("microscopic collision distance", "collision_distance_m = 0.15",
     "collision_distance_m = 1e-300", "separation.collision_distance_m",
     "greater than or equal to 0.01"),
    ("origin in space", "alt_m = 488.0", "alt_m = 1e9", "origin.alt_m", "less than or equal"),
    ("start is inf", "start = [1.5, 0.0, 0.5]", "start = [inf, 0.0, 0.5]",
     "vehicles[0].start[0]", "finite"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("what", "old", "new", "field", "expected"),
    SCENARIO_LIMITS,
    ids=[m[0] for m in SCENARIO_LIMITS],
)
def test_unphysical_scenario_exit_2_names_file_field_line(
    paper_copy: Path, what: str, old: str, new: str, field: str, expected: str
) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, old, new)
    msg = one_line_exit_2([*GCS, "simulate", str(paper_copy), "--json"])
    assert str(scn) in msg and f"{field}:" in msg and expected in msg, msg
    # the line of the field named, which is the edited line unless the edit makes another
    # field wrong (a far target makes the flight too long for its cruise speed)
    line_text = (
        new if field.rsplit(".", 1)[-1].split("[")[0] in new else "cruise_speed_mps = 0.252566"
    )
    assert f"line {line_of(scn, line_text.splitlines()[0])}:" in msg, msg


def test_route_file_beyond_the_arena_names_the_route_file(paper_copy: Path) -> None:
    wp = paper_copy / "far.waypoints"
    # home, then a waypoint about 1000 km north of the origin (relative altitude 2 m)
    wp.write_text(
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1\n"
        "1\t0\t3\t16\t0\t0\t0\t0\t56.397742\t8.545594\t2.0\t1\n"
    )
    scn = paper_copy / "scenario.toml"
    edit(scn, "target = [3.0, 4.0, 0.0]", 'route_file = "far.waypoints"')
    msg = one_line_exit_2([*GCS, "simulate", str(paper_copy), "--json"])
    assert "vehicles[0].route_file:" in msg and "beyond the arena" in msg, msg
    assert f"line {line_of(scn, 'route_file')}:" in msg


def test_the_limits_keep_the_paper_scenario() -> None:
    s = load_scenario(PAPER)
    assert len(s.vehicles) == 5 and time_budget_s(s) < 120.0


# --- every offline run is bounded --------------------------------------------------------------


def _hand_built(cruise: float, target_x: float) -> Scenario:
    """A scenario built in code, so none of the loader's limits apply."""
    base = load_scenario(PAPER)
    v = base.vehicles[0]
    slow = VehicleSpec(v.sysid, v.mission, v.battery_pct, np.array([0.0, 0.0, 1.0]),
                       np.array([[target_x, 0.0, 1.0]]), cruise)  # fmt: skip
    return Scenario(
        base.name, base.path, base.origin, base.collision_distance_m, base.safe_distance_m,
        [slow], base.ranks,
    )  # fmt: skip


def test_default_timeout_has_an_absolute_ceiling() -> None:
    assert time_budget_s(_hand_built(1e-9, 10.0)) == MAX_RUN_S
    assert time_budget_s(_hand_built(1.0, 1e150)) == MAX_RUN_S
    assert time_budget_s(_hand_built(1.0, 10.0)) < MAX_RUN_S


def test_simulate_stops_at_the_ceilings(monkeypatch: pytest.MonkeyPatch) -> None:
    """A run that would never arrive stops at the (here lowered) caps, with bounded samples."""
    scenario = _hand_built(1e-6, 100.0)
    monkeypatch.setattr(gcs.offline, "MAX_SAMPLES", 300)
    rec = simulate(scenario, "priority", timeout_s=1e9)
    assert rec.extra["timed_out"] and len(rec.t) == 300 and rec.p.shape[0] == 300
    monkeypatch.setattr(gcs.offline, "MAX_SAMPLES", 10**9)
    monkeypatch.setattr(gcs.offline, "MAX_RUN_S", 4.0)
    rec = simulate(scenario, "classic")
    assert rec.extra["timed_out"] and rec.t[-1] <= 4.0 + 1e-9 and len(rec.t) <= 4 * 20 + 1


@pytest.mark.parametrize("timeout", [float("nan"), 0.0, -1.0])
def test_simulate_refuses_a_meaningless_timeout(timeout: float) -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        simulate(load_scenario(PAPER), "classic", timeout_s=timeout)


# --- sim-vehicle ---------------------------------------------------------------------------------

SIM_VEHICLE_BAD = [
    (["--alt", "nan"], "--alt"),
    (["--lat", "inf"], "--lat"),
    (["--speedup", "inf"], "--speedup"),
    (["--speedup", "nan"], "--speedup"),
    (["--latency-ms", "nan"], "--latency-ms"),
    (["--latency-ms", "inf"], "--latency-ms"),
    (["--jitter-ms", "nan"], "--jitter-ms"),
    (["--jitter-ms", "-1"], "--jitter-ms"),
    (["--boot-time", "nan"], "--boot-time"),
    (["--boot-time", "inf"], "--boot-time"),
    (["--cut", "nan:1"], "--cut"),
    (["--cut", "1:inf"], "--cut"),
    (["--cut", "inf:1:2"], "--cut"),
    (["--cut", "1:2:0"], "--cut"),
    (["--loss", "nan"], "--loss"),
    (["--loss-in", "inf"], "--loss-in"),
    (["--loss-out", "-1"], "--loss-out"),
    (["--duplicate", "101"], "--duplicate"),
    (["--duplicate", "nan"], "--duplicate"),
    (["--spacing", "inf"], "--spacing"),
    (["--duration", "nan"], "--duration"),
    (["--silent", "7"], "--silent"),  # one vehicle (sysid 1): no vehicle 7 to silence
    (["--cut", "1:2:9"], "--cut"),
]


@pytest.mark.parametrize(("args", "needle"), SIM_VEHICLE_BAD, ids=[" ".join(a) for a, _ in
                                                                   SIM_VEHICLE_BAD])  # fmt: skip
def test_sim_vehicle_bad_numbers_exit_2_before_ready(args: list[str], needle: str) -> None:
    msg = one_line_exit_2([*SIM_VEHICLE, "--duration", "5", *args])
    assert needle in msg


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1e7"])
def test_sim_vehicle_scenario_start_not_finite_exit_2(paper_copy: Path, value: str) -> None:
    scn = paper_copy / "scenario.toml"
    edit(scn, "start = [1.5, 0.0, 0.5]", f"start = [{value}, 0.0, 0.5]")
    msg = one_line_exit_2([*SIM_VEHICLE, "--scenario", str(paper_copy), "--duration", "5"])
    assert str(scn) in msg and "'start'" in msg and "#1" in msg


# --- no traceback on a stop either ---------------------------------------------------------------


@pytest.mark.timeout(120)
def test_demo_stopped_before_the_flight_phase_ends_cleanly(tmp_path: Path) -> None:
    """SIGTERM while the vehicles are still booting: the (empty) run is summarised, exit 1."""
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [*GCS_PROC, "demo", str(PAPER), "--method", "classic", "--boot-time", "600",
         "--out", str(out), "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        while not (out / "classic.tlog").exists() and proc.poll() is None:
            time.sleep(0.05)  # wait until the flight is under way (its log is open)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr and "Error" not in stderr, stderr
    run = json.loads(stdout)["runs"]["classic"]
    assert not any(v["arrived"] for v in run["vehicles"])
    assert (out / "summary.json").exists()

"""`gcs fly` as a separate process against an emulator: signals, bad input, the tlog after a kill.

The ground station is the real console entry point in a child process, signalled the way an
operator would (Ctrl-C = SIGINT, SIGHUP via `gcs priorities reload`, SIGKILL). For SIGINT the
emulator is a `sim-vehicle` process and the vehicles' own HEARTBEATs tell how they ended; for
SIGKILL it runs on an event-loop thread of the test process.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.demo import emulator_setups
from gcs.scenario.loading import load_scenario
from gcs.swarm.failsafe_ledger import FailsafeLedger
from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.process import start_sim_vehicle, stop_sim_vehicle
from swarm_base.clock import SimClock
from swarm_base.udp_reads import BatchReader
from tests.support.gcs_process import GcsProcess
from tests.support.netutil import free_port_block, free_udp_port, udp_socket_on_loopback

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
SPEEDUP = 4.0
GCS_FLY = [sys.executable, "-m", "gcs", "fly"]


@pytest.fixture
def scenario_dir(tmp_path: Path) -> Path:
    target = tmp_path / "scenario"
    shutil.copytree(PAPER, target)
    return target


@pytest.fixture
def emulator(scenario_dir: Path) -> Iterator[tuple[Emulator, list[str]]]:
    scenario = load_scenario(scenario_dir)
    n = len(scenario.vehicles)
    base = free_port_block(n, "udp")
    emu = Emulator(
        emulator_setups(scenario),
        flavour="px4",
        transport="udp",
        base_port=base,
        clock=SimClock(SPEEDUP),
        boot_time_s=1.0,
        ref=(scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m),
    )
    runner = emu.run_in_thread()
    try:
        yield emu, [f"udpin:127.0.0.1:{base + k}" for k in range(n)]
    finally:
        runner.stop()


def _connect_args(urls: list[str]) -> list[str]:
    out: list[str] = []
    for url in urls:
        out += ["--connect", url]
    return out


@pytest.fixture
def emulator_process(scenario_dir: Path) -> Iterator[tuple[int, int]]:
    """`sim-vehicle` in its own process: (first UDP port, vehicle count); vehicle i -> port+i."""
    n = len(load_scenario(scenario_dir).vehicles)
    base = free_port_block(n, "udp")
    proc = start_sim_vehicle(
        *("--scenario", str(scenario_dir), "--base-port", str(base)),
        *("--speedup", str(SPEEDUP), "--boot-time", "1"),
    )
    try:
        yield base, n
    finally:
        stop_sim_vehicle(proc)


def _heartbeat_of(port: int, sysid: int, timeout_s: float = 10.0) -> object:
    """The next HEARTBEAT vehicle ``sysid`` sends to ``port`` (read as a plain listener)."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == sysid:
                return m
        raise AssertionError(f"no HEARTBEAT from vehicle {sysid} on port {port}")
    finally:
        conn.close()


@pytest.mark.timeout(120)
def test_sigint_mid_flight_leaves_every_vehicle_holding_or_landed(
    emulator_process: tuple[int, int], scenario_dir: Path, tmp_path: Path
) -> None:
    base, n = emulator_process
    urls = [f"udpin:127.0.0.1:{base + k}" for k in range(n)]
    run = tmp_path / "run"
    gcs = GcsProcess(
        [str(scenario_dir), *_connect_args(urls), "--speedup", str(SPEEDUP), "--out", str(run)]
    )
    gcs.wait_for("flying priority")
    # a priority reload through the CLI command reaches the running flight
    (scenario_dir / "priorities.toml").write_text(
        "[ranks]\nwater = 3\nmedicine = 3\nfood = 1\nclothes = 2\nmonitoring = 2\n"
    )
    reload = subprocess.run(
        [sys.executable, "-m", "gcs", "priorities", "reload", "--pid", str(gcs.proc.pid)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert reload.returncode == 0, reload.stderr
    gcs.wait_for("priorities reloaded")
    gcs.proc.send_signal(signal.SIGINT)
    gcs.wait_for("told to hold, then land")
    # Ctrl-C again while they come down (seconds): said, and nothing else changes
    gcs.proc.send_signal(signal.SIGINT)
    rc = gcs.finish()
    assert rc == 1, gcs.lines  # the mission did not complete
    assert any("already stopping" in ln for ln in gcs.lines), gcs.lines
    # what every vehicle itself now reports (PX4 custom mode: main << 16 | sub << 24)
    for k, spec in enumerate(load_scenario(scenario_dir).vehicles):
        hb = _heartbeat_of(base + k, spec.sysid)
        main, sub = (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF  # type: ignore[attr-defined]
        armed = bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # type: ignore[attr-defined]
        holding_or_landing = main == 4 and sub in (3, 6)  # AUTO.LOITER / AUTO.LAND
        assert holding_or_landing or not armed, (spec.sysid, main, sub, armed)
    saved = json.loads((run / "summary.json").read_text())
    assert saved["flights"]["priority"]["stopped"] is True
    assert (run / "priority.tlog").stat().st_size > 0


@pytest.mark.timeout(120)
def test_a_flight_asks_position_at_the_control_rate_and_stops_what_it_never_reads(
    emulator: tuple[Emulator, list[str]], scenario_dir: Path, tmp_path: Path
) -> None:
    """Once flying, every vehicle (the emulated PX4 itself) streams GLOBAL_POSITION_INT and
    LOCAL_POSITION_NED at 20 Hz and no longer sends the ATTITUDE, VFR_HUD, GPS_RAW_INT and
    SYSTEM_TIME PX4 streams by default (nobody here reads them)."""
    emu, urls = emulator
    gcs = GcsProcess(
        [str(scenario_dir), *_connect_args(urls), "--speedup", str(SPEEDUP),
         "--out", str(tmp_path / "run")]
    )  # fmt: skip
    try:
        gcs.wait_for("flying priority")
        m = mavutil.mavlink
        assert emu.telemetry is not None
        for i in range(len(emu.autopilots)):
            rate = lambda msg_id, i=i: emu.telemetry.rate_hz(i, msg_id)  # noqa: E731
            assert rate(m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == pytest.approx(20.0)
            assert rate(m.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == pytest.approx(20.0)
            for unused in ("ATTITUDE", "VFR_HUD", "GPS_RAW_INT", "SYSTEM_TIME"):
                assert rate(getattr(m, f"MAVLINK_MSG_ID_{unused}")) == 0.0, (i, unused)
    finally:
        gcs.proc.send_signal(signal.SIGINT)
        gcs.finish()


@pytest.mark.timeout(120)
def test_sigkill_mid_flight_leaves_a_readable_tlog(
    emulator: tuple[Emulator, list[str]], scenario_dir: Path, tmp_path: Path
) -> None:
    _emu, urls = emulator
    run = tmp_path / "run"
    gcs = GcsProcess(
        [str(scenario_dir), *_connect_args(urls), "--speedup", str(SPEEDUP), "--out", str(run)]
    )
    gcs.wait_for("flying priority")
    time.sleep(0.5)
    gcs.proc.send_signal(signal.SIGKILL)
    gcs.finish()
    log = mavutil.mavlink_connection(str(run / "priority.tlog"))
    counts: dict[str, int] = {}
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert "BAD_DATA" not in counts
    assert counts.get("GLOBAL_POSITION_INT", 0) > 20
    assert counts.get("SET_POSITION_TARGET_LOCAL_NED", 0) > 20
    assert not (run / "summary.json").exists()
    # the failsafes it set (stock 0 -> hold on offboard loss, land on link loss) are still on
    # the vehicles, and the ledger on disk says what they were, for the next flight to restore
    flight_values = {"COM_OBL_RC_ACT": 5.0, "NAV_DLL_ACT": 3.0}
    for sysid in range(1, 6):
        assert {k: _emu.autopilot(sysid).params[k] for k in flight_values} == flight_values
        left = FailsafeLedger().left_over("px4", sysid, flight_values)
        assert {k: v for k, (v, _) in left.items()} == {"COM_OBL_RC_ACT": 0.0, "NAV_DLL_ACT": 0.0}


def test_missing_vehicle_exits_2(tmp_path: Path) -> None:
    port = free_udp_port()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "fly",
            str(PAPER),
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--discovery-timeout",
            "1",
            "--out",
            str(tmp_path / "run"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert "sent no HEARTBEAT" in proc.stderr and "1 (clothes)" in proc.stderr


@pytest.mark.parametrize(
    "url", ["udpin:127.0.0.1", "carrier-pigeon:1.2.3.4:5", "tcp:127.0.0.1:99999"]
)
def test_malformed_connection_string_exits_2_and_sends_nothing(url: str, tmp_path: Path) -> None:
    with udp_socket_on_loopback() as listener:
        port = listener.getsockname()[1]
        # a valid link first: if the GCS opened links before checking all of them, its
        # heartbeat would reach this socket
        proc = subprocess.run(
            [
                *GCS_FLY,
                str(PAPER),
                "--connect",
                f"udpout:127.0.0.1:{port}",
                "--connect",
                url,
                "--out",
                str(tmp_path / "run"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        listener.setblocking(False)
        with pytest.raises(BlockingIOError):
            listener.recv(4096)
    assert proc.returncode == 2
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and url in err[0]
    assert not (tmp_path / "run").exists()


def test_priorities_reload_unknown_pid_exits_2() -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "priorities", "reload", "--pid", str(dead.pid)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert "no such process" in proc.stderr


@pytest.mark.timeout(180)
def test_global_position_at_a_quarter_of_the_rate_still_flies_the_paper_scenario(
    emulator: tuple[Emulator, list[str]], scenario_dir: Path, tmp_path: Path
) -> None:
    """`--global-rate 5`: the vehicles stream GLOBAL_POSITION_INT at 5 Hz and LOCAL_POSITION_NED
    at the 20 Hz control rate; the law, flying on the local positions, still brings every
    drone to its target without a collision, and the tlog holds a quarter as many globals.
    Every link was read once a tick in flight (paced reads, positions dated by arrival)."""
    emu, urls = emulator
    run = tmp_path / "run"
    gcs = GcsProcess(
        [str(scenario_dir), *_connect_args(urls), "--speedup", str(SPEEDUP),
         "--global-rate", "5", "--json", "--out", str(run)]
    )  # fmt: skip
    gcs.wait_for("flying priority")
    m = mavutil.mavlink
    assert emu.telemetry is not None
    for i in range(len(emu.autopilots)):
        assert emu.telemetry.rate_hz(i, m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == pytest.approx(5.0)
        assert emu.telemetry.rate_hz(i, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == pytest.approx(20.0)
    assert gcs.finish(120) == 0, gcs.lines[-20:]
    assert gcs.proc.stdout is not None
    flown = json.loads(gcs.proc.stdout.read())["runs"]["priority"]
    assert flown["collisions"] == 0
    assert all(v["arrived"] for v in flown["vehicles"]), flown["vehicles"]
    log = mavutil.mavlink_connection(str(run / "priority.tlog"))
    counts = {"GLOBAL_POSITION_INT": 0, "LOCAL_POSITION_NED": 0}
    while (msg := log.recv_match(type=list(counts))) is not None:
        counts[msg.get_type()] += 1
    ratio = counts["GLOBAL_POSITION_INT"] / counts["LOCAL_POSITION_NED"]
    print(counts)
    assert 0.15 < ratio < 0.4, counts  # 1:1 at boot (PX4 streams both at 5 Hz), then 1:4
    facts = json.loads((run / "summary.json").read_text())["flights"]["priority"]
    if BatchReader.stamps_arrivals():
        assert facts["flight_phase"]["paced_links"] == len(urls)


@pytest.mark.parametrize("value", ["0", "25", "nan"])
def test_global_rate_outside_zero_to_the_control_rate_exits_2(
    value: str, scenario_dir: Path
) -> None:
    proc = subprocess.run(
        [*GCS_FLY, str(scenario_dir), "--connect", "udpin:127.0.0.1:9", "--global-rate", value],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "--global-rate" in proc.stderr

"""`sim-vehicle` as a separate process: it serves vehicles; bad options exit 2 with one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.emulator_client import command, connect, mavlink, recv, wait_peer
from tests.support.netutil import free_port_block, free_tcp_port
from tests.support.sim_vehicle_cli import CLI, ROOT

# the two module entry points, `python -m sim_vehicle_stub` and `python -m sim_vehicle_stub.cli`
AS_PACKAGE = [sys.executable, "-m", "sim_vehicle_stub"]
AS_MODULE = [sys.executable, "-m", "sim_vehicle_stub.cli"]


def _start(*args: str, entry: list[str] = CLI) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [*entry, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
    )
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line.strip())
        if line.strip() == "ready":
            return proc
    proc.wait(5)
    raise AssertionError(f"sim-vehicle did not start: {lines} {proc.stderr.read()}")


@pytest.mark.timeout(60)
def test_cli_px4_vehicles_in_another_process() -> None:
    base = free_port_block(2, "udp")
    proc = _start("--count", "2", "--sysid-base", "5", "--base-port", str(base),
                  "--boot-time", "0", "--speedup", "2", "--duration", "60",
                  entry=AS_PACKAGE)  # fmt: skip
    try:
        for k, sysid in enumerate((5, 6)):
            conn = connect(f"udpin:127.0.0.1:{base + k}")
            hb = recv(conn, "HEARTBEAT", 5.0)
            assert hb is not None and hb.get_srcSystem() == sysid
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
            assert wait_peer(conn)
            result, _ = command(conn, sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert result == mavlink.MAV_RESULT_ACCEPTED
            hb = recv(conn, "HEARTBEAT", 3.0, sysid=sysid,
                      cond=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # fmt: skip
            assert hb is not None
            conn.close()
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.timeout(60)
def test_cli_counts_the_setpoints_its_vehicles_received_and_says_so_at_sigterm() -> None:
    """Setpoints to vehicles 1 and 2 of a shared link are counted; one to a sysid the link
    does not carry is not. SIGTERM ends the process cleanly (exit 0) with a ``stats`` line."""
    port = free_port_block(1, "udp")
    proc = _start("--count", "2", "--transport", "shared-udp", "--base-port", str(port),
                  "--boot-time", "0")  # fmt: skip
    try:
        conn = connect(f"udpin:127.0.0.1:{port}")
        assert wait_peer(conn)
        mask = 0b0000_1111_1100_0111  # velocity only
        for target, n in ((1, 7), (2, 5), (9, 4)):
            for _ in range(n):
                conn.mav.set_position_target_local_ned_send(
                    0, target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0.5, 0, 0,
                    0, 0, 0, 0, 0,
                )  # fmt: skip
        # a command round trip after the setpoints: they have all been read by then
        assert command(conn, 2, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        conn.close()
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    stats = [ln for ln in out.splitlines() if ln.startswith("stats ")]
    assert len(stats) == 1, out
    figures = json.loads(stats[0].removeprefix("stats "))
    assert figures["vehicles"] == 2 and figures["setpoints_received"] == 12, figures


@pytest.mark.timeout(60)
def test_cli_ardupilot_scenario_over_tcp() -> None:
    port = free_tcp_port()
    proc = _start("--flavour", "ardupilot", "--scenario", str(ROOT / "missions/paper-scenario-1"),
                  "--base-port", str(port), "--boot-time", "0", "--duration", "60",
                  entry=AS_MODULE)  # fmt: skip
    try:
        conn = connect(f"tcp:127.0.0.1:{port}")
        hb = recv(conn, "HEARTBEAT", 5.0)
        assert hb is not None and hb.get_srcSystem() == 1
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA3, 2, 1)
        batt = recv(conn, "BATTERY_STATUS", 3.0, sysid=1)
        assert batt is not None and batt.battery_remaining == 10  # scenario: drone 1 at 10 %
        conn.close()
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--flavour", "inav"], "--flavour"),
        (["--count", "0"], "--count"),
        (["--count", "300"], "255"),
        (["--speedup", "0"], "--speedup"),
        (["--signing-key", "abc"], "--signing-key"),
        (["--loss", "120"], "0..100"),
        (["--cut", "5"], "--cut"),
        (["--transport", "serial"], "--transport"),
        (["--coalesce"], "--coalesce"),
        (["--scenario", "/nonexistent/dir"], "/nonexistent/dir"),
        (["--no-such-option"], "no-such-option"),
    ],
)
def test_cli_bad_options_exit_2_with_one_line(args: list[str], needle: str) -> None:
    proc = subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "ready" not in proc.stdout


@pytest.mark.parametrize("entry", [AS_PACKAGE, AS_MODULE], ids=["package", "module"])
def test_module_entry_points_reject_bad_options_like_the_script(entry: list[str]) -> None:
    proc = subprocess.run([*entry, "--count", "0"], capture_output=True, text=True, cwd=ROOT,
                          timeout=30)  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--count" in lines[0], proc.stderr
    assert "ready" not in proc.stdout


def test_cli_malformed_scenario_names_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "scenario.toml"
    bad.write_text('[origin]\nlat_deg = 47.0\nlon_deg = 8.0\nalt_m = 400.0\n'
                   '[[vehicles]]\nsysid = 1\nstart = [0.0, "x", 0.5]\n')  # fmt: skip
    proc = subprocess.run([*CLI, "--scenario", str(tmp_path)], capture_output=True, text=True,
                          cwd=ROOT, timeout=30)  # fmt: skip
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "'start'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.timeout(60)
def test_a_reader_that_goes_away_does_not_stop_the_vehicles() -> None:
    """`sim-vehicle | head -1`: stdout closes after the first line; the vehicles keep serving
    for their whole --duration and it exits 0, without a BrokenPipeError traceback."""
    base = free_port_block(3, "udp")
    proc = subprocess.Popen(
        [*CLI, "--count", "3", "--base-port", str(base), "--duration", "2", "--speedup", "4"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert proc.stdout is not None and proc.stderr is not None
    assert proc.stdout.readline().startswith("sysid 1 ")
    proc.stdout.close()
    assert proc.wait(30) == 0
    err = proc.stderr.read()
    assert "Traceback" not in err and "BrokenPipe" not in err, err

"""The ArduPilot flavour's estimate noise and ground offset, and the switch that turns them off.

Sizes are the ones measured on ArduCopter 4.7 SITL (see sim_vehicle_stub/estimate.py); the GCS
side reads them over the real TCP socket with pymavlink, the CLI is run as a process.
"""

from __future__ import annotations

import math
import statistics
import subprocess

import numpy as np
import pytest

from sim_vehicle_stub import Emulator, SimClock, VehicleSetup
from sim_vehicle_stub.estimate import ARDUPILOT_ESTIMATE, EstimateNoise
from tests.support.emulator_client import command, connect, mavlink, recv
from tests.support.netutil import free_tcp_port
from tests.support.sim_vehicle_cli import CLI, ROOT

HOME = (47.397742, 8.545594, 488.0)


def _ground_telemetry(noise: bool, seconds: float = 4.0) -> dict[str, list[float]]:
    """LOCAL_POSITION_NED speeds and GLOBAL_POSITION_INT / HOME_POSITION altitudes at rest."""
    port = free_tcp_port()
    clock = SimClock(4.0)
    emu = Emulator([VehicleSetup(1, *HOME)], flavour="ardupilot", base_port=port, clock=clock,
                   boot_time_s=0.0, estimate_noise=noise, seed=3)  # fmt: skip
    out: dict[str, list[float]] = {"hspeed": [], "alt": [], "rel": [], "home": [], "lz": []}
    with emu.run_in_thread():
        conn = connect(f"tcp:127.0.0.1:{port}")
        assert recv(conn, "HEARTBEAT", 5.0, sysid=1) is not None
        for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                       mavlink.MAVLINK_MSG_ID_HOME_POSITION):  # fmt: skip
            assert command(conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100_000)[0] == 0
        start = clock.now()
        while clock.now() - start < seconds:
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                out["hspeed"].append(math.hypot(m.vx, m.vy))
                out["lz"].append(m.z)
            elif m.get_type() == "GLOBAL_POSITION_INT":
                out["alt"].append(m.alt / 1000.0)
                out["rel"].append(m.relative_alt / 1000.0)
            elif m.get_type() == "HOME_POSITION":
                out["home"].append(m.altitude / 1000.0)
        conn.close()
        assert emu.state(1).velocity_enu == (0.0, 0.0, 0.0)  # the truth is at rest
    assert all(len(v) > 3 for v in out.values())
    return out


@pytest.mark.timeout(60)
def test_resting_copter_reads_like_sitl_noise_and_offset() -> None:
    t = _ground_telemetry(noise=True)
    assert 0.012 <= statistics.fmean(t["hspeed"]) <= 0.04  # SITL: 2.3-2.4 cm/s at rest
    assert min(t["hspeed"]) >= 0.01  # never still, as a real EKF
    assert max(t["hspeed"]) - min(t["hspeed"]) > 1e-3  # and it varies
    ground_up = statistics.fmean(t["alt"]) - HOME[2]
    assert 0.08 <= ground_up <= 0.12  # the frame a GCS builds from alt sees it 0.1 m up
    assert 0.09 <= statistics.fmean(t["home"]) - HOME[2] <= 0.13
    assert abs(statistics.fmean(t["rel"])) <= 0.03
    assert abs(statistics.fmean(t["lz"]) + statistics.fmean(t["rel"])) <= 0.005  # same estimate


@pytest.mark.timeout(60)
def test_no_noise_gives_exact_telemetry() -> None:
    t = _ground_telemetry(noise=False, seconds=2.0)
    assert max(t["hspeed"]) == 0.0
    assert set(t["alt"]) == {HOME[2]} and set(t["home"]) == {HOME[2]}
    assert set(t["rel"]) == {0.0} and set(t["lz"]) == {0.0}


def test_noise_is_deterministic_per_seed_and_bounded() -> None:
    def run(seed: int) -> np.ndarray:
        noise = EstimateNoise(4, ARDUPILOT_ESTIMATE, seed)
        rows = []
        for _ in range(3000):  # 30 s at 100 Hz
            noise.step(0.01)
            rows.append(np.hstack([noise.p_offset.ravel(), noise.v_offset.ravel()]))
        return np.array(rows)

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    v = a[:, 12:].reshape(-1, 4, 3)
    h = np.hypot(v[..., 0], v[..., 1])
    assert h.min() >= ARDUPILOT_ESTIMATE.hvel_floor_mps - 1e-12
    assert 0.018 <= h.mean() <= 0.03
    p = a[:, :12].reshape(-1, 4, 3)
    assert np.ptp(p[..., :2], axis=0).max() < 0.1  # wanders by cm, does not drift away


@pytest.mark.timeout(30)
def test_cli_no_noise_flag() -> None:
    port = free_tcp_port()
    proc = subprocess.Popen(
        [*CLI, "--flavour", "ardupilot", "--base-port", str(port), "--boot-time", "0",
         "--no-noise", "--seed", "5", "--duration", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert "ready" in [proc.stdout.readline().strip() for _ in range(2)]
        conn = connect(f"tcp:127.0.0.1:{port}")
        assert recv(conn, "HEARTBEAT", 5.0, sysid=1) is not None
        gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        assert command(conn, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 100_000)[0] == 0
        m = recv(conn, "GLOBAL_POSITION_INT", 5.0, sysid=1)
        assert m is not None and m.alt == 488_000 and m.relative_alt == 0
        conn.close()
    finally:
        proc.terminate()
        proc.wait(10)

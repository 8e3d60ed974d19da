"""Fault campaign: what used to leave a vehicle behind, each over real sockets and the real
emulator. Every test ends on what the vehicles themselves report: arrived, or a safe end
state (disarmed on the ground, or holding), never flying on uncommanded.

- a vehicle that cannot arm: the rest fly around it (or, asked, everyone lands);
- a link cut that ends: the vehicle is taken back and completes its flight;
- a stray heartbeat from another sender reusing the sysid: ignored;
- a vehicle switched out of OFFBOARD (its pilot, its own failsafe): no more setpoints;
- Ctrl-C during bring-up: a clean exit with the JSON and summary.json, nobody armed;
- the ground station killed in flight: the failsafes it set land every vehicle;
- after a normal flight the failsafe parameters it set are back as they were.
"""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.results.metrics import summarize
from gcs.scenario.loading import load_scenario
from gcs.swarm.states import Phase
from sim_vehicle_stub.autopilot import px4_custom_mode
from tests.support.gcs_process import GcsProcess
from tests.support.netutil import free_port_block
from tests.support.swarm_flights import PAPER, fly, fly_keeping_emulator, spec_of

POSCTL, AUTO, AUTO_LAND = 3, 4, 6


def _report(name: str, result) -> dict:  # type: ignore[no-untyped-def]
    """The run's summary, and one line for the campaign table (seen with ``pytest -s``)."""
    summary = summarize(result.record)
    sep = summary["min_separation_m"]
    arrived = sum(bool(v["arrived"]) for v in summary["vehicles"])
    print(
        f"campaign: {name}: {arrived}/{len(summary['vehicles'])} arrived, collisions "
        f"{summary['collisions']}, min separation {sep if sep is None else round(sep, 3)} m"
    )
    return summary


def _with_battery(scenario, sysid: int, pct: float):  # type: ignore[no-untyped-def]
    low = [replace(v, battery_pct=pct) if v.sysid == sysid else v for v in scenario.vehicles]
    return replace(scenario, vehicles=low)


async def _until_flying(flight) -> None:  # type: ignore[no-untyped-def]
    while not flight.ctx.stages.started:
        await asyncio.sleep(0.01)


@pytest.mark.timeout(120)
def test_a_vehicle_that_cannot_arm_stays_down_and_the_others_fly_around_it(
    tmp_path: Path,
) -> None:
    # PX4 refuses to arm below BAT_CRIT_THR (7 %)
    scenario = _with_battery(load_scenario(PAPER), 1, 4.0)
    result, emu = fly_keeping_emulator(scenario, "priority", tmp_path, boot_time_s=2.0)
    assert result.error is None
    assert any("vehicle 1 cannot fly" in m for m in result.messages), result.messages
    summary = _report("cannot arm, fly-others", result)
    flown = {v["sysid"]: v for v in summary["vehicles"]}
    assert not flown[1]["arrived"] and all(flown[s]["arrived"] for s in (2, 3, 4, 5))
    assert summary["collisions"] == 0
    for s in range(1, 6):
        assert not emu.state(s).armed and emu.state(s).landed, s


@pytest.mark.timeout(120)
def test_a_vehicle_that_cannot_arm_lands_everyone_when_asked(tmp_path: Path) -> None:
    from gcs.swarm.options import FlightOptions

    scenario = _with_battery(load_scenario(PAPER), 1, 4.0)
    result, emu = fly_keeping_emulator(
        scenario,
        "priority",
        tmp_path,
        boot_time_s=2.0,
        flight=FlightOptions(on_bringup_failure="land-all"),
    )
    assert result.error is not None and "bring-up failed" in result.error
    _report("cannot arm, land-all", result)
    assert all(e["armed"] is False for e in result.end_states), result.end_states
    for s in range(1, 6):
        assert not emu.state(s).armed and emu.state(s).landed, s


@pytest.mark.timeout(120)
def test_a_px4_still_booting_is_refused_with_its_failing_checks(tmp_path: Path) -> None:
    from gcs.swarm.options import FlightOptions

    # stock PX4 can arm ~36 s after boot; given 0.5 s, the bring-up gives up, and why the
    # vehicle is not ready PX4 says only in its arming-check EVENTs
    result, _ = fly_keeping_emulator(
        load_scenario(PAPER),
        "priority",
        tmp_path,
        boot_time_s=36.0,
        flight=FlightOptions(on_bringup_failure="land-all", arm_wait_s=0.5),
    )
    assert result.error is not None and "bring-up failed" in result.error
    assert 'its failing checks: "no attitude estimate yet"' in result.error, result.error
    assert all(e["armed"] is False for e in result.end_states), result.end_states
    # its events and event sequence are messages the link knows, not unknown ids
    for link, stats in result.record.extra["link_stats"].items():
        assert stats["unknown_msgid"] == 0 and stats["rx_packets"] > 0, (link, stats)


@pytest.mark.timeout(150)
def test_a_link_cut_that_ends_gets_the_vehicle_back_and_it_arrives(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    victim = 4
    k = scenario.vehicles.index(spec_of(scenario, victim))
    seen: dict[str, bool] = {}

    async def cut(emulator, flight):  # type: ignore[no-untyped-def]
        await _until_flying(flight)
        await flight.ctx.clock.sleep(2.0)
        emulator.cut_link(5.0, sysid=victim)
        while flight.ctx.phase[k] is not Phase.LOST:
            await asyncio.sleep(0.01)
        seen["lost"] = True

    result, emu = fly_keeping_emulator(
        scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=cut
    )
    assert seen.get("lost") and result.lost == [victim]
    assert any(f"vehicle {victim} re-acquired" in m for m in result.messages), result.messages
    flown = _report("5 s link cut", result)
    assert flown["collisions"] == 0
    assert all(v["arrived"] for v in flown["vehicles"]), flown["vehicles"]
    assert not emu.state(victim).armed and emu.state(victim).landed


@pytest.mark.timeout(120)
def test_a_stray_disarmed_heartbeat_with_the_same_sysid_changes_nothing(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    victim = 2
    k = scenario.vehicles.index(spec_of(scenario, victim))

    async def stray(emulator, flight):  # type: ignore[no-untyped-def]
        await _until_flying(flight)
        link = flight.ctx.links[k]
        port = link.endpoint.port
        mav = mavlink.MAVLink(None, srcSystem=victim, srcComponent=1)
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3
        )
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for _ in range(3):
                sock.sendto(hb.pack(mav), ("127.0.0.1", port))
                await asyncio.sleep(0.05)

    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=stray)
    flown = _report("stray disarmed heartbeat", result)
    assert all(v["arrived"] for v in flown["vehicles"]), flown["vehicles"]
    assert not any(f"vehicle {victim} disarmed before" in m for m in result.messages)


@pytest.mark.timeout(150)
def test_a_vehicle_taken_out_of_offboard_gets_no_more_setpoints(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    pilot, failsafe = 2, 5
    counts: dict[str, int] = {}

    async def switch(emulator, flight):  # type: ignore[no-untyped-def]
        await _until_flying(flight)
        await flight.ctx.clock.sleep(2.0)
        now = emulator.clock.now()
        emulator.autopilot(pilot).cmd_set_mode(1, POSCTL, 0, now, [])  # its pilot takes it
        ap = emulator.autopilot(failsafe)
        ap.custom_mode = px4_custom_mode(AUTO, AUTO_LAND)  # its own battery failsafe, say
        ap.start_land()
        await flight.ctx.clock.sleep(3.0)  # two heartbeats to be believed, then a tick
        counts["pilot"] = emulator.autopilot(pilot).counters["setpoints"]
        counts["failsafe"] = ap.counters["setpoints"]
        await flight.ctx.clock.sleep(3.0)
        counts["pilot_later"] = emulator.autopilot(pilot).counters["setpoints"]
        counts["failsafe_later"] = ap.counters["setpoints"]

    result, emu = fly_keeping_emulator(
        scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=switch
    )
    assert any(f"vehicle {pilot} left OFFBOARD (now POSCTL" in m for m in result.messages)
    assert any(f"vehicle {failsafe} left OFFBOARD (now AUTO.LAND" in m for m in result.messages)
    assert counts["pilot_later"] == counts["pilot"]
    assert counts["failsafe_later"] == counts["failsafe"]
    flown = {v["sysid"]: v for v in _report("POSCTL + AUTO.LAND", result)["vehicles"]}
    assert all(flown[s]["arrived"] for s in (1, 3, 4))
    # the end: the uncommanded one in POSCTL was held and landed too; the failsafe one landed
    for s in range(1, 6):
        assert not emu.state(s).armed and emu.state(s).landed, s


def _sim_vehicle(tmp_path: Path, scenario_dir: Path, *extra: str) -> tuple[subprocess.Popen, int]:
    base = free_port_block(5, "udp")
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "sim_vehicle_stub", "--scenario", str(scenario_dir)),
            *("--base-port", str(base), "--speedup", "4", *extra),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "ready" in line:
            return proc, base
    proc.kill()
    raise AssertionError("sim-vehicle did not start")


def _armed_now(port: int, sysid: int) -> bool:
    """Ask a vehicle of the sim-vehicle process for its heartbeat, as a second GCS would."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=200)
    try:
        hb = conn.recv_match(
            type="HEARTBEAT",
            condition=f"HEARTBEAT.get_srcSystem()=={sysid}",
            blocking=True,
            timeout=10,
        )
        assert hb is not None
        return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        conn.close()


@pytest.mark.timeout(120)
def test_ctrl_c_during_bring_up_exits_cleanly_with_the_json_and_nobody_armed(
    tmp_path: Path,
) -> None:
    emu, base = _sim_vehicle(tmp_path, PAPER, "--boot-time", "30")
    try:
        run = tmp_path / "run"
        args = [str(PAPER), "--speedup", "4", "--json", "--out", str(run)]
        for k in range(5):
            args += ["--connect", f"udpin:127.0.0.1:{base + k}"]
        gcs = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # discovered, arming refused while the emulated EKF boots (30 s): the vehicles'
        # telemetry is in the tlog; on a loaded machine the GCS may take seconds to get there
        tlog = run / "priority.tlog"
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and gcs.poll() is None:
            if tlog.exists() and tlog.stat().st_size > 20_000:
                break
            time.sleep(0.1)
        time.sleep(1.0)
        gcs.send_signal(signal.SIGINT)
        out, err = gcs.communicate(timeout=60)
        assert gcs.returncode == 1, err
        assert "Traceback" not in err
        summary = json.loads(out)
        assert all(not v["arrived"] for v in summary["runs"]["priority"]["vehicles"])
        saved = json.loads((run / "summary.json").read_text())
        assert saved["flights"]["priority"]["stopped"] is True
        for k in range(5):
            assert not _armed_now(base + k, k + 1), k
    finally:
        emu.terminate()
        emu.wait(timeout=10)


@pytest.mark.timeout(150)
def test_gcs_killed_in_flight_the_vehicles_land_by_themselves(tmp_path: Path) -> None:
    emu, base = _sim_vehicle(tmp_path, PAPER, "--boot-time", "2")
    try:
        args = [str(PAPER), "--speedup", "4", "--out", str(tmp_path / "run")]
        for k in range(5):
            args += ["--connect", f"udpin:127.0.0.1:{base + k}"]
        gcs = GcsProcess(args)
        gcs.wait_for("flying priority")
        time.sleep(0.5)
        gcs.proc.kill()  # no stop sequence at all: only the vehicles' own failsafes act
        gcs.proc.wait(timeout=10)
        # offboard loss holds them (COM_OBL_RC_ACT = Hold), the lost GCS heartbeat lands them
        # (NAV_DLL_ACT = Land after COM_DL_LOSS_T), as the GCS set it
        deadline = time.monotonic() + 40
        left = set(range(5))
        while left and time.monotonic() < deadline:
            left = {k for k in left if _armed_now(base + k, k + 1)}
        assert not left, f"still armed: {sorted(s + 1 for s in left)}"
    finally:
        emu.terminate()
        emu.wait(timeout=10)


@pytest.mark.timeout(120)
def test_failsafe_parameters_are_set_for_the_flight_and_restored_after(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    during: dict[str, float] = {}

    async def look(emulator, flight):  # type: ignore[no-untyped-def]
        await _until_flying(flight)
        during["obl"] = float(emulator.autopilot(1).params["COM_OBL_RC_ACT"])
        during["dll"] = float(emulator.autopilot(1).params["NAV_DLL_ACT"])

    result, emu = fly_keeping_emulator(
        scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=look
    )
    assert during == {"obl": 5.0, "dll": 3.0}  # hold on a gap, land once the GCS is gone
    for s in range(1, 6):
        params = emu.autopilot(s).params
        assert (params["COM_OBL_RC_ACT"], params["NAV_DLL_ACT"]) == (0, 0), s
    assert all(v["arrived"] for v in _report("failsafes restored", result)["vehicles"])

"""`gcs fly` against real PX4 SITL (SIH physics): the x10 paper scenario on five instances,
one of them with its home 30 m higher AMSL than the scenario's origin (real GPS altitudes are
off by that much). Heights are flown above each vehicle's own home, so it flies like the
others, and the ground station says once how far off its home is.

A run in which a PX4 reports its own estimator failed (SIH's EKF sometimes does: "High Gyro
Bias", "Compass needs calibration"; the vehicle then drifts off in HOLD) is flown again on
fresh instances, up to three times; any other failure fails the test at once.

Arrival, separation, landing and disarm are asserted, and each drone's travel time in PX4's
own clock (time_boot_ms) within 15 % of the plain `gcs simulate`: PX4 is flown on position +
velocity setpoints (gcs.swarm.position_targets), so neither its drifting velocity estimate
nor its slow velocity loop under SIH moves it off the plan. 15 % is a regression bound, not
the goal: the goal of 10 % held in 12 of 13 fresh-clone runs, and drone 5 (the fastest, PX4
trailing its target by up to 1.6 m) took +10.5 % in the CI of 3f0d570 with the loop on time.
`python benchmarks/sitl_compare.py --autopilot px4` prints each drone's figure.
Skips where PX4 SITL is absent.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.scenario.loading import load_scenario
from gcs.scenario.saving import save_scenario
from swarm_base.vehicle_models import vehicle_model
from tests.support.sitl import battery_blind, loop_overload, px4_sitl, require_px4
from tests.support.sitl_flights import (
    FIRST_INSTANCE,
    X10,
    estimator_failures,
    homes_at_starts,
    run_gcs_fly,
)

#: a drone's travel time may differ this much from the plain simulate's (see the docstring)
REGRESSION_BOUND = 0.15


def fly_x10_on_px4(
    x10: Path, homes: list[tuple[float, float, float]], out: Path
) -> tuple[subprocess.CompletedProcess[str], Path]:
    """One `gcs fly` of the x10 scenario on five fresh PX4 instances; a run that PX4's own
    estimator failed is flown again on fresh instances, up to three times in all."""
    for attempt in range(3):
        run = out.with_name(f"{out.name}-{attempt}")
        with px4_sitl(5, first_instance=FIRST_INSTANCE, homes=homes) as sitl:
            args = [str(x10), "--method", "priority", "--json", "--out", str(run)]
            for url in sitl.connect:
                args += ["--connect", url]
            proc = run_gcs_fly(args)
        failures = estimator_failures(run / "priority.tlog")
        if proc.returncode == 0 or not failures:
            break
        # the simulated vehicle, not the ground station, failed: fly once more on fresh SITL
        print(f"attempt {attempt + 1}: PX4's own estimator failed ({failures[0]}); again")
    return proc, run


@pytest.mark.timeout(900)  # up to three flights of ~100 s when PX4's own estimator fails
def test_x10_paper_scenario_on_five_px4_instances_one_home_30m_off(tmp_path: Path) -> None:
    require_px4()
    x10 = battery_blind(X10, tmp_path)
    scenario = load_scenario(x10)
    homes = [h[:3] for h in homes_at_starts(scenario, amsl_offsets={1: 30.0})]
    proc, out = fly_x10_on_px4(x10, homes, tmp_path / "flight")
    assert proc.returncode == 0, proc.stderr[-3000:]
    offset_lines = [ln for ln in proc.stderr.splitlines() if "origin's altitude" in ln]
    assert len(offset_lines) == 1 and "vehicle 1:" in offset_lines[0], proc.stderr[-3000:]
    print(offset_lines[0])
    run = json.loads(proc.stdout)["runs"]["priority"]
    assert run["collisions"] == 0
    assert run["min_separation_m"] > scenario.collision_distance_m
    # the loop's own timing, shown with any failure below (a starved host flies stale setpoints)
    summary = json.loads((out / "summary.json").read_text())
    loop = loop_overload(summary) or "loop on time"
    for v in run["vehicles"]:
        assert v["arrived"], (v, loop)
        end = v["end"]
        assert end["armed"] is False and end["phase"] == "landed", (end, loop)
        target = next(s.target for s in scenario.vehicles if s.sysid == v["sysid"])
        assert np.linalg.norm(np.array(end["position_m"][:2]) - target[:2]) < 3.0, end
        # never placed 30 m (or 456 m) off: every vehicle ends on the ground. Not to the
        # metre: the end is read when the last vehicle is down, and PX4 re-sets the home of one
        # that disarmed earlier while it sits there (CI of 2026-12-24: vehicle 5, 15 s after
        # "Disarmed by landing", "Preflight Fail: horizontal velocity unstable", a new
        # HOME_POSITION, relative_alt -0.48 -> -2.05 m)
        assert abs(end["position_m"][2]) < 3.0, end
    # the real PX4 flies the law as the plain offline simulator predicts (its position +
    # velocity setpoints hold it on the plan whatever its velocity estimate says), in PX4's
    # own time: SIH runs slower than real time on a loaded machine, which the ground
    # station's clock would count
    plain = {
        v["sysid"]: v["travel_time_s"]
        for v in summarize(simulate(scenario, "priority"))["vehicles"]
    }
    px4_model = simulate(scenario, "priority", model=vehicle_model("px4-sih"))
    fitted = {v["sysid"]: v["travel_time_s"] for v in summarize(px4_model)["vehicles"]}
    flown = {v["sysid"]: v["vehicle_clock"] for v in run["vehicles"]}
    for sysid, clock in flown.items():
        print(
            f"vehicle {sysid}: {clock['travel_time_s']:.2f} s in PX4's clock "
            f"({clock['rate']:.2f}x ours), simulate {plain[sysid]:.2f} s "
            f"({100 * (clock['travel_time_s'] / plain[sysid] - 1):+.1f} %), "
            f"px4-sih sim {fitted[sysid]:.2f} s"
        )
    off = {
        sysid: (clock["travel_time_s"], plain[sysid])
        for sysid, clock in flown.items()
        if abs(clock["travel_time_s"] - plain[sysid]) > REGRESSION_BOUND * plain[sysid]
    }
    assert not off, f"outside {REGRESSION_BOUND:.0%} of simulate: {off}; {loop}"


def test_gcs_killed_mid_flight_px4_holds_then_lands_by_itself(tmp_path: Path) -> None:
    """After SIGKILL of the ground station, the failsafes it set act on the real PX4: the lost
    offboard stream holds the vehicle (COM_OBL_RC_ACT = Hold), the lost GCS heartbeat lands
    it (NAV_DLL_ACT = Land after COM_DL_LOSS_T) and PX4 disarms it on the ground."""
    import signal
    import sys
    import time

    from pymavlink import mavutil

    require_px4()
    full = load_scenario(X10)
    instance = 7
    one = [replace(full.vehicles[3], sysid=instance + 1)]
    scenario_dir = save_scenario(replace(full, name="x10-one", vehicles=one), tmp_path / "one")
    scenario = load_scenario(scenario_dir)
    homes = [h[:3] for h in homes_at_starts(scenario)]
    with px4_sitl(1, first_instance=instance, homes=homes) as sitl:
        fly = [sys.executable, "-m", "gcs", "fly", str(scenario_dir)]
        gcs = subprocess.Popen(
            [*fly, "--connect", sitl.connect[0], "--out", str(tmp_path / "run")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert gcs.stderr is not None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "flying priority" not in gcs.stderr.readline():
            pass
        time.sleep(3.0)
        gcs.send_signal(signal.SIGKILL)
        gcs.wait(timeout=10)
        # watch what the vehicle does on its own, as a second ground station would
        watch = mavutil.mavlink_connection(sitl.connect[0], source_system=201)
        modes: list[str] = []
        disarmed = False
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not disarmed:
            hb = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
            if hb is None or hb.get_srcSystem() != instance + 1:
                continue
            main, sub = (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF
            name = f"{main}.{sub}"
            if not modes or modes[-1] != name:
                modes.append(name)
            disarmed = not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        watch.close()
    assert "4.3" in modes, modes  # AUTO.LOITER: held on the lost stream
    assert "4.6" in modes, modes  # AUTO.LAND: landed on the lost ground station
    assert disarmed, modes


@pytest.mark.timeout(180)
def test_a_px4_still_aligning_is_refused_in_its_own_words(tmp_path: Path) -> None:
    """Stock PX4 arms ~35 s after boot (EKF2's tilt alignment). A flight that gives it 8 s
    is refused, and the error quotes what PX4's arming checks say in its EVENTs, decoded with
    the build's own events metadata; nothing was armed."""
    import sys

    from tests.support.sitl import px4_events_metadata

    require_px4()
    metadata = px4_events_metadata()
    if metadata is None:
        pytest.skip("this PX4 build has no etc/extras/all_events.json.xz")
    full = load_scenario(X10)
    instance = 6
    one = [replace(full.vehicles[0], sysid=instance + 1)]
    scenario_dir = save_scenario(replace(full, name="x10-one", vehicles=one), tmp_path / "one")
    homes = [h[:3] for h in homes_at_starts(load_scenario(scenario_dir))]
    with px4_sitl(1, first_instance=instance, homes=homes) as sitl:
        run = subprocess.run(
            [sys.executable, "-m", "gcs", "fly", str(scenario_dir), "--connect", sitl.connect[0],
             "--out", str(tmp_path / "run"), "--json", "--arm-wait", "8",
             "--on-bringup-failure", "land-all", "--px4-events", str(metadata)],
            capture_output=True, text=True, timeout=150,
        )  # fmt: skip
    assert run.returncode == 1, run.stderr[-2000:]
    error = next(line for line in run.stderr.splitlines() if line.startswith("error:"))
    assert "bring-up failed" in error, error
    assert 'its failing checks: "No valid attitude estimate"' in error, error
    end = [line for line in run.stderr.splitlines() if line.startswith("gcs: end: vehicle 7")]
    assert len(end) == 1 and "disarmed" in end[0], run.stderr[-2000:]

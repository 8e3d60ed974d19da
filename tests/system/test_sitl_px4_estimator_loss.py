"""Real PX4 SITL whose estimator loses its GPS while the ground station flies it.

On a loaded CI machine an SIH instance's EKF sometimes loses its position while being placed;
PX4's own failsafe then descends it (reported as AUTO.LAND) and refuses hold and land ("Switching
to Hold is currently not available"). Here that is made to happen on purpose: once vehicle 3 is
armed in OFFBOARD, GPS fusion is switched off in its EKF2 (``EKF2_GPS_CTRL 0``, through PX4's
own ``param`` client). The ground station must not fly it on, must say what PX4 said, and must
leave every vehicle landed and disarmed; the test suite's own evidence of an estimator failure
(``estimator_failures``) must find it in the tlog. Skips where PX4 SITL is absent.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.scenario.loading import load_scenario
from tests.support.sitl import battery_blind, px4_sitl, require_px4
from tests.support.sitl_flights import (
    FIRST_INSTANCE,
    PX4_OFFBOARD,
    X10,
    estimator_failures,
    homes_at_starts,
    run_gcs_fly,
)

#: the vehicle whose GPS is taken away (sysid; PX4 instance sysid - 1)
VICTIM = 3
#: PX4's GCS link: every instance also sends there (the ground station listens on the API ports)
PX4_GCS_LINK = "udpin:127.0.0.1:14550"


def px4_param_client(launcher: Path, tmp_path: Path) -> Path:
    """PX4's ``param`` shell command for a running instance (the px4 binary named px4-param)."""
    binary = launcher.parent / "bin" / "px4"
    if not binary.exists():
        pytest.skip(f"PX4's binary is not beside its launcher ({binary})")
    client = tmp_path / "px4-param"
    os.symlink(binary.resolve(), client)
    return client


def take_gps_once_armed(
    client: Path, instance: int, done: threading.Event, said: list[str]
) -> None:
    """Wait for the victim's HEARTBEAT armed in OFFBOARD on PX4's GCS link, then switch its
    EKF2 GPS fusion off."""
    link = mavutil.mavlink_connection(PX4_GCS_LINK, source_system=254)
    try:
        while not done.is_set():
            msg = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is None or msg.get_srcSystem() != VICTIM or msg.type == 6:
                continue
            armed = msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if armed and (msg.custom_mode >> 16) & 0xFF == PX4_OFFBOARD:
                args = [str(client), "--instance", str(instance), "set", "EKF2_GPS_CTRL", "0"]
                run = subprocess.run(args, capture_output=True, text=True, timeout=20)
                said.append(f"rc {run.returncode}: {run.stdout.strip()} {run.stderr.strip()}")
                return
    finally:
        link.close()


def test_a_px4_losing_its_position_in_our_hands_is_left_to_its_failsafe_and_all_land(
    tmp_path: Path,
) -> None:
    launcher = require_px4()
    client = px4_param_client(launcher, tmp_path)
    x10 = battery_blind(X10, tmp_path)
    scenario = load_scenario(x10)
    homes = [h[:3] for h in homes_at_starts(scenario, amsl_offsets={1: 30.0})]
    out = tmp_path / "run"
    done, said = threading.Event(), []
    with px4_sitl(5, first_instance=FIRST_INSTANCE, homes=homes) as sitl:
        instance = sitl.sysids.index(VICTIM) + FIRST_INSTANCE
        watcher = threading.Thread(
            target=take_gps_once_armed, args=(client, instance, done, said), daemon=True
        )
        watcher.start()
        args = [str(x10), "--method", "priority", "--json", "--out", str(out)]
        for url in sitl.connect:
            args += ["--connect", url]
        try:
            proc = run_gcs_fly(args)
        finally:
            done.set()
            watcher.join(timeout=30)
    log = proc.stderr[-4000:]
    assert said and said[0].startswith("rc 0"), (said, log)
    # the vehicle its failsafe took is not flown on, and the line says what PX4 said
    left = [ln for ln in proc.stderr.splitlines() if f"vehicle {VICTIM} left OFFBOARD" in ln]
    assert left, log
    print("\n".join(ln for ln in proc.stderr.splitlines() if "left OFFBOARD" in ln or "FAIL" in ln))
    assert "AUTO.LAND" in left[0] and 'vehicle says "Failsafe activated"' in left[0], log
    assert proc.returncode == 1, log  # refused, or flown without it: not a clean flight
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"]["priority"]["collisions"] == 0
    # every vehicle disarmed on the ground: landed, or never armed at all (stock PX4 arms ~36 s
    # after boot and the five start 3 s apart, so the bring-up can be refused before the last
    # is armed: CI of 19e87b2, vehicle 5 still "waiting", disarmed in AUTO.LOITER)
    for end in summary["flights"]["priority"]["end_states"]:
        assert end["armed"] is False and end["phase"] in ("landed", "waiting"), (end, log)
    # the suite's evidence that the simulated vehicle, not the ground station, failed
    failures = estimator_failures(out / "priority.tlog")
    assert any(f.startswith(f"vehicle {VICTIM}:") for f in failures), (failures, log)

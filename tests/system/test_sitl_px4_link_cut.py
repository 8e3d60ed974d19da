"""Real PX4 SITL: one vehicle's link cut for 5 s in flight, both ways (a radio dropping out).

The ground station calls it lost after 3 s without a heartbeat and avoids it where it was.
What PX4 does meanwhile (its offboard-loss failsafe) is not seen through the cut: its first
heartbeat after the cut already says OFFBOARD again (PX4 1.15 returns to the intended mode once
setpoints flow). The ground station takes it back, and every vehicle arrives and lands with no
collision.
A run that PX4's own estimator failed (``estimator_failures``) is flown once more on fresh
instances. Skips where PX4 SITL is absent.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from tests.support.gcs_process import GcsProcess
from tests.support.netutil import free_udp_port
from tests.support.sitl import battery_blind, px4_sitl, require_px4
from tests.support.sitl_flights import FIRST_INSTANCE, X10, estimator_failures, homes_at_starts
from tests.support.udp_relay import CuttableUdpRelay

#: the vehicle whose link is cut (sysid), how long into the flight, for how long (wall s)
VICTIM, CUT_AFTER_S, CUT_FOR_S = 3, 3.0, 5.0


def fly_with_a_cut(
    x10: Path, homes: list[tuple[float, float, float]], out: Path
) -> tuple[int, str]:
    """One `gcs fly` of the x10 scenario on fresh PX4 instances, the victim's link relayed and
    cut once in flight; (exit code, stderr)."""
    with px4_sitl(5, first_instance=FIRST_INSTANCE, homes=homes) as sitl:
        k = sitl.sysids.index(VICTIM)
        gcs_port = free_udp_port()
        urls = list(sitl.connect)
        urls[k] = f"udpin:127.0.0.1:{gcs_port}"
        with CuttableUdpRelay(14540 + FIRST_INSTANCE + k, gcs_port) as relay:
            args = [str(x10), "--method", "priority", "--json", "--out", str(out)]
            for url in urls:
                args += ["--connect", url]
            gcs = GcsProcess(args)
            try:
                gcs.wait_for("flying priority", timeout_s=240)
                time.sleep(CUT_AFTER_S)
                relay.cut.set()
                time.sleep(CUT_FOR_S)
                relay.cut.clear()
                rc = gcs.finish(timeout_s=300)
            finally:
                if gcs.proc.poll() is None:
                    gcs.proc.kill()
                    gcs.proc.wait()
            assert relay.dropped > 0, "the cut dropped nothing"
    return rc, "\n".join(gcs.lines)


def test_a_px4_whose_link_drops_out_for_5_s_is_taken_back_and_all_arrive(tmp_path: Path) -> None:
    require_px4()
    x10 = battery_blind(X10, tmp_path)
    from gcs.scenario.loading import load_scenario

    scenario = load_scenario(x10)
    homes = [h[:3] for h in homes_at_starts(scenario, amsl_offsets={1: 30.0})]
    for attempt in range(2):
        out = tmp_path / f"run{attempt}"
        rc, err = fly_with_a_cut(x10, homes, out)
        failures = estimator_failures(out / "priority.tlog")
        if rc == 0 or not failures:
            break
        print(f"attempt {attempt + 1}: PX4's own estimator failed ({failures[0]}); again")
    log = err[-3000:]
    assert rc == 0, log
    assert f"LINK LOST: vehicle {VICTIM}" in err, log
    assert f"vehicle {VICTIM} re-acquired in OFFBOARD" in err, log
    summary = json.loads((out / "summary.json").read_text())
    run = summary["runs"]["priority"]
    assert run["collisions"] == 0
    assert run["min_separation_m"] > scenario.collision_distance_m
    for v in run["vehicles"]:
        assert v["arrived"], (v, log)
        assert v["end"]["armed"] is False and v["end"]["phase"] == "landed", (v["end"], log)

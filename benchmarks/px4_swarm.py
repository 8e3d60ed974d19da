"""Bring-up and flight of a held-out crossing on N real PX4 SITL instances, tried K times.

A random crossing (``gcs.scenario.random_crossings``, a seed no test uses) at ten times the
paper's scale, as the x10 scenario is (collision 1.5 m, safe 5 m, 2-3.5 m/s cruise, 5 m start
altitude), flown by `gcs fly` on N fresh PX4 instances per try, homes at the starts. Prints per
try whether bring-up came through, arrivals, collisions, minimum separation, bring-up time and
each drone's travel time in PX4's own clock against the plain `gcs simulate`, then the count
of tries that came up and flew.

    python benchmarks/px4_swarm.py [--count 8] [--tries 10] [--seed 31] [--setpoint KIND]

Needs PX4 SITL (../shared/px4-sitl or PX4_SITL); each instance takes ~13 % of a core.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.offline import simulate  # noqa: E402
from gcs.results.metrics import summarize  # noqa: E402
from gcs.scenario.loading import load_scenario  # noqa: E402
from gcs.scenario.model import Scenario  # noqa: E402
from gcs.scenario.random_crossings import random_crossing  # noqa: E402
from gcs.scenario.saving import save_scenario  # noqa: E402
from gcs.swarm.options import SETPOINT_KINDS  # noqa: E402
from tests.support.sitl import px4_sitl, require_px4  # noqa: E402
from tests.support.sitl_flights import homes_at_starts  # noqa: E402

SCALE = 10.0


def crossing_x10(n: int, seed: int) -> Scenario:
    """The paper-scale random crossing, ten times larger and faster, flown 5 m up."""
    small = random_crossing(n, seed, cruise_mps=(0.2, 0.35))
    vehicles = []
    for v in small.vehicles:
        start = v.start * SCALE
        start[2] = 5.0
        vehicles.append(
            replace(
                v, start=start, route=v.route * SCALE, cruise_speed_mps=v.cruise_speed_mps * SCALE
            )
        )
    law = {"target_clearance": 1.5, "arrival_radius": 1.8}
    return replace(
        small,
        name=f"px4-crossing-{n}-seed{seed}-x10",
        collision_distance_m=1.5,
        safe_distance_m=5.0,
        vehicles=vehicles,
        extra={**small.extra, "law": law},
    )


def one_try(scenario_dir: Path, setpoint: str, out: Path) -> dict:
    scenario = load_scenario(scenario_dir)
    homes = [h[:3] for h in homes_at_starts(scenario)]
    t0 = time.monotonic()
    with px4_sitl(len(homes), homes=homes) as sitl:
        args = [sys.executable, "-m", "gcs", "fly", str(scenario_dir), "--method", "priority"]
        args += ["--json", "--out", str(out), "--setpoint", setpoint]
        for url in sitl.connect:
            args += ["--connect", url]
        proc = subprocess.run(args, capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    result: dict = {"rc": proc.returncode, "wall_s": wall}
    try:
        run = json.loads(proc.stdout)["runs"]["priority"]
    except (json.JSONDecodeError, KeyError):
        result["error"] = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        return result
    summary = json.loads((out / "summary.json").read_text())
    flight = summary["flights"]["priority"]
    result.update(
        arrived=sum(v["arrived"] for v in run["vehicles"]),
        n=len(run["vehicles"]),
        collisions=run["collisions"],
        min_sep=run["min_separation_m"],
        error=flight.get("error"),
        times={v["sysid"]: v["vehicle_clock"]["travel_time_s"] for v in run["vehicles"]},
        bringup_s=(flight.get("flight_phase") or {}).get("bringup_s"),
    )
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--tries", type=int, default=10)
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--setpoint", choices=SETPOINT_KINDS, default="auto")
    a = ap.parse_args()
    require_px4()
    if not 1 <= a.count <= 10:
        raise SystemExit("--count: 1-10 PX4 instances (above 9 they share one UDP port)")
    with tempfile.TemporaryDirectory() as tmp:
        scenario_dir = save_scenario(crossing_x10(a.count, a.seed), Path(tmp) / "scenario")
        scenario = load_scenario(scenario_dir)
        plain = {
            v["sysid"]: v["travel_time_s"]
            for v in summarize(simulate(scenario, "priority"))["vehicles"]
        }
        print(f"{scenario.name}: simulate {plain}")
        good = 0
        for k in range(a.tries):
            r = one_try(scenario_dir, a.setpoint, Path(tmp) / f"try{k}")
            flew = r.get("arrived") == r.get("n") and r.get("collisions") == 0
            good += bool(flew and r["rc"] == 0)
            times = r.get("times") or {}
            rel = {
                s: round(100 * (t / plain[s] - 1), 1) for s, t in times.items() if t and plain[s]
            }
            worst = max((abs(x) for x in rel.values()), default=float("nan"))
            print(
                f"try {k + 1}: rc {r['rc']}, arrived {r.get('arrived')}/{r.get('n')}, "
                f"collisions {r.get('collisions')}, min sep {r.get('min_sep')}, "
                f"worst time vs simulate {worst:.1f} %, wall {r['wall_s']:.0f} s"
                + (f", error: {r['error']}" if r.get("error") else "")
            )
            print(f"    per drone % vs simulate: {rel}")
        print(f"came up and flew (all arrived, 0 collisions, exit 0): {good} of {a.tries}")


if __name__ == "__main__":
    main()

"""One scenario three ways: real autopilot SITL, the built-in emulator, the offline simulator.

Prints, per method and drone, travel time / distance / avoids from each, plus each run's
minimum separation and wall time, so a user sees how far the emulator and `gcs simulate`
predict what a real autopilot does. Homes are the start points on the ground. The offline
simulator flies the default point-mass vehicle and, where one is given (PX4's default: px4-sih),
a measured vehicle profile too (``swarm_base/vehicle_models.py``); times are relative to each.

    python benchmarks/sitl_compare.py [SCENARIO] [--autopilot ardupilot|px4] [--speedup S]
        [--profile NAME] [--keep DIR] [--setpoint auto|velocity|position-velocity]

Needs ArduCopter SITL (../shared/sitl or ARDUPILOT_SITL) or PX4 SITL (../shared/px4-sitl or
PX4_SITL); PX4 SITL runs in real time only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.offline import simulate  # noqa: E402
from gcs.results.metrics import summarize  # noqa: E402
from gcs.scenario.loading import load_scenario  # noqa: E402
from gcs.swarm.options import SETPOINT_KINDS  # noqa: E402
from swarm_base.vehicle_models import MODEL_NAMES, vehicle_model  # noqa: E402
from tests.support.sitl import ardupilot_sitl, px4_sitl  # noqa: E402
from tests.support.sitl_flights import homes_at_starts  # noqa: E402


def _gcs(args: list[str]) -> tuple[dict[str, Any], float]:
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", *args], capture_output=True, text=True, timeout=1800
    )
    wall = time.monotonic() - t0
    if not proc.stdout.strip():
        raise SystemExit(f"gcs {args[0]} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stdout), wall


def sitl_run(
    scenario_dir: Path,
    method: str,
    autopilot: str,
    speedup: float,
    keep: Path | None = None,
    setpoint: str = "auto",
) -> tuple:
    scenario = load_scenario(scenario_dir)
    homes = homes_at_starts(scenario)
    with tempfile.TemporaryDirectory() as tmp:
        out = str(keep / f"{autopilot}-{method}") if keep else tmp
        if autopilot == "px4":
            ctx = px4_sitl(len(homes), homes=[h[:3] for h in homes])
            speedup = 1.0
        else:
            ctx = ardupilot_sitl(len(homes), homes=homes, speedup=speedup)
        with ctx as sitl:
            args = ["fly", str(scenario_dir), "--method", method, "--json", "--out", out]
            args += ["--speedup", str(speedup), "--setpoint", setpoint]
            for url in sitl.connect:
                args += ["--connect", url]
            data, wall = _gcs(args)
    return data["runs"][method], wall


def emulator_run(
    scenario_dir: Path, method: str, autopilot: str, speedup: float, setpoint: str = "auto"
) -> tuple:
    with tempfile.TemporaryDirectory() as out:
        args = ["demo", str(scenario_dir), "--method", method, "--flavour", autopilot]
        args += ["--setpoint", setpoint]
        args += ["--speedup", str(speedup), "--json", "--out", out]
        data, wall = _gcs(args)
    return data["runs"][method], wall


def sim_run(scenario_dir: Path, method: str, model_name: str = "point-mass") -> tuple:
    t0 = time.monotonic()
    run = summarize(simulate(load_scenario(scenario_dir), method, model=vehicle_model(model_name)))
    return run, time.monotonic() - t0


def _cell(v: dict[str, Any]) -> str:
    t = v["travel_time_s"]
    t_text = f"{t:6.2f}" if t is not None else "   -  "
    avoids = v["avoids"] if v["avoids"] is not None else "-"
    return f"{t_text} {v['travel_distance_m']:6.1f} {avoids:>4}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "missions/paper-scenario-1-x10"))
    ap.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    ap.add_argument("--speedup", type=float, default=3.0)
    ap.add_argument("--method", choices=("classic", "priority", "both"), default="both")
    ap.add_argument(
        "--profile",
        choices=MODEL_NAMES,
        default=None,
        help="vehicle profile for a second offline run (default: px4-sih for PX4, none else)",
    )
    ap.add_argument("--keep", type=Path, default=None, help="keep the SITL flights' logs here")
    ap.add_argument(
        "--setpoint",
        choices=SETPOINT_KINDS,
        default="auto",
        help="what the ground station sends (gcs fly --setpoint), on SITL and the emulator",
    )
    a = ap.parse_args()
    scenario_dir = Path(a.scenario)
    methods = ["classic", "priority"] if a.method == "both" else [a.method]
    prof = a.profile or ("px4-sih" if a.autopilot == "px4" else "point-mass")
    for method in methods:
        runs = {
            "SITL": sitl_run(scenario_dir, method, a.autopilot, a.speedup, a.keep, a.setpoint),
            "emulator": emulator_run(scenario_dir, method, a.autopilot, a.speedup, a.setpoint),
            "simulate": sim_run(scenario_dir, method),
        }
        refs = ["simulate"]
        if prof != "point-mass":
            runs[f"sim {prof}"] = sim_run(scenario_dir, method, prof)
            refs.append(f"sim {prof}")
        print(
            f"\n{method} ({a.autopilot}, --setpoint {a.setpoint}) — per drone: "
            "travel time s, distance m, avoids"
        )
        print(
            "drone | "
            + " | ".join(f"{k:^18}" for k in runs)
            + " | "
            + "; ".join(f"time vs {r}: SITL, emu" for r in refs)
        )
        for k, v in enumerate(runs["SITL"][0]["vehicles"]):
            cells = [_cell(r[0]["vehicles"][k]) for r in runs.values()]
            rels = []
            for r in refs:
                ref = {u["sysid"]: u for u in runs[r][0]["vehicles"]}[v["sysid"]]["travel_time_s"]
                rel = []
                for name in ("SITL", "emulator"):
                    t = runs[name][0]["vehicles"][k]["travel_time_s"]
                    rel.append(f"{100 * (t - ref) / ref:+.1f} %" if t and ref else "-")
                rels.append(", ".join(rel))
            print(f"{v['sysid']:>5} | " + " | ".join(cells) + " | " + "; ".join(rels))
        for name, (run, wall) in runs.items():
            sep = run["min_separation_m"]
            print(
                f"  {name:9s} min separation "
                + (f"{sep:.2f} m" if sep is not None else "n/a (no flight)")
                + f", collisions {run['collisions']}, wall {wall:.1f} s"
            )


if __name__ == "__main__":
    main()

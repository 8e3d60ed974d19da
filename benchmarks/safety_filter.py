"""Time the separation filter beside the law step it follows, for N = 200, 1000 and 5000.

The swarm is the one of benchmarks/law_step.py (N drones at random in a square of side
sqrt(N) m, a 2 m altitude band, every drone crossing it at 0.3 m/s), flown a few ticks
with the priority law so that velocities and the previous command are those of a real tick.
Printed: mean milliseconds of FlockController.step with the filter off (the law alone), of
the filter call alone (SeparationFilter.__call__ inside the same steps), the pairs that
took part in the solve and the drones it changed. Goals: filter <= 2 ms at N = 1000, <= 15
ms at N = 5000. Run:  python benchmarks/safety_filter.py [--quick] [--cpu]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from law_step import RANKS, swarm

from gcs.control import FlockController, LawConfig
from gcs.control.separation_filter import SeparationFilter


class TimedFilter(SeparationFilter):
    """The filter, with the time and size of every call kept."""

    def __init__(self, *args, clock=time.perf_counter, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.clock = clock
        self.calls: list[tuple[float, int, int]] = []

    def __call__(self, *args, **kwargs):
        t0 = self.clock()
        res = super().__call__(*args, **kwargs)
        self.calls.append((self.clock() - t0, res.constraints, int(res.active.sum())))
        return res


def run(n: int, steps: int, cfg: LawConfig, clock) -> tuple[float, float, float, float]:
    """(law ms, filter ms, pairs solved, drones changed) per step, best of 4 batches."""
    specs, p, battery = swarm(n)
    out = []
    for use_filter in (False, True):
        c = replace(cfg, filter=use_filter)
        ctrl = FlockController("priority", specs, RANKS, c, neighbor_mode="auto")
        timed = TimedFilter(c, False, clock=clock)
        ctrl.filter = timed
        q, v = p.copy(), np.zeros((n, 3))
        dt = 0.05
        for _ in range(5):  # warm-up: velocities and previous commands of a flying swarm
            cmd = ctrl.step(0.0, dt, q, v, battery)
            v = cmd.v_cmd
            q = q + v * dt
        timed.calls.clear()
        per = max(1, steps // 4)
        means = []
        for b in range(4):
            total = 0.0
            for k in range(per):
                t0 = clock()
                cmd = ctrl.step((b * per + k) * dt, dt, q, v, battery)
                total += clock() - t0
                v = cmd.v_cmd
                q = q + v * dt
            means.append(total / per)
        if not use_filter:
            out.append(min(means))
        else:
            calls = np.array(timed.calls)
            batches = calls[: 4 * per, 0].reshape(4, per).mean(axis=1)
            out += [float(batches.min()), float(calls[:, 1].mean()), float(calls[:, 2].mean())]
    return out[0], out[1], out[2], out[3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (for a smoke run)")
    ap.add_argument("--cpu", action="store_true", help="process CPU time, not wall")
    args = ap.parse_args()
    clock = time.process_time if args.cpu else time.perf_counter
    steps = 20 if args.quick else 100
    cfg = LawConfig()
    print(f"separation filter: {'process CPU' if args.cpu else 'wall'} ms per step (1 thread),")
    print("best of 4 batch means; law = FlockController.step with the filter off;")
    print("filter = the filter call alone; pairs = pairs in the solve; changed = drones changed")
    print(f"{'N':>6} {'law':>9} {'filter':>9} {'goal':>6} {'pairs':>7} {'changed':>8}")
    for n, goal in ((200, None), (1000, 2.0), (5000, 15.0)):
        law, filt, pairs, changed = run(n, steps if n <= 1000 else max(8, steps // 2), cfg, clock)
        g = f"{goal:6.1f}" if goal else f"{'':>6}"
        print(f"{n:>6} {law * 1e3:9.3f} {filt * 1e3:9.3f} {g} {pairs:7.1f} {changed:8.1f}")


if __name__ == "__main__":
    main()

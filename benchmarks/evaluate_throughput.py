"""Throughput of `gcs evaluate`: 1000 runs of 12-drone random crossings (target: < 60 s on 2 cores).

Prints wall time, runs per second, and how the runs ended. The runs go through the same path as
the CLI (batched swarms, dask LocalCluster for more than one worker); ``--unbatched`` times a
sample of runs flown one by one with ``gcs.offline.simulate`` for comparison.
"""

from __future__ import annotations

import argparse
import time

from gcs.evaluate.runner import evaluate
from gcs.evaluate.runs import RunSpec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--method", default="priority")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch-drones", type=int, default=1200)
    ap.add_argument("--unbatched", type=int, default=0, help="also time this many runs alone")
    args = ap.parse_args()
    specs = [RunSpec("crossing", args.n, s, args.method) for s in range(args.runs)]
    t0 = time.perf_counter()
    rows = list(evaluate(specs, workers=args.workers, batch_drones=args.batch_drones))
    wall = time.perf_counter() - t0
    arrived = sum(r["arrived"] for r in rows) / sum(r["n"] for r in rows)
    print(
        f"{len(rows)} runs of {args.n}-drone crossings ({args.method}, filter on), "
        f"{args.workers} worker(s), {args.batch_drones} drones per batch: {wall:.1f} s wall, "
        f"{len(rows) / wall:.1f} runs/s"
    )
    print(
        f"  collisions {sum(r['collisions'] for r in rows)}, arrival {100 * arrived:.2f}%, "
        f"timed out {sum(r['timed_out'] for r in rows)}, stalls {sum(r['stalls'] for r in rows)}"
    )
    if args.unbatched:
        from gcs.evaluate.families import family_scenario
        from gcs.evaluate.runs import family_law
        from gcs.offline import simulate

        t0 = time.perf_counter()
        for s in specs[: args.unbatched]:
            sc = family_scenario(s.family, s.n, s.seed)
            simulate(sc, s.method, cfg=family_law(sc, s), seed=s.seed)
        per = (time.perf_counter() - t0) / args.unbatched
        print(f"  unbatched, one process: {per:.2f} s per run -> {per * args.runs:.0f} s for all")


if __name__ == "__main__":
    main()

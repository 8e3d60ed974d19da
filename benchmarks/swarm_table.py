"""One table of every evaluator family x size x method: priority, classic and the ORCA peer.

Flies `gcs evaluate`'s runs (filter on, ideal link) and prints, per family, size and method,
the arrival rate, stalls, collisions (pairs below the collision distance), the minimum
separation over all runs, the makespan ratio (last arrival / slowest planned straight-line
time; mean and worst, only where everyone arrived) and the urgent classes' (rank 1-2) 95th
percentile delay (% of the planned time) and detour (% of the planned distance).
``--readme`` writes the table into README.md between its ``swarm-table`` markers, so the
README's table is this script's output, not typed by hand.

    python benchmarks/swarm_table.py [--sizes 12,50,200] [--seeds 10] [--workers 2] [--readme]

ORCA needs pyrvo (``pip install ".[orca]"``); without it the table has our two laws only.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.evaluate.families import FAMILIES  # noqa: E402
from gcs.evaluate.runner import build_specs, evaluate, planar_peer_skips  # noqa: E402
from gcs.evaluate.runs import PEER_ORCA  # noqa: E402
from gcs.evaluate.summary import summarize_rows  # noqa: E402

START, END = "<!-- swarm-table:start -->", "<!-- swarm-table:end -->"
METHOD_ORDER = {"priority": 0, "classic": 1, PEER_ORCA: 2}


def _f(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def markdown(summaries: list[dict], header: str) -> str:
    """The summaries as one markdown table (family, N, method order)."""
    lines = [
        header,
        "",
        "| family | N | method | arrived | stalls | collisions | min sep m | makespan × "
        "mean/max | rank 1-2 p95 delay % / detour % |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    rows = sorted(summaries, key=lambda s: (s["family"], s["n"], METHOD_ORDER[s["method"]]))
    for s in rows:
        lines.append(
            f"| {s['family']} | {s['n']} | {s['method']} | {100 * s['arrival_rate']:.1f} % | "
            f"{s['stalls']} | {s['collisions']} | {_f(s['sep_min'])} | "
            f"{_f(s['makespan_mean'])}/{_f(s['makespan_max'])} | "
            f"{_f(s['urgent_delay_p95_pct'], 1)} / {_f(s['urgent_detour_p95_pct'], 1)} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families", default="all")
    ap.add_argument("--sizes", default="12,50")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-orca", action="store_true", help="our two laws only")
    ap.add_argument("--readme", action="store_true", help="write the table into README.md")
    args = ap.parse_args()
    fams = list(FAMILIES) if args.families == "all" else args.families.split(",")
    sizes = [int(x) for x in args.sizes.split(",")]
    methods = ["priority", "classic"]
    if not args.no_orca:
        try:
            import pyrvo  # noqa: F401

            methods.append(PEER_ORCA)
        except ImportError:
            print("pyrvo not installed: no ORCA rows (pip install '.[orca]')", file=sys.stderr)
    specs = build_specs(fams, sizes, range(args.seeds), methods, [True], (0.0, 0, 0.0), {})
    t0 = time.perf_counter()
    rows = list(evaluate(specs, workers=args.workers))
    wall = time.perf_counter() - t0
    chosen = "" if args.families == "all" else f" --families {args.families}"
    header = (
        f"`python benchmarks/swarm_table.py{chosen} --sizes {args.sizes} --seeds {args.seeds}` "
        f"({len(rows)} runs, seeds 0-{args.seeds - 1}, filter on, ideal link; {wall:.0f} s "
        f"on {args.workers} worker(s))"
        + (
            f"; ORCA flies in the plane, so not on {', '.join(skipped)}:"
            if PEER_ORCA in methods and (skipped := planar_peer_skips(fams))
            else ":"
        )
    )
    table = markdown(summarize_rows(rows), header)
    print(table)
    if args.readme:
        readme = ROOT / "README.md"
        text = readme.read_text()
        if START not in text or END not in text:
            raise SystemExit(f"README.md has no {START} ... {END} block")
        block = f"{START}\n{table}\n{END}"
        readme.write_text(re.sub(f"{START}.*?{END}", lambda _: block, text, flags=re.S))
        print("README.md updated", file=sys.stderr)


if __name__ == "__main__":
    main()

"""`gcs tune`: Optuna over chosen law constants; prints a [law] table and defaults vs tuned."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from gcs.cli.common import exit_bad_input
from gcs.cli.evaluate import EvalMethod, parse_families, parse_sizes


def tune(
    family: Annotated[str, typer.Option("--family", "-f", help="Training families.")] = "crossing",
    sizes: Annotated[str, typer.Option("--sizes", "-n", help="Drone counts.")] = "12",
    seeds: Annotated[int, typer.Option("--seeds", help="Training seeds (0 ...).")] = 4,
    holdout: Annotated[
        int, typer.Option("--holdout", help="Held-out seeds, after the training ones.")
    ] = 4,
    method: Annotated[EvalMethod, typer.Option("--method", "-m", help="Law.")] = (
        EvalMethod.priority
    ),
    params: Annotated[
        str, typer.Option("--params", help="Constants to search, comma-separated.")
    ] = "k3,r_avoid,r_miss,return_tau,filter_side_gain",
    trials: Annotated[int, typer.Option("--trials", help="Trials, the defaults first.")] = 20,
    timeout: Annotated[float, typer.Option("--timeout", help="Wall-clock limit, s.")] = 600.0,
    sampler_seed: Annotated[int, typer.Option("--sampler-seed", help="Optuna's seed.")] = 0,
    workers: Annotated[int, typer.Option("--workers", help="Local worker processes.")] = 1,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Existing dask scheduler address.")
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Write the [law] TOML.")] = None,
) -> None:
    """Tune law constants for 0 collisions, 0 stalls and the least urgency-weighted delay."""
    from gcs.evaluate.tune import SPACE

    fams = parse_families(family)
    ns = parse_sizes(sizes)
    names = [p.strip() for p in params.split(",") if p.strip()]
    bad = [p for p in names if p not in SPACE]
    if bad or not names:
        raise exit_bad_input(f"--params: cannot tune {', '.join(bad) or params!r} "
                             f"(tunable: {', '.join(SPACE)})")  # fmt: skip
    if not 1 <= seeds <= 10_000 or not 1 <= holdout <= 10_000:
        raise exit_bad_input("--seeds and --holdout must be in [1, 10000]")
    if not 1 <= trials <= 10_000:
        raise exit_bad_input(f"--trials must be in [1, 10000], got {trials}")
    if not 0 < timeout <= 86_400:
        raise exit_bad_input(f"--timeout must be in (0, 86400] s, got {timeout}")
    if not 1 <= workers <= 512:
        raise exit_bad_input(f"--workers must be in [1, 512], got {workers}")
    methods = ["classic", "priority"] if method is EvalMethod.both else [method.value]
    grid = (fams, ns)
    from gcs.evaluate.runner import build_specs

    train = build_specs(*grid, range(seeds), methods, [True], (0.0, 0, 0.0), {})
    held = build_specs(*grid, range(seeds, seeds + holdout), methods, [True], (0.0, 0, 0.0), {})

    from gcs.evaluate.runner import session
    from gcs.evaluate.tune import law_toml, score, tune, with_law

    def tell(k: int, s: object) -> None:
        print(f"trial {k}: {s}", file=sys.stderr)

    with session(workers, scheduler) as run:
        res = tune(
            run, train, names, trials=trials, timeout_s=timeout, seed=sampler_seed, on_trial=tell
        )
        held_default = score(run(with_law(held, res.defaults), 1200, None))
        held_tuned = score(run(with_law(held, res.law), 1200, None))
    note = (
        f"gcs tune: {family} N={sizes} {method.value}, {seeds} training seeds, {res.trials} trials"
    )
    text = law_toml(res.law, note)
    if out is not None:
        out.write_text(text)
    print(text)
    _print_comparison(res, held_default, held_tuned)


def _print_comparison(res: object, held_default: object, held_tuned: object) -> None:
    from rich import box
    from rich.console import Console
    from rich.table import Table

    from gcs.evaluate.tune import Score, TuneResult

    assert isinstance(res, TuneResult)
    assert isinstance(held_default, Score) and isinstance(held_tuned, Score)
    t = Table(title="defaults vs tuned", title_justify="left", box=box.SIMPLE_HEAD)
    for col in ("", "train default", "train tuned", "held-out default", "held-out tuned"):
        t.add_column(col, justify="right" if col else "left")
    cols = (res.train_default, res.train_tuned, held_default, held_tuned)
    for p in res.law:
        t.add_row(p, f"{res.defaults[p]:.4g}", f"{res.law[p]:.4g}", "", "")
    t.add_row("objective (weighted delay s/run)", *(f"{s.objective:.1f}" for s in cols))
    t.add_row("collisions", *(str(s.collisions) for s in cols))
    t.add_row("stalls", *(str(s.stalls) for s in cols))
    t.add_row("arrival", *(f"{100 * s.arrival_rate:.1f}%" for s in cols))
    fmt = lambda x: "—" if x is None else f"{x:.2f}"  # noqa: E731
    t.add_row("urgent delay s (mean)", *(fmt(s.urgent_delay_s) for s in cols))
    t.add_row("all delay s (mean)", *(fmt(s.mean_delay_s) for s in cols))
    t.add_row("min separation m", *(fmt(s.min_separation_m) for s in cols))
    Console(width=160).print(t)

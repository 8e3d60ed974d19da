"""`gcs evaluate`: Monte Carlo over scenario families, one JSON line per run and summary tables."""

from __future__ import annotations

import json
import sys
import tomllib
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from gcs.cli.common import check_number, exit_bad_input

if TYPE_CHECKING:
    from gcs.evaluate.runs import RunSpec


class EvalMethod(StrEnum):
    classic = "classic"
    priority = "priority"
    both = "both"


class EvalPeer(StrEnum):
    orca = "orca"


class FilterChoice(StrEnum):
    on = "on"
    off = "off"
    both = "both"


MAX_SEEDS = 100_000


def parse_families(text: str) -> list[str]:
    """Comma-separated family names, or ``all``; an unknown name is bad input."""
    from gcs.evaluate.families import FAMILIES

    names = [f.strip() for f in text.split(",") if f.strip()]
    if names == ["all"]:
        return list(FAMILIES)
    unknown = [f for f in names if f not in FAMILIES]
    if unknown or not names:
        raise exit_bad_input(
            f"--family: unknown family {', '.join(unknown) or repr(text)} "
            f"(known: {', '.join(FAMILIES)}, or all)"
        )
    return names


def parse_sizes(text: str) -> list[int]:
    """Comma-separated drone counts, each within the families' bounds."""
    from gcs.evaluate.families import MAX_N, MIN_N

    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise exit_bad_input(f"--sizes: not a list of integers: {text!r}") from None
    bad = [n for n in sizes if not MIN_N <= n <= MAX_N]
    if bad or not sizes:
        raise exit_bad_input(f"--sizes: each size must be in [{MIN_N}, {MAX_N}], got {text!r}")
    return sizes


def load_law_table(path: Path | None) -> dict[str, Any]:
    """The ``[law]`` table of a TOML file (e.g. what `gcs tune` wrote), checked by name/type."""
    if path is None:
        return {}
    from gcs.control import LawConfig

    try:
        law = tomllib.loads(path.read_text()).get("law", {})
        LawConfig().with_overrides(law, check=False)
    except (OSError, tomllib.TOMLDecodeError, ValueError, AttributeError) as exc:
        raise exit_bad_input(f"--law {path}: {exc}") from None
    if not isinstance(law, dict):
        raise exit_bad_input(f"--law {path}: [law] must be a table")
    return law


def evaluate(
    family: Annotated[
        str, typer.Option("--family", "-f", help="Families, comma-separated, or all.")
    ] = "all",
    sizes: Annotated[str, typer.Option("--sizes", "-n", help="Drone counts, e.g. 12,50.")] = "12",
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per family, size, method.")] = 5,
    seed_start: Annotated[int, typer.Option("--seed-start", min=0, help="First seed.")] = 0,
    method: Annotated[EvalMethod, typer.Option("--method", "-m", help="Law(s).")] = (
        EvalMethod.both
    ),
    filter_: Annotated[
        FilterChoice,
        typer.Option("--filter", help="Separation filter: on, off, or both (before/after)."),
    ] = FilterChoice.on,
    noise: Annotated[float, typer.Option("--noise", help="Position noise sigma, m.")] = 0.0,
    latency_ticks: Annotated[
        int, typer.Option("--latency-ticks", help="Telemetry delay in control ticks (20 Hz).")
    ] = 0,
    loss: Annotated[float, typer.Option("--loss", help="Telemetry sample loss probability.")] = 0.0,
    law: Annotated[
        Path | None, typer.Option("--law", help="TOML file whose [law] table overrides the law.")
    ] = None,
    time_factor: Annotated[
        float,
        typer.Option("--time-factor", help="Run limit: this x the slowest planned flight + 30 s."),
    ] = 3.0,
    workers: Annotated[int, typer.Option("--workers", help="Local worker processes (dask).")] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Existing dask scheduler, e.g. tcp://host:8786."),
    ] = None,
    batch_drones: Annotated[
        int, typer.Option("--batch-drones", help="Drones per batched swarm (one work unit).")
    ] = 1200,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="JSON lines file, one run each; - = stdout.")
    ] = None,
    summary_json: Annotated[
        Path | None, typer.Option("--summary-json", help="Also write the summary rows as JSON.")
    ] = None,
    peer: Annotated[
        EvalPeer | None,
        typer.Option(
            "--peer",
            help="Also fly every scenario with this method and print its rows beside ours "
            "(orca: RVO2 through pyrvo, discs in the plane, same radii and speeds, on an "
            "ideal link).",
        ),
    ] = None,
) -> None:
    """Fly many offline runs per scenario family and summarise safety, arrival and delays.

    Exit code 0 when no run collided, 1 otherwise, 2 on bad input.
    """
    fams = parse_families(family)
    ns = parse_sizes(sizes)
    if not 1 <= seeds <= MAX_SEEDS:
        raise exit_bad_input(f"--seeds must be in [1, {MAX_SEEDS}], got {seeds}")
    check_number("--noise", noise, low=0.0, high=10.0)
    check_number("--loss", loss, low=0.0, high=0.99)
    check_number("--time-factor", time_factor, low=1.0, high=10.0)
    if not 0 <= latency_ticks <= 1000:
        raise exit_bad_input(f"--latency-ticks must be in [0, 1000], got {latency_ticks}")
    if not 1 <= workers <= 512:
        raise exit_bad_input(f"--workers must be in [1, 512], got {workers}")
    if batch_drones < 1:
        raise exit_bad_input(f"--batch-drones must be >= 1, got {batch_drones}")
    if scheduler is not None and "://" not in scheduler:
        raise exit_bad_input(
            f"--scheduler must be an address like tcp://host:8786, got {scheduler}"
        )
    from gcs.evaluate.runner import build_specs, planar_peer_skips

    overrides = load_law_table(law)
    methods = ["classic", "priority"] if method is EvalMethod.both else [method.value]
    filters = {"on": [True], "off": [False], "both": [True, False]}[filter_.value]
    specs = build_specs(
        fams, ns, range(seed_start, seed_start + seeds), methods, filters,
        (noise, latency_ticks, loss), overrides, time_factor,
    )  # fmt: skip
    if peer is not None:
        from gcs.evaluate.orca_peer import OrcaUnavailableError, check_available

        try:
            check_available()
        except OrcaUnavailableError as exc:
            raise exit_bad_input(exc) from None
        skipped = planar_peer_skips(fams)
        if skipped:  # said, not silently left out of the table
            print(
                f"{peer.value} flies in the plane: no {peer.value} rows for "
                f"{', '.join(skipped)} (drones at many heights)",
                file=sys.stderr,
            )
        # (on an ideal link: the peer has no telemetry model; its rows say "ideal")
        specs += build_specs(
            fams, ns, range(seed_start, seed_start + seeds), [peer.value], [True],
            (0.0, 0, 0.0), overrides, time_factor,
        )  # fmt: skip
    rows = run_with_progress(specs, workers, scheduler, batch_drones, out)
    from rich.console import Console

    from gcs.evaluate.summary import summarize_rows, tables

    summaries = summarize_rows(rows)
    console = Console(file=sys.stderr if out == Path("-") else sys.stdout, width=200)
    for table in tables(summaries):
        console.print(table)
    if summary_json is not None:
        summary_json.write_text(json.dumps(summaries, indent=1) + "\n")
    raise typer.Exit(code=1 if any(r["collisions"] for r in rows) else 0)


def run_with_progress(
    specs: list[RunSpec], workers: int, scheduler: str | None, batch_drones: int, out: Path | None
) -> list[dict[str, Any]]:
    """Run the specs with a progress bar on stderr, writing each row as it comes."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from gcs.evaluate.runner import evaluate as run_specs
    from gcs.results.jsonable import jsonable

    sink = None
    if out is not None and out != Path("-"):
        try:
            sink = out.open("w")
        except OSError as exc:
            raise exit_bad_input(f"--out {out}: {exc.strerror or exc}") from None
    elif out == Path("-"):
        sink = sys.stdout
    rows: list[dict[str, Any]] = []
    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=False,
        console=_stderr_console(),
    )
    try:
        with bar:
            task = bar.add_task("runs", total=len(specs))
            for row in run_specs(
                specs,
                workers=workers,
                scheduler=scheduler,
                batch_drones=batch_drones,
                progress=lambda k: bar.advance(task, k),
            ):
                row = jsonable(row)
                rows.append(row)
                if sink is not None:
                    sink.write(json.dumps(row) + "\n")
    except OSError as exc:  # a scheduler that cannot be reached
        raise exit_bad_input(f"--scheduler {scheduler}: {exc}") from None
    finally:
        if sink is not None and sink is not sys.stdout:
            sink.close()
    return rows


def _stderr_console() -> Any:
    from rich.console import Console

    return Console(file=sys.stderr)

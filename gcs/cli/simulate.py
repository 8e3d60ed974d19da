"""`gcs simulate`: fly a scenario in the offline lockstep simulator and print the paper's tables."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from gcs.cli.common import (
    MethodChoice,
    exit_bad_input,
    runs_failed,
)


def simulate(
    scenario: Annotated[
        Path, typer.Argument(help="Scenario directory (holding scenario.toml) or a .toml file.")
    ],
    method: Annotated[
        MethodChoice,
        typer.Option("--method", "-m", help="Law to run; both = classic then priority."),
    ] = MethodChoice.both,
    json_output: Annotated[
        bool,
        typer.Option(
            "--json", help="Print one JSON object only (layout: gcs.results.summary_schema)."
        ),
    ] = False,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed for the simulator.")] = 0,
    plots: Annotated[
        Path | None,
        typer.Option("--plots", help="Also write figures and an HTML report into this directory."),
    ] = None,
    vehicle_model: Annotated[
        str,
        typer.Option(
            "--vehicle-model",
            help="Vehicle profile: point-mass (default, the paper's), px4-sih (PX4 SITL's "
            "slow velocity loop under SIH drag; swarm_base/vehicle_models.py).",
        ),
    ] = "point-mass",
) -> None:
    """Fly a scenario in the offline lockstep simulator and print the paper's tables.

    Exit code 0 when every vehicle arrived without collision, 1 otherwise, 2 on bad input.
    """
    from gcs.scenario.errors import ScenarioError
    from gcs.scenario.loading import load_scenario

    try:
        loaded = load_scenario(scenario)
    except ScenarioError as exc:
        raise exit_bad_input(exc) from None

    from gcs.offline import simulate as run_simulation
    from gcs.results.jsonable import jsonable
    from gcs.results.metrics import summarize
    from gcs.scenario.law import law_config
    from swarm_base.vehicle_models import vehicle_model as named_model

    try:
        model = named_model(vehicle_model)
    except ValueError as exc:
        raise exit_bad_input(exc) from None
    cfg = law_config(loaded)  # validated by the loader
    methods = method.methods()
    records = {m: run_simulation(loaded, m, cfg=cfg, seed=seed, model=model) for m in methods}
    runs = {m: jsonable(summarize(r)) for m, r in records.items()}
    report_path = None
    if plots is not None:
        if plots.exists() and not plots.is_dir():
            raise exit_bad_input(f"{plots}: --plots must be a directory")
        from contextlib import redirect_stdout

        from gcs.report.build import write_report

        with redirect_stdout(sys.stderr):  # keep stdout for the tables / the one JSON object
            report_path = write_report(records, plots)
    if json_output:
        print(json.dumps({"scenario": loaded.name, "runs": runs}))
    else:
        from gcs.report.tables import print_runs

        print_runs(runs, loaded.name)
    if report_path is not None:
        print(f"report: {report_path}", file=sys.stderr if json_output else sys.stdout)
    raise typer.Exit(code=1 if runs_failed(runs) else 0)

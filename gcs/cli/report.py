"""`gcs report`: figures and an HTML page of a flown run, from its telemetry logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from gcs.cli.common import (
    exit_bad_input,
)


def report(
    run: Annotated[
        Path,
        typer.Argument(help="Run directory (<method>.tlog files, summary.json) or one .tlog."),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Output directory (default: RUN/report; <tlog>_report)."),
    ] = None,
    scenario: Annotated[
        Path | None,
        typer.Option("--scenario", help="Scenario the log flew: routes, missions, origin."),
    ] = None,
) -> None:
    """Figures (PNG) and one self-contained HTML page of a flown run, from its telemetry logs.

    Works on logs of any MAVLink GCS: metrics come from GLOBAL_POSITION_INT alone.
    """
    from gcs.report.build import ReportError, report_run

    loaded = None
    if scenario is not None:
        from gcs.scenario.errors import ScenarioError
        from gcs.scenario.loading import load_scenario

        try:
            loaded = load_scenario(scenario)
        except ScenarioError as exc:
            raise exit_bad_input(exc) from None
    try:
        html_path = report_run(run, out, scenario=loaded)
    except ReportError as exc:
        raise exit_bad_input(exc) from None
    print(f"wrote {html_path}")

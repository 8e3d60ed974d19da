"""`gcs report`: figures and an HTML page of a flown run, from its telemetry logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from gcs.cli.common import (
    WebTilesOption,
    exit_bad_input,
    web_address_arg,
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
    web: Annotated[
        str | None,
        typer.Option(
            "--web",
            metavar="[HOST:]PORT",
            help="Replay the run on the live map page instead (until Ctrl-C).",
        ),
    ] = None,
    web_tiles: WebTilesOption = None,
) -> None:
    """Figures (PNG) and one self-contained HTML page of a flown run, from its telemetry logs.

    Works on logs of any MAVLink GCS: metrics come from GLOBAL_POSITION_INT alone.
    """
    from gcs.report.build import ReportError, report_run

    web_address = web_address_arg(web)
    loaded = None
    if scenario is not None:
        from gcs.scenario.errors import ScenarioError
        from gcs.scenario.loading import load_scenario

        try:
            loaded = load_scenario(scenario)
        except ScenarioError as exc:
            raise exit_bad_input(exc) from None
    if web_address is not None:
        _replay(run, web_address, web_tiles, loaded)
        return
    try:
        html_path = report_run(run, out, scenario=loaded)
    except ReportError as exc:
        raise exit_bad_input(exc) from None
    print(f"wrote {html_path}")


def _replay(run: Path, address: object, tiles: str | None, scenario: object) -> None:
    """``--web``: the recorded run in the map page, with a time slider."""
    import asyncio

    from gcs.report.build import ReportError
    from gcs.web.access import WebAddress, WebAddressError
    from gcs.web.session import serve_replay

    assert isinstance(address, WebAddress)
    try:
        asyncio.run(serve_replay(address, run, tiles, scenario))
    except (ReportError, WebAddressError) as exc:
        raise exit_bad_input(exc) from None

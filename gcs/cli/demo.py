"""`gcs demo`: fly a scenario against the built-in emulator over real MAVLink on loopback."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from gcs.cli.common import (
    DEFAULT_SCENARIO,
    MAX_SPEEDUP,
    MAX_WAIT_S,
    FlavourChoice,
    JsonOption,
    LinkLayout,
    MethodChoice,
    OutOption,
    PlotsOption,
    SetpointKind,
    SetpointOption,
    WebControlOption,
    WebOption,
    WebTilesOption,
    check_number,
    check_plots_dir,
    default_scenario_path,
    exit_bad_input,
    finish_run,
    load_scenario_arg,
    make_view,
    run_directory,
    signing_key_arg,
    web_address_arg,
)

if TYPE_CHECKING:
    from gcs.swarm.options import FlightResult


def demo(
    scenario: Annotated[
        Path | None,
        typer.Argument(help="Scenario directory or .toml (default: missions/paper-scenario-1)."),
    ] = None,
    method: Annotated[MethodChoice, typer.Option("--method", "-m")] = MethodChoice.both,
    speedup: Annotated[
        float, typer.Option("--speedup", help="Emulator and GCS run S times faster.")
    ] = 1.0,
    flavour: Annotated[
        FlavourChoice,
        typer.Option("--flavour", "--flavor", help="Emulated autopilot (px4 or ardupilot)."),
    ] = FlavourChoice.px4,
    link: Annotated[
        LinkLayout,
        typer.Option("--link", help="One link per vehicle, or one UDP link for all sysids."),
    ] = LinkLayout.per_vehicle,
    json_output: JsonOption = False,
    out: OutOption = None,
    plots: PlotsOption = None,
    signing_key: Annotated[
        str | None, typer.Option("--signing-key", help="Sign every link (64 hex digits).")
    ] = None,
    boot_time: Annotated[
        float | None,
        typer.Option("--boot-time", help="Emulated seconds until arming is allowed."),
    ] = None,
    loss: Annotated[
        float,
        typer.Option("--loss", help="Percent of packets the emulated links drop, both ways."),
    ] = 0.0,
    latency: Annotated[
        float,
        typer.Option("--latency", help="One-way delay (emulated seconds) of every packet."),
    ] = 0.0,
    setpoint: SetpointOption = SetpointKind.auto,
    web: WebOption = None,
    web_control: WebControlOption = False,
    web_tiles: WebTilesOption = None,
) -> None:
    """Fly a scenario against the built-in emulator over real MAVLink on loopback.

    Each method gets a fresh emulator; prints the paper's tables and the classic-vs-priority
    comparison, and saves <method>.tlog files and summary.json in the run directory.
    """
    from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
    from gcs.swarm.options import FlightError, FlightOptions
    from gcs.web.access import WebAddressError
    from gcs.web.session import live_map
    from sim_vehicle_stub.faults import FaultConfig

    if scenario is None:
        scenario = default_scenario_path()
        if not scenario.exists():
            raise exit_bad_input(
                f"default scenario {DEFAULT_SCENARIO} not found here; run from the "
                "repository root or pass SCENARIO"
            )
    loaded = load_scenario_arg(scenario)
    key = signing_key_arg(signing_key)
    check_number("--speedup", speedup, above=0.0, high=MAX_SPEEDUP)
    check_number("--boot-time", boot_time, low=0.0, high=MAX_WAIT_S)
    check_number("--loss", loss, low=0.0, high=90.0)
    check_number("--latency", latency, low=0.0, high=5.0)
    check_plots_dir(plots)
    web_address = web_address_arg(web, web_control)
    options = DemoOptions(
        speedup=speedup,
        flavour=flavour.value,
        link=link.value,
        signing_key=key,
        boot_time_s=boot_time,
        faults=FaultConfig(loss_in_pct=loss, loss_out_pct=loss, latency_s=latency)
        if loss or latency
        else None,
        flight=FlightOptions(setpoint=setpoint.value),
    )
    methods = method.methods()
    run_dir = run_directory(out)

    async def go() -> dict[str, FlightResult]:
        results: dict[str, FlightResult] = {}
        async with live_map(
            web_address, control=web_control, run_dir=run_dir.path, tiles=web_tiles
        ) as observer:
            for m in methods:
                view = make_view(f"gcs demo {loaded.name} ({m}, {flavour.value})", json_output)
                with view:
                    results[m] = await fly_demo_method(
                        loaded, m, run_dir, options, view=view, observer=observer
                    )
                if results[m].stopped or results[m].error:
                    break
        return results

    try:
        results = run_on_virtual_time(go())
    except WebAddressError as exc:
        raise exit_bad_input(exc) from None
    except FlightError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(code=1) from None
    finish_run(loaded, results, run_dir, json_output, plots)

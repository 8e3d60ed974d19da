"""`gcs fly`: fly a scenario with real, SITL or emulated vehicles, matched by sysid."""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from gcs.cli.common import (
    MAX_RATE_HZ,
    MAX_SPEEDUP,
    MAX_WAIT_S,
    AltitudeRef,
    AtTarget,
    BringupFailure,
    FlyMethod,
    JsonOption,
    OutOption,
    PlotsOption,
    SetpointKind,
    SetpointOption,
    WebControlOption,
    WebOption,
    WebTilesOption,
    check_number,
    check_plots_dir,
    exit_bad_input,
    finish_run,
    load_scenario_arg,
    make_view,
    run_directory,
    signing_key_arg,
    web_address_arg,
)

if TYPE_CHECKING:
    from gcs.link.session.px4_events import EventCatalog
    from gcs.link.transport.connection_strings import Endpoint
    from gcs.swarm.options import FlightOptions, FlightResult


def fly(
    scenario: Annotated[
        Path, typer.Argument(help="Scenario directory (holding scenario.toml) or .toml file.")
    ],
    connect: Annotated[
        list[str],
        typer.Option(
            "--connect",
            "-c",
            help="Connection string (udpin:HOST:PORT, udpout:..., tcp:..., serial:DEV:BAUD);"
            " repeat for several links.",
        ),
    ],
    method: Annotated[FlyMethod, typer.Option("--method", "-m")] = FlyMethod.priority,
    signing_key: Annotated[
        str | None,
        typer.Option("--signing-key", help="MAVLink 2 key (64 hex): sign all, drop unsigned."),
    ] = None,
    out: OutOption = None,
    json_output: JsonOption = False,
    speedup: Annotated[
        float, typer.Option("--speedup", help="Match an emulator run S times faster.")
    ] = 1.0,
    rate: Annotated[float, typer.Option("--rate", help="Control rate, Hz.")] = 20.0,
    global_rate: Annotated[
        float | None,
        typer.Option(
            "--global-rate",
            help="GLOBAL_POSITION_INT rate asked of each vehicle, Hz (default: the control "
            "rate). The law flies on LOCAL_POSITION_NED where the two agree; a large swarm "
            "may ask 5 Hz, a third fewer packets.",
        ),
    ] = None,
    at_target: Annotated[
        AtTarget, typer.Option("--at-target", help="At the target: land or hold.")
    ] = AtTarget.land,
    on_stop: Annotated[
        AtTarget,
        typer.Option("--on-stop", help="After Ctrl-C/SIGTERM every vehicle holds, then this."),
    ] = AtTarget.land,
    discovery_timeout: Annotated[
        float, typer.Option("--discovery-timeout", help="Seconds to wait for every vehicle.")
    ] = 30.0,
    altitude_ref: Annotated[
        AltitudeRef,
        typer.Option(
            "--altitude-ref",
            help="Heights above each vehicle's own home (ground), or AMSL minus the "
            "scenario origin's altitude (amsl).",
        ),
    ] = AltitudeRef.ground,
    arm_wait: Annotated[
        float,
        typer.Option("--arm-wait", help="Seconds a booting autopilot may refuse to arm."),
    ] = 90.0,
    bringup_timeout: Annotated[
        float,
        typer.Option(
            "--bringup-timeout", help="Seconds from arming to hovering on the start point."
        ),
    ] = 90.0,
    settle_tolerance: Annotated[
        float | None,
        typer.Option(
            "--settle-tolerance",
            help="Metres from the start point that count as on it (default: 5 % of the "
            "scenario's safe distance, at least 0.02).",
        ),
    ] = None,
    settle_speed: Annotated[
        float | None,
        typer.Option(
            "--settle-speed",
            help="Speed (m/s) below which a vehicle counts as settled (default: 5 % of "
            "the fastest cruise speed, at least 0.05).",
        ),
    ] = None,
    on_bringup_failure: Annotated[
        BringupFailure,
        typer.Option(
            "--on-bringup-failure",
            help="A vehicle that cannot be brought up (it will not arm): it stays on the "
            "ground as an obstacle and the others fly, or every vehicle lands.",
        ),
    ] = BringupFailure.fly_others,
    velocity_trim: Annotated[
        bool,
        typer.Option(
            "--velocity-trim/--no-velocity-trim",
            help="Trim each PX4's setpoints by the bias between the velocity it reports and "
            "its position change (its loop tracks the biased estimate).",
        ),
    ] = True,
    setpoint: SetpointOption = SetpointKind.auto,
    px4_events: Annotated[
        Path | None,
        typer.Option(
            "--px4-events",
            help="PX4's events metadata (all_events.json[.xz], in a PX4 build's etc/extras/): "
            "its EVENT messages, such as why it refuses to arm, in its own words (without "
            "it, a built-in table covers the arming checks).",
        ),
    ] = None,
    plots: PlotsOption = None,
    web: WebOption = None,
    web_control: WebControlOption = False,
    web_tiles: WebTilesOption = None,
) -> None:
    """Fly a scenario with real (or SITL, or emulated) vehicles, matched by sysid.

    SIGINT/SIGTERM: every vehicle holds, then lands. SIGHUP (or `gcs priorities reload
    --pid PID`) re-reads the scenario's priority file; it applies at the next tick.
    """
    from gcs.link.transport.link import LinkOpenError
    from gcs.results.tlog_writer import TlogWriter
    from gcs.swarm.flight import SwarmFlight, flight_station
    from gcs.swarm.options import FlightError, VehicleMissingError
    from gcs.web.access import WebAddressError
    from gcs.web.session import live_map
    from swarm_base.clock import SimClock

    loaded = load_scenario_arg(scenario)
    endpoints = _endpoints(connect)
    key = signing_key_arg(signing_key)
    catalog = _event_catalog(px4_events)
    check_plots_dir(plots)
    web_address = web_address_arg(web, web_control)
    check_number("--speedup", speedup, above=0.0, high=MAX_SPEEDUP)
    options = _flight_options(
        rate,
        global_rate,
        at_target,
        on_stop,
        discovery_timeout,
        altitude_ref,
        arm_wait,
        bringup_timeout,
        settle_tolerance,
        settle_speed,
        on_bringup_failure,
        velocity_trim,
        setpoint,
    )
    run_dir = run_directory(out)
    print(
        f"gcs fly: pid {os.getpid()}; `gcs priorities reload --pid {os.getpid()}` reloads "
        "the priority file",
        file=sys.stderr,
        flush=True,
    )

    async def go() -> FlightResult:
        tlog = TlogWriter(run_dir.tlog_path(method.value))
        station = flight_station(
            loaded, SimClock(speedup), options, tlog=tlog, signing_key=key, event_catalog=catalog
        )
        try:
            for ep in endpoints:
                await station.add_link(ep)
            view = make_view(f"gcs fly {loaded.name} ({method.value})", json_output)
            async with live_map(
                web_address, control=web_control, run_dir=run_dir.path, tiles=web_tiles
            ) as observer:
                with view:
                    flight = SwarmFlight(
                        loaded, method.value, station, options=options, view=view, observer=observer
                    )
                    return await flight.run()
        finally:
            await station.close()
            tlog.close()

    try:
        result = asyncio.run(go())
    except (LinkOpenError, VehicleMissingError, WebAddressError) as exc:
        raise exit_bad_input(exc) from None
    except FlightError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(code=1) from None
    finish_run(loaded, {method.value: result}, run_dir, json_output, plots)


def _endpoints(connect: list[str]) -> list[Endpoint]:
    from gcs.link.transport.connection_strings import ConnectionStringError, parse_connection_string

    try:
        return [parse_connection_string(url) for url in connect]
    except ConnectionStringError as exc:
        raise exit_bad_input(exc) from None


def _event_catalog(px4_events: Path | None) -> EventCatalog | None:
    from gcs.link.session.px4_events import EventCatalog, EventsMetadataError

    try:
        return EventCatalog.load(px4_events) if px4_events is not None else None
    except EventsMetadataError as exc:
        raise exit_bad_input(f"--px4-events: {exc}") from None


def _flight_options(
    rate: float,
    global_rate: float | None,
    at_target: AtTarget,
    on_stop: AtTarget,
    discovery_timeout: float,
    altitude_ref: AltitudeRef,
    arm_wait: float,
    bringup_timeout: float,
    settle_tolerance: float | None,
    settle_speed: float | None,
    on_bringup_failure: BringupFailure,
    velocity_trim: bool,
    setpoint: SetpointKind,
) -> FlightOptions:
    """The flight's options from the command line, each number checked (bad input exits)."""
    from gcs.swarm.options import FlightOptions

    check_number("--rate", rate, above=0.0, high=MAX_RATE_HZ)
    check_number("--global-rate", global_rate, above=0.0, high=rate)
    check_number("--discovery-timeout", discovery_timeout, above=0.0, high=MAX_WAIT_S)
    check_number("--arm-wait", arm_wait, above=0.0, high=MAX_WAIT_S)
    check_number("--bringup-timeout", bringup_timeout, above=0.0, high=MAX_WAIT_S)
    check_number("--settle-tolerance", settle_tolerance, above=0.0, high=1000.0)
    check_number("--settle-speed", settle_speed, above=0.0, high=100.0)
    try:
        return FlightOptions(
            rate_hz=rate,
            at_target=at_target.value,
            on_stop=on_stop.value,
            discovery_timeout_s=discovery_timeout,
            altitude_ref=altitude_ref.value,
            arm_wait_s=arm_wait,
            bringup_timeout_s=bringup_timeout,
            settle_tolerance_m=settle_tolerance,
            settle_speed_mps=settle_speed,
            on_bringup_failure=on_bringup_failure.value,
            velocity_trim=velocity_trim,
            setpoint=setpoint.value,
            global_position_hz=global_rate,
        )
    except ValueError as exc:
        raise exit_bad_input(exc) from None

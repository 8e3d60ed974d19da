"""`gcs fly`, `gcs demo` and `gcs priorities reload`: argument parsing around ``gcs.swarm.flight``.

Registered on the main typer app by ``gcs.cli.app``. Everything that can be checked before a link
opens (scenario, connection strings, signing key) is checked first, so bad input exits 2 with
one line on stderr and nothing is ever sent to a vehicle.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import sys
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from gcs.results.metrics import RunRecord
    from gcs.results.run_directory import RunDirectory
    from gcs.scenario.model import Scenario
    from gcs.swarm.options import FlightResult

DEFAULT_SCENARIO = Path("missions/paper-scenario-1")


class FlyMethod(StrEnum):
    classic = "classic"
    priority = "priority"


class DemoMethod(StrEnum):
    classic = "classic"
    priority = "priority"
    both = "both"


class Flavor(StrEnum):
    px4 = "px4"
    ardupilot = "ardupilot"


class LinkLayout(StrEnum):
    per_vehicle = "per-vehicle"
    shared = "shared"


class AtTarget(StrEnum):
    land = "land"
    hold = "hold"


class BringupFailure(StrEnum):
    fly_others = "fly-others"
    land_all = "land-all"


class AltitudeRef(StrEnum):
    ground = "ground"
    amsl = "amsl"


# options `fly` and `demo` share, spelled once
OutOption = Annotated[
    Path | None, typer.Option("--out", help="Run directory (default: runs/<UTC time>/).")
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object (DESIGN §8) only.")]
PlotsOption = Annotated[
    Path | None, typer.Option("--plots", help="Also write figures + HTML report here.")
]


def _check_plots_dir(plots: Path | None) -> None:
    """``--plots`` must name a directory (or nothing yet), checked before anything flies."""
    if plots is not None and plots.exists() and not plots.is_dir():
        raise _bad(f"{plots}: --plots must be a directory")


# Limits on number options: NaN, infinity and absurd sizes are typos, and some would make a run
# that never ends (an infinite speedup never lets discovery time out).
MAX_SPEEDUP = 1000.0  # the emulator's own ceiling (sim-vehicle --speedup)
MAX_RATE_HZ = 200.0  # beyond what a MAVLink link carries as setpoints
MAX_WAIT_S = 3600.0  # discovery / arming / bring-up waits


def check_number(
    option: str,
    value: float | None,
    *,
    low: float | None = None,
    above: float | None = None,
    high: float | None = None,
) -> None:
    """Exit 2 naming ``option`` unless ``value`` is None or finite and within the bounds."""
    if value is None:
        return
    ok = math.isfinite(value)
    ok = ok and (low is None or value >= low) and (above is None or value > above)
    ok = ok and (high is None or value <= high)
    if not ok:
        parts = [
            f">= {low:g}" if low is not None else "",
            f"> {above:g}" if above is not None else "",
        ]
        parts.append(f"<= {high:g}" if high is not None else "")
        wanted = " and ".join(p for p in parts if p)
        raise _bad(f"{option} must be a finite number {wanted}, got {value}")


def _run_directory(out: Path | None) -> RunDirectory:
    """The run directory, created before anything flies; ``--out`` naming a file is bad input."""
    from gcs.results.run_directory import RunDirectory

    if out is not None and out.exists() and not out.is_dir():
        raise _bad(f"{out}: --out must be a directory (a file of that name exists)")
    try:
        return RunDirectory(out)
    except OSError as exc:
        where = out if out is not None else "runs/"
        raise _bad(f"{where}: cannot create the run directory ({exc.strerror or exc})") from None


def _bad(message: object) -> typer.Exit:
    from gcs.cli.app import exit_bad_input

    return exit_bad_input(message)


def _load_scenario(path: Path) -> Any:
    from gcs.scenario.errors import ScenarioError
    from gcs.scenario.loading import load_scenario

    try:
        return load_scenario(path)
    except ScenarioError as exc:
        raise _bad(exc) from None


def _signing_key(text: str | None) -> bytes | None:
    if text is None:
        return None
    from gcs.link.signing import SigningKeyError, parse_signing_key

    try:
        return parse_signing_key(text)
    except SigningKeyError as exc:
        raise _bad(f"--signing-key: {exc}") from None


def default_scenario_path() -> Path:
    """`missions/paper-scenario-1` in the working directory, else next to the package."""
    if DEFAULT_SCENARIO.exists():
        return DEFAULT_SCENARIO
    here = Path(__file__).resolve().parent.parent / DEFAULT_SCENARIO
    return here if here.exists() else DEFAULT_SCENARIO


def flight_facts(result: FlightResult, tlog: Path) -> dict[str, Any]:
    """What summary.json records about the flight itself, next to the §8 metrics."""
    ex = result.record.extra
    return {
        "tlog": str(tlog),
        "ticks": result.ticks,
        "late_ticks": result.late_ticks,
        "tick_ms_p50": ex.get("tick_ms_p50"),
        "tick_ms_p99": ex.get("tick_ms_p99"),
        "lost": result.lost,
        "fenced": result.fenced,
        "stopped": result.stopped,
        "timed_out": result.timed_out,
        "error": result.error,
        "end_states": result.end_states,
        "events": result.messages,
    }


def _finish_run(
    scenario: Scenario,
    results: dict[str, FlightResult],
    run_dir: RunDirectory,
    json_output: bool,
    plots: Path | None,
) -> None:
    """Summaries -> summary.json, stdout (JSON or tables), optional figures, exit code."""
    from gcs.cli.app import runs_failed
    from gcs.results.jsonable import jsonable
    from gcs.results.metrics import summarize

    records: dict[str, RunRecord] = {m: r.record for m, r in results.items()}
    runs = {m: jsonable(summarize(rec)) for m, rec in records.items()}
    for m, result in results.items():
        ends = {e["sysid"]: e for e in result.end_states}
        for row in runs[m]["vehicles"]:
            if row["sysid"] in ends:
                row["end"] = ends[row["sysid"]]
    summary = {"scenario": scenario.name, "runs": runs}
    run_dir.write_summary(
        {
            **summary,
            "flights": {
                m: jsonable(flight_facts(r, run_dir.tlog_path(m))) for m, r in results.items()
            },
        },
        scenario_path=scenario.path,
    )
    if plots is not None:
        from gcs.report.build import write_report

        write_report(records, plots)
    if json_output:
        print(json.dumps(summary))
    else:
        from gcs.report.tables import print_runs

        print_runs(runs, scenario.name)
        print(f"run saved in {run_dir.path}", file=sys.stderr)
    left_armed = any(
        e["phase"] == "landing" and e["armed"] for r in results.values() for e in r.end_states
    )
    for r in results.values():
        if r.error:
            print(f"error: {r.error}", file=sys.stderr)
    failed = (
        runs_failed(runs)
        or left_armed
        or any(r.stopped or r.timed_out or r.error for r in results.values())
    )
    raise typer.Exit(code=1 if failed else 0)


def _make_view(title: str, json_output: bool) -> Any:
    from gcs.cli.live_view import LiveView

    return LiveView(title, enabled=(not json_output) and sys.stdout.isatty())


def register_flight_commands(app: typer.Typer) -> None:
    """Add `fly`, `demo` and the `priorities` group to the main app."""
    priorities_app = typer.Typer(no_args_is_help=True, help="Priority files of a running flight.")
    app.add_typer(priorities_app, name="priorities")

    @app.command()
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
                help="Metres from the start point that count as on it [default: 5 % of the "
                "scenario's safe distance, at least 0.02].",
            ),
        ] = None,
        settle_speed: Annotated[
            float | None,
            typer.Option(
                "--settle-speed",
                help="Speed (m/s) below which a vehicle counts as settled [default: 5 % of the "
                "fastest cruise speed, at least 0.05].",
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
        plots: PlotsOption = None,
    ) -> None:
        """Fly a scenario with real (or SITL, or emulated) vehicles, matched by sysid.

        SIGINT/SIGTERM: every vehicle holds, then lands. SIGHUP (or `gcs priorities reload
        --pid PID`) re-reads the scenario's priority file; it applies at the next tick.
        """
        from gcs.clock import SimClock
        from gcs.link.transport import ConnectionStringError, LinkOpenError, parse_connection_string
        from gcs.results.tlog import TlogWriter
        from gcs.swarm.flight import SwarmFlight, flight_station
        from gcs.swarm.options import FlightError, FlightOptions, VehicleMissingError

        loaded = _load_scenario(scenario)
        try:
            endpoints = [parse_connection_string(url) for url in connect]
        except ConnectionStringError as exc:
            raise _bad(exc) from None
        key = _signing_key(signing_key)
        _check_plots_dir(plots)
        check_number("--speedup", speedup, above=0.0, high=MAX_SPEEDUP)
        check_number("--rate", rate, above=0.0, high=MAX_RATE_HZ)
        check_number("--discovery-timeout", discovery_timeout, above=0.0, high=MAX_WAIT_S)
        check_number("--arm-wait", arm_wait, above=0.0, high=MAX_WAIT_S)
        check_number("--bringup-timeout", bringup_timeout, above=0.0, high=MAX_WAIT_S)
        check_number("--settle-tolerance", settle_tolerance, above=0.0, high=1000.0)
        check_number("--settle-speed", settle_speed, above=0.0, high=100.0)
        try:
            options = FlightOptions(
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
            )
        except ValueError as exc:
            raise _bad(exc) from None
        run_dir = _run_directory(out)
        print(
            f"gcs fly: pid {os.getpid()}; `gcs priorities reload --pid {os.getpid()}` reloads "
            "the priority file",
            file=sys.stderr,
            flush=True,
        )

        async def go() -> FlightResult:
            tlog = TlogWriter(run_dir.tlog_path(method.value))
            station = flight_station(loaded, SimClock(speedup), options, tlog=tlog, signing_key=key)
            try:
                for ep in endpoints:
                    await station.add_link(ep)
                view = _make_view(f"gcs fly {loaded.name} ({method.value})", json_output)
                with view:
                    flight = SwarmFlight(loaded, method.value, station, options=options, view=view)
                    return await flight.run()
            finally:
                await station.close()
                tlog.close()

        try:
            result = asyncio.run(go())
        except (LinkOpenError, VehicleMissingError) as exc:
            raise _bad(exc) from None
        except FlightError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(code=1) from None
        _finish_run(loaded, {method.value: result}, run_dir, json_output, plots)

    @app.command()
    def demo(
        scenario: Annotated[
            Path | None,
            typer.Argument(
                help="Scenario directory or .toml [default: missions/paper-scenario-1]."
            ),
        ] = None,
        method: Annotated[DemoMethod, typer.Option("--method", "-m")] = DemoMethod.both,
        speedup: Annotated[
            float, typer.Option("--speedup", help="Emulator and GCS run S times faster.")
        ] = 1.0,
        flavor: Annotated[
            Flavor, typer.Option("--flavor", help="Emulated autopilot.")
        ] = Flavor.px4,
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
    ) -> None:
        """Fly a scenario against the built-in emulator over real MAVLink on loopback.

        Each method gets a fresh emulator; prints the paper's tables and the classic-vs-priority
        comparison, and saves <method>.tlog files and summary.json in the run directory.
        """
        from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
        from gcs.swarm.options import FlightError

        if scenario is None:
            scenario = default_scenario_path()
            if not scenario.exists():
                raise _bad(
                    f"default scenario {DEFAULT_SCENARIO} not found here; run from the "
                    "repository root or pass SCENARIO"
                )
        loaded = _load_scenario(scenario)
        key = _signing_key(signing_key)
        check_number("--speedup", speedup, above=0.0, high=MAX_SPEEDUP)
        check_number("--boot-time", boot_time, low=0.0, high=MAX_WAIT_S)
        _check_plots_dir(plots)
        options = DemoOptions(
            speedup=speedup,
            flavor=flavor.value,
            link=link.value,
            signing_key=key,
            boot_time_s=boot_time,
        )
        methods = ["classic", "priority"] if method is DemoMethod.both else [method.value]
        run_dir = _run_directory(out)

        async def go() -> dict[str, FlightResult]:
            results: dict[str, FlightResult] = {}
            for m in methods:
                view = _make_view(f"gcs demo {loaded.name} ({m}, {flavor.value})", json_output)
                with view:
                    results[m] = await fly_demo_method(loaded, m, run_dir, options, view=view)
                if results[m].stopped or results[m].error:
                    break
            return results

        try:
            results = run_on_virtual_time(go())
        except FlightError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(code=1) from None
        _finish_run(loaded, results, run_dir, json_output, plots)

    @priorities_app.command("reload")
    def priorities_reload(
        pid: Annotated[int, typer.Option("--pid", help="Process id of the running `gcs fly`.")],
    ) -> None:
        """Make a running `gcs fly` re-read its priority file (sends it SIGHUP)."""
        if not 0 < pid < 2**31:  # os.kill takes a C int
            raise _bad(f"--pid must be a positive process id, got {pid}")
        try:
            os.kill(pid, signal.SIGHUP)
        except ProcessLookupError:
            raise _bad(f"--pid {pid}: no such process") from None
        except PermissionError:
            raise _bad(f"--pid {pid}: not allowed to signal that process") from None
        print(f"asked process {pid} to reload its priority file")

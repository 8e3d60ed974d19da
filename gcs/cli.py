"""Command line: thin wrappers that parse arguments and call the library.

Exit codes: 0 success, 1 the mission failed (a vehicle did not arrive, a collision),
2 bad input (a malformed file, a wrong connection string).
"""

from __future__ import annotations

import json
import math
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Swarm GCS: fly a MAVLink swarm with the priority flocking law.",
)
scenario_app = typer.Typer(no_args_is_help=True, help="Create scenario files.")
app.add_typer(scenario_app, name="scenario")
signing_app = typer.Typer(no_args_is_help=True, help="MAVLink 2 signing keys of vehicles.")
app.add_typer(signing_app, name="signing")


# --- gcs simulate / gcs scenario random ------------------------------------------------------


class SimMethod(StrEnum):
    """Which law(s) `gcs simulate` runs."""

    classic = "classic"
    priority = "priority"
    both = "both"


def exit_bad_input(message: object) -> typer.Exit:
    """Print the one-line error on stderr and return the exit-2 signal (raise it)."""
    text = " ".join(str(message).split())  # always exactly one line
    print(f"error: {text}", file=sys.stderr)
    return typer.Exit(code=2)


def jsonable(value: Any) -> Any:
    """Numpy scalars/arrays -> plain Python; non-finite floats -> null (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy array or scalar
        return jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def runs_failed(runs: dict[str, dict[str, Any]]) -> bool:
    """True when any vehicle of any run did not arrive or any run had a collision."""
    for run in runs.values():
        if int(run.get("collisions", 0) or 0) > 0:
            return True
        if not all(bool(v.get("arrived")) for v in run.get("vehicles", [])):
            return True
    return False


@app.command()
def simulate(
    scenario: Annotated[
        Path, typer.Argument(help="Scenario directory (holding scenario.toml) or a .toml file.")
    ],
    method: Annotated[
        SimMethod, typer.Option("--method", "-m", help="Law to run; both = classic then priority.")
    ] = SimMethod.both,
    json_output: Annotated[
        bool, typer.Option("--json", help="Print one JSON object (DESIGN §8) and nothing else.")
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
            "slow velocity loop under SIH drag; sim_vehicle_stub/profiles.py).",
        ),
    ] = "point-mass",
) -> None:
    """Fly a scenario in the offline lockstep simulator and print the paper's tables.

    Exit code 0 when every vehicle arrived without collision, 1 otherwise, 2 on bad input.
    """
    from gcs.scenario import ScenarioError, load_scenario

    try:
        loaded = load_scenario(scenario)
    except ScenarioError as exc:
        raise exit_bad_input(exc) from None

    from gcs.metrics import summarize
    from gcs.scenario import law_config
    from gcs.sim import simulate as run_simulation
    from sim_vehicle_stub.profiles import profile

    try:
        model = profile(vehicle_model)
    except ValueError as exc:
        raise exit_bad_input(exc) from None
    cfg = law_config(loaded)  # validated by the loader
    methods = ["classic", "priority"] if method is SimMethod.both else [method.value]
    records = {m: run_simulation(loaded, m, cfg=cfg, seed=seed, model=model) for m in methods}
    runs = {m: jsonable(summarize(r)) for m, r in records.items()}
    report_path = None
    if plots is not None:
        if plots.exists() and not plots.is_dir():
            raise exit_bad_input(f"{plots}: --plots must be a directory")
        from contextlib import redirect_stdout

        from gcs.report import write_report

        with redirect_stdout(sys.stderr):  # keep stdout for the tables / the one JSON object
            report_path = write_report(records, plots)
    if json_output:
        print(json.dumps({"scenario": loaded.name, "runs": runs}))
    else:
        from gcs.tables import print_runs

        print_runs(runs, loaded.name)
    if report_path is not None:
        print(f"report: {report_path}", file=sys.stderr if json_output else sys.stdout)
    raise typer.Exit(code=1 if runs_failed(runs) else 0)


@scenario_app.command("random")
def scenario_random(
    vehicles: Annotated[
        int, typer.Option("--vehicles", "-n", min=1, max=255, help="Number of drones.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Directory to write the scenario into.")],
    seed: Annotated[int, typer.Option("--seed", min=0, help="Random seed (>= 0).")] = 0,
    force: Annotated[
        bool, typer.Option("--force", help="Overwrite an existing scenario in --out.")
    ] = False,
) -> None:
    """Write a random crossing scenario (scenario.toml + priorities.toml) for tests and sweeps."""
    from gcs.scenario import SCENARIO_FILE, save_scenario
    from gcs.scenario_random import random_crossing

    if (out / SCENARIO_FILE).exists() and not force:
        raise exit_bad_input(f"{out / SCENARIO_FILE}: already exists (use --force to overwrite)")
    if out.exists() and not out.is_dir():
        raise exit_bad_input(f"{out}: not a directory")
    path = save_scenario(random_crossing(vehicles, seed), out)
    print(f"wrote {path} ({vehicles} vehicles, seed {seed})")


# --- gcs report ------------------------------------------------------------------------------


@app.command()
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
    from gcs.report import ReportError, report_run

    loaded = None
    if scenario is not None:
        from gcs.scenario import ScenarioError, load_scenario

        try:
            loaded = load_scenario(scenario)
        except ScenarioError as exc:
            raise exit_bad_input(exc) from None
    try:
        html_path = report_run(run, out, scenario=loaded)
    except ReportError as exc:
        raise exit_bad_input(exc) from None
    print(f"wrote {html_path}")


# --- gcs upload ------------------------------------------------------------------------------


@app.command()
def upload(
    mission_file: Annotated[
        Path, typer.Argument(help="QGroundControl .plan or QGC WPL 110 .waypoints file.")
    ],
    connect: Annotated[
        str,
        typer.Option(
            "--connect", help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEV:BAUD"
        ),
    ],
    sysid: Annotated[
        int | None,
        typer.Option(
            "--sysid", min=1, max=255, help="Vehicle to upload to (default: first heard)."
        ),
    ] = None,
    timeout: Annotated[
        float, typer.Option("--timeout", min=0.1, help="Seconds to wait for the vehicle.")
    ] = 10.0,
    signing_key: Annotated[
        str | None, typer.Option("--signing-key", help="MAVLink 2 signing key, 64 hex digits.")
    ] = None,
) -> None:
    """Upload a mission through the MAVLink mission protocol and verify it by reading it back.

    Exit code 0 when the vehicle's copy equals the file, 1 when no vehicle answered or the
    upload or the read-back failed, 2 on a malformed file, connection string or key.
    """
    import asyncio

    from gcs.link.signing import SigningKeyError, parse_signing_key
    from gcs.link.transport import ConnectionStringError, LinkOpenError, parse_connection_string
    from gcs.mission_files import load_mission
    from gcs.scenario import ScenarioError

    if not (math.isfinite(timeout) and timeout <= 3600.0):
        raise exit_bad_input(f"--timeout must be a finite number of seconds <= 3600, got {timeout}")
    try:  # every input is checked before anything is sent
        plan = load_mission(mission_file)
        parse_connection_string(connect)
        key = parse_signing_key(signing_key) if signing_key is not None else None
    except (ScenarioError, ConnectionStringError, SigningKeyError) as exc:
        raise exit_bad_input(exc) from None

    from gcs.link.connection import (
        CommandError,
        LinkHub,
        MissionError,
        NoVehicleError,
        upload_plan,
    )

    async def run() -> int:
        async with LinkHub(signing_key=key) as hub:
            await hub.add_link(connect)
            found = await hub.wait_for_vehicles(
                1, sysids=None if sysid is None else [sysid], timeout_s=timeout
            )
            vehicle = found[0]
            reports = await upload_plan(hub, vehicle, plan)
        failed = False
        for part, rep in reports.items():
            where = f"{vehicle} via {connect}"
            if rep.equal:
                print(f"{where}: uploaded {len(rep.uploaded)} {part} item(s); read back equal")
            else:
                failed = True
                print(f"{where}: {part} read back differs:", file=sys.stderr)
                for line in rep.differences:
                    print(f"  {line}", file=sys.stderr)
        return 1 if failed else 0

    try:
        code = asyncio.run(run())
    except LinkOpenError as exc:
        raise exit_bad_input(exc) from None
    except (NoVehicleError, MissionError, CommandError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        raise typer.Exit(code=1) from None
    raise typer.Exit(code=code)


# --- gcs signing setup ---------------------------------------------------------------------


@signing_app.command("setup")
def signing_setup(
    connect: Annotated[
        str,
        typer.Option(
            "--connect", help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEV:BAUD"
        ),
    ],
    key: Annotated[str, typer.Option("--key", help="The key to give, 64 hex digits.")],
    sysid: Annotated[
        int | None,
        typer.Option("--sysid", min=1, max=255, help="Vehicle (default: first heard)."),
    ] = None,
    timeout: Annotated[
        float, typer.Option("--timeout", min=0.1, help="Seconds to wait for the vehicle.")
    ] = 30.0,
) -> None:
    """Give a vehicle a MAVLink 2 signing key (SETUP_SIGNING) and check that it signs with it.

    ArduPilot then requires signed packets on every port but SERIAL0 (USB). Exit code 0 when
    the vehicle's packets verify with the key, 1 when it did not take it, 2 on bad input.
    """
    import asyncio

    from gcs.link.signing import SigningKeyError, parse_signing_key
    from gcs.link.transport import ConnectionStringError, LinkOpenError, parse_connection_string

    try:
        parse_connection_string(connect)
        secret = parse_signing_key(key)
        if not any(secret):
            raise SigningKeyError("signing key: an all-zero key turns signing off; give a real one")
    except (ConnectionStringError, SigningKeyError) as exc:
        raise exit_bad_input(exc) from None

    from gcs.link.signing_setup import SigningSetupError, provision

    try:
        report = asyncio.run(provision(connect, secret, sysid=sysid, wait_s=timeout))
    except LinkOpenError as exc:
        raise exit_bad_input(exc) from None
    except SigningSetupError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        raise typer.Exit(code=1) from None
    print(report.describe(connect))


# --- gcs fly / gcs demo / gcs priorities reload (defined in gcs/flight_cli.py) ---------------

from gcs.flight_cli import register_flight_commands  # noqa: E402

register_flight_commands(app)


def main() -> None:
    """Console-script entry point: a usage error (bad option value, unknown option) is one
    line on stderr and exit code 2, like every other bad input; not click's framed box."""
    try:
        code = app(standalone_mode=False)
    except typer.Abort:
        raise SystemExit(130) from None
    except Exception as exc:
        # typer's (vendored click) usage errors carry exit_code 2 and format_message()
        if getattr(exc, "exit_code", None) != 2 or not hasattr(exc, "format_message"):
            raise
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:  # bare `gcs`: help
            print(ctx.get_help(), file=sys.stderr)
            raise SystemExit(2) from None
        command = ctx.command_path if ctx is not None else "gcs"
        print(f"error: {command}: {' '.join(str(exc.format_message()).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()

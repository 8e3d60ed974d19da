"""`gcs fly`, `gcs demo` and `gcs priorities reload`: argument parsing around ``gcs.swarm.flight``.

Everything that can be checked before a link
opens (scenario, connection strings, signing key) is checked first, so bad input exits 2 with
one line on stderr and nothing is ever sent to a vehicle.
"""

from __future__ import annotations

import json
import math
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


class MethodChoice(StrEnum):
    """Which law(s) `gcs simulate` and `gcs demo` fly; both = classic then priority."""

    classic = "classic"
    priority = "priority"
    both = "both"

    def methods(self) -> list[str]:
        return ["classic", "priority"] if self is MethodChoice.both else [self.value]


class FlavourChoice(StrEnum):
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


class SetpointKind(StrEnum):
    auto = "auto"
    velocity = "velocity"
    position_velocity = "position-velocity"


class AltitudeRef(StrEnum):
    ground = "ground"
    amsl = "amsl"


# options `fly` and `demo` share, spelled once
OutOption = Annotated[
    Path | None, typer.Option("--out", help="Run directory (default: runs/<UTC time>/).")
]
JsonOption = Annotated[
    bool,
    typer.Option("--json", help="Print one JSON object only (layout: gcs.results.summary_schema)."),
]
SetpointOption = Annotated[
    SetpointKind,
    typer.Option(
        "--setpoint",
        help="What each tick sends a steered vehicle: position + velocity (the law's velocity "
        "integrated into a position target in the vehicle's local frame, with the velocity as "
        "feed-forward), velocity only, or auto (position + velocity for PX4, velocity for "
        "ArduCopter).",
    ),
]
PlotsOption = Annotated[
    Path | None, typer.Option("--plots", help="Also write figures + HTML report here.")
]
WebOption = Annotated[
    str | None,
    typer.Option(
        "--web",
        metavar="[HOST:]PORT",
        help="Serve a live map of the swarm in the browser (host default 127.0.0.1).",
    ),
]
WebControlOption = Annotated[
    bool,
    typer.Option(
        "--web-control",
        help="Let the map hold all, land all or reload priorities; each command needs the "
        "token printed at start-up.",
    ),
]
WebTilesOption = Annotated[
    str | None,
    typer.Option(
        "--web-tiles",
        help="Background tiles for the map, a URL with {z}/{x}/{y} (the browser fetches "
        "them; off by default, the page works offline).",
    ),
]


def web_address_arg(text: str | None, control: bool = False) -> Any:
    """``--web`` parsed before anything flies (None: no map); bad input exits 2."""
    from gcs.web.access import WebAddressError, parse_web_address

    if text is None:
        if control:
            raise exit_bad_input("--web-control needs --web [HOST:]PORT")
        return None
    try:
        return parse_web_address(text)
    except WebAddressError as exc:
        raise exit_bad_input(exc) from None


def check_plots_dir(plots: Path | None) -> None:
    """``--plots`` must name a directory (or nothing yet), checked before anything flies."""
    if plots is not None and plots.exists() and not plots.is_dir():
        raise exit_bad_input(f"{plots}: --plots must be a directory")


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
        raise exit_bad_input(f"{option} must be a finite number {wanted}, got {value}")


def run_directory(out: Path | None) -> RunDirectory:
    """The run directory, created before anything flies; ``--out`` naming a file is bad input."""
    from gcs.results.run_directory import RunDirectory

    if out is not None and out.exists() and not out.is_dir():
        raise exit_bad_input(f"{out}: --out must be a directory (a file of that name exists)")
    try:
        return RunDirectory(out)
    except OSError as exc:
        where = out if out is not None else "runs/"
        raise exit_bad_input(
            f"{where}: cannot create the run directory ({exc.strerror or exc})"
        ) from None


def exit_bad_input(message: object) -> typer.Exit:
    """Print the one-line error on stderr and return the exit-2 signal (raise it)."""
    text = " ".join(str(message).split())  # always exactly one line
    print(f"error: {text}", file=sys.stderr)
    return typer.Exit(code=2)


def runs_failed(runs: dict[str, dict[str, Any]]) -> bool:
    """True when any vehicle of any run did not arrive or any run had a collision."""
    for run in runs.values():
        if int(run.get("collisions", 0) or 0) > 0:
            return True
        if not all(bool(v.get("arrived")) for v in run.get("vehicles", [])):
            return True
    return False


def load_scenario_arg(path: Path) -> Any:
    from gcs.scenario.errors import ScenarioError
    from gcs.scenario.loading import load_scenario

    try:
        return load_scenario(path)
    except ScenarioError as exc:
        raise exit_bad_input(exc) from None


def signing_key_arg(text: str | None) -> bytes | None:
    if text is None:
        return None
    from gcs.link.transport.signing import SigningKeyError, parse_signing_key

    try:
        return parse_signing_key(text)
    except SigningKeyError as exc:
        raise exit_bad_input(f"--signing-key: {exc}") from None


def default_scenario_path() -> Path:
    """`missions/paper-scenario-1` in the working directory, else next to the package."""
    if DEFAULT_SCENARIO.exists():
        return DEFAULT_SCENARIO
    here = Path(__file__).resolve().parent.parent / DEFAULT_SCENARIO
    return here if here.exists() else DEFAULT_SCENARIO


def flight_facts(result: FlightResult, tlog: Path) -> dict[str, Any]:
    """What summary.json records about the flight itself, next to its metrics (``FlightFacts``)."""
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
        # the control loop in the flight phase: tick times, CPU, setpoint rate and count
        "flight_phase": ex.get("flight_phase"),
        "velocity_trim_mps": ex.get("velocity_trim_mps"),
    }


def finish_run(
    scenario: Scenario,
    results: dict[str, FlightResult],
    run_dir: RunDirectory,
    json_output: bool,
    plots: Path | None,
) -> None:
    """Summaries -> summary.json, stdout (JSON or tables), optional figures, exit code."""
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


def make_view(title: str, json_output: bool) -> Any:
    from gcs.cli.live_view import LiveView

    return LiveView(title, enabled=(not json_output) and sys.stdout.isatty())

"""`gcs upload`: upload a mission file through the MAVLink mission protocol and read it back."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from gcs.cli.common import (
    exit_bad_input,
)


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

    from gcs.link.transport.connection_strings import ConnectionStringError, parse_connection_string
    from gcs.link.transport.link import LinkOpenError
    from gcs.link.transport.signing import SigningKeyError, parse_signing_key
    from gcs.scenario.errors import ScenarioError
    from gcs.scenario.mission_files import load_mission

    if not (math.isfinite(timeout) and timeout <= 3600.0):
        raise exit_bad_input(f"--timeout must be a finite number of seconds <= 3600, got {timeout}")
    try:  # every input is checked before anything is sent
        plan = load_mission(mission_file)
        parse_connection_string(connect)
        key = parse_signing_key(signing_key) if signing_key is not None else None
    except (ScenarioError, ConnectionStringError, SigningKeyError) as exc:
        raise exit_bad_input(exc) from None

    from gcs.link.session.mission_upload import upload_plan
    from gcs.link.session.station import GroundStation
    from gcs.link.session.station_errors import CommandError, MissionError, NoVehicleError

    async def run() -> int:
        async with GroundStation(signing_key=key) as station:
            await station.add_link(connect)
            found = await station.wait_for_vehicles(
                1, sysids=None if sysid is None else [sysid], timeout_s=timeout
            )
            vehicle = found[0]
            reports = await upload_plan(station, vehicle, plan)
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

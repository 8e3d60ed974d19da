"""`gcs signing setup`: give vehicles a MAVLink 2 signing key."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from gcs.cli.common import (
    exit_bad_input,
)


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

    from gcs.link.transport.connection_strings import ConnectionStringError, parse_connection_string
    from gcs.link.transport.link import LinkOpenError
    from gcs.link.transport.signing import SigningKeyError, parse_signing_key

    try:
        parse_connection_string(connect)
        secret = parse_signing_key(key)
        if not any(secret):
            raise SigningKeyError("signing key: an all-zero key turns signing off; give a real one")
    except (ConnectionStringError, SigningKeyError) as exc:
        raise exit_bad_input(exc) from None

    from gcs.link.session.signing_setup import SigningSetupError, provision

    try:
        report = asyncio.run(provision(connect, secret, sysid=sysid, wait_s=timeout))
    except LinkOpenError as exc:
        raise exit_bad_input(exc) from None
    except SigningSetupError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        raise typer.Exit(code=1) from None
    print(report.describe(connect))

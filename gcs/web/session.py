"""What ``gcs fly/demo/report --web`` do with the map: start it, say where it is, stop it.

Kept here so each command gains a few lines only. The start-up line names the URL and, with
control on, the token (also as ``#token=`` in a URL: the fragment never leaves the browser, the
page sends it back only in the ``X-GCS-Token`` header of a command).
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from gcs.web.access import WebAddress, WebAddressError, new_token
from gcs.web.live import LiveFlights
from gcs.web.replay import replay_data
from gcs.web.server import MapServer

CONTROL_LOG = "web-control.log"


def _say(text: str) -> None:
    print(f"gcs: {text}", file=sys.stderr, flush=True)


def _announce(server: MapServer, what: str) -> None:
    if not server.address.loopback:
        _say(f"web map on {server.address.host}: reachable from other machines, not loopback only")
    if server.token:
        _say(f"web {what} {server.url} control ON, token {server.token}")
        _say(f"web control page {server.url}#token={server.token}")
    else:
        _say(f"web {what} {server.url} (view only)")


async def _start(server: MapServer) -> None:
    try:
        await server.start()
    except OSError as exc:
        where = f"{server.address.host}:{server.address.port}"
        raise WebAddressError(f"--web {where}: cannot listen ({exc.strerror or exc})") from None


@contextlib.asynccontextmanager
async def live_map(
    address: WebAddress | None,
    *,
    control: bool,
    run_dir: Path,
    tiles: str | None = None,
) -> AsyncIterator[LiveFlights | None]:
    """The observer to hand each ``SwarmFlight`` (None without ``--web``), served meanwhile."""
    if address is None:
        yield None
        return
    live = LiveFlights(control=control, tiles=tiles)
    server = MapServer(
        address,
        live=live,
        token=new_token() if control else None,
        log_path=run_dir / CONTROL_LOG,
        say=_say,
    )
    await _start(server)
    _announce(server, "map")
    try:
        yield live
    finally:
        await server.close()


async def serve_replay(
    address: WebAddress, run: Path, tiles: str | None = None, scenario: Any = None
) -> None:
    """Serve one recorded run until SIGINT/SIGTERM (``scenario``: as ``gcs report --scenario``)."""
    data = replay_data(run, tiles=tiles, scenario=scenario)
    server = MapServer(address, replay=data, say=_say)
    await _start(server)
    _announce(server, "replay")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        await server.close()

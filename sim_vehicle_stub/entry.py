"""The ``sim-vehicle`` console script: a quiet Ctrl-C while the command line still imports."""

from __future__ import annotations

import signal
import sys


def _interrupted_while_starting(signum: int, frame: object) -> None:
    sys.exit(130)  # no traceback from inside typer's import


def main() -> None:
    signal.signal(signal.SIGINT, _interrupted_while_starting)
    from sim_vehicle_stub.cli import main as cli_main  # imports typer (~0.2 s)

    cli_main()

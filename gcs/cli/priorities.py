"""`gcs priorities reload`: make a running `gcs fly` re-read its priority file."""

from __future__ import annotations

import os
import signal
from typing import TYPE_CHECKING, Annotated

import typer

from gcs.cli.common import exit_bad_input

if TYPE_CHECKING:
    pass


def priorities_reload(
    pid: Annotated[int, typer.Option("--pid", help="Process id of the running `gcs fly`.")],
) -> None:
    """Make a running `gcs fly` re-read its priority file (sends it SIGHUP)."""
    if not 0 < pid < 2**31:  # os.kill takes a C int
        raise exit_bad_input(f"--pid must be a positive process id, got {pid}")
    try:
        os.kill(pid, signal.SIGHUP)
    except ProcessLookupError:
        raise exit_bad_input(f"--pid {pid}: no such process") from None
    except PermissionError:
        raise exit_bad_input(f"--pid {pid}: not allowed to signal that process") from None
    print(f"asked process {pid} to reload its priority file")

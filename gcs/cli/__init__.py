"""The ``gcs`` command line: thin wrappers over the library, one module per command."""

import signal
import sys


def _interrupted_while_starting(signum: int, frame: object) -> None:
    """Ctrl-C while the command line is still importing: exit 130 quietly, no traceback."""
    sys.exit(130)


# main() puts Python's own handler back before any command runs
signal.signal(signal.SIGINT, _interrupted_while_starting)

from gcs.cli.app import main  # noqa: E402  (after the handler: typer's import takes ~0.2 s)

__all__ = ["main"]

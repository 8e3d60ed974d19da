"""Shared pytest configuration.

MAVLink 2 is chosen here, once for the whole session: pymavlink's mavutil reads the
``MAVLINK20`` environment variable and keeps the dialect in a module global, so setting them
from whichever test helper happened to be imported first made the test process (and the
subprocesses it starts, which inherit the environment) depend on import order.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pytest_configure(config: pytest.Config) -> None:
    """Every mavutil connection in this session (and in child processes) speaks MAVLink 2."""
    os.environ["MAVLINK20"] = "1"
    # signed links persist their timestamp per user; tests keep theirs out of the user's home
    os.environ.setdefault("SWARM_GCS_STATE_DIR", tempfile.mkdtemp(prefix="gcs-state-"))
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")

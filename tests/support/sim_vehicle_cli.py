"""`sim-vehicle` as a command: the line that runs its CLI in a child process, and the
directory (the repository's root) it is run from."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-c", "from sim_vehicle_stub.cli import main; main()"]

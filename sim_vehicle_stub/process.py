"""`sim-vehicle` as a child process: start it, wait for ``ready``, stop it, read its stats.

For benchmarks and tests that want the emulator off their own core (and GIL).
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any


def start_sim_vehicle(*args: str) -> subprocess.Popen[str]:
    """Start ``python -m sim_vehicle_stub ARGS`` and return once it printed ``ready``; its
    stderr is raised in a RuntimeError if it exits first."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle_stub", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    proc.wait(10)
    err = proc.stderr.read() if proc.stderr else ""
    raise RuntimeError(f"sim-vehicle did not start (exit {proc.returncode}): {err.strip()}")


def stop_sim_vehicle(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> dict[str, Any]:
    """SIGTERM, wait, and return the figures of its ``stats`` line (empty if it printed none,
    e.g. when it had to be killed)."""
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return {}
    lines = [ln for ln in out.splitlines() if ln.startswith("stats ")]
    return json.loads(lines[-1].removeprefix("stats ")) if lines else {}

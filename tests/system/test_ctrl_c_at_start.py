"""Ctrl-C while a command is still starting (importing its libraries) exits 130, quietly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("command", [["gcs", "demo"], ["sim-vehicle", "--count", "1"]])
@pytest.mark.parametrize("delay_s", [0.05, 0.15, 0.3])
def test_ctrl_c_while_starting_exits_130_without_a_traceback(
    command: list[str], delay_s: float, tmp_path: Path
) -> None:
    exe = BIN / command[0]
    if not exe.exists():
        pytest.skip(f"{exe} is not installed (pip install -e .)")
    proc = subprocess.Popen(
        [str(exe), *command[1:]],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err, err
    # sim-vehicle that got as far as serving stops cleanly (0); anything earlier is 130
    assert proc.returncode in ((130,) if command[0] == "gcs" else (130, 0)), err

"""`gcs fly` frozen for 3.3 s in flight (SIGSTOP, then SIGCONT: a loaded or suspended machine)
against `sim-vehicle` in another process, which flies on meanwhile.

Before the fix, the ground station's first tick after waking (in 5 of 7 runs) came before it
had read what the vehicles sent while it was frozen, so the silence it measured was its own:
it called all five lost at once, the flight ended with nobody left to fly, and `gcs fly`
exited 1 leaving them armed in GUIDED. Silence now counts only while the ground station
listens: nobody is lost, every vehicle arrives and ends landed and disarmed, and the
operator is told about the stall. No timing asserts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sim_vehicle_stub.process import start_sim_vehicle, stop_sim_vehicle
from tests.support.freezing import freeze_for, never_left_frozen
from tests.support.netutil import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
#: longer than the 3 s heartbeat timeout, and with the heartbeat period (1 s) shorter than
#: the emulated ArduPilot's FS_GCS_TIMEOUT (5 s), so that its own failsafe stays out of it
STALL_S = 3.3

pytestmark = pytest.mark.skipif(
    not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP/SIGCONT (POSIX)"
)


@pytest.mark.timeout(300)
def test_a_ground_station_frozen_for_seconds_loses_nobody(tmp_path: Path) -> None:
    port = free_udp_port()
    emulator = start_sim_vehicle(
        *("--scenario", str(PAPER), "--flavour", "ardupilot", "--transport", "shared-udp"),
        *("--base-port", str(port), "--boot-time", "1"),
    )
    lines: list[str] = []
    flying = threading.Event()
    try:
        args = [str(PAPER), "--method", "priority", "--json", "--out", str(tmp_path / "run")]
        gcs = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", *args, "--connect", f"udpin:127.0.0.1:{port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

        def read_stderr() -> None:
            assert gcs.stderr is not None
            for line in gcs.stderr:
                lines.append(line)
                if "flying priority" in line:
                    flying.set()

        reader = threading.Thread(target=read_stderr, daemon=True)
        reader.start()
        with never_left_frozen(gcs):
            assert flying.wait(180), "".join(lines)[-3000:]
            time.sleep(2.0)  # in flight, before any two routes meet
            freeze_for(gcs, STALL_S)
            out = gcs.stdout.read() if gcs.stdout is not None else ""
            gcs.wait(timeout=240)
        reader.join(10)
    finally:
        stop_sim_vehicle(emulator)
    err = "".join(lines)
    assert gcs.returncode == 0, err[-3000:]
    assert "LINK LOST" not in err, err[-3000:]
    assert "stalled for" in err, err[-3000:]  # the operator is told what happened
    run = json.loads(out)["runs"]["priority"]
    assert run["collisions"] == 0
    for v in run["vehicles"]:
        assert v["arrived"], v
        assert v["end"]["armed"] is False and v["end"]["phase"] == "landed", v["end"]

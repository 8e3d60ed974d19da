"""Real ArduCopter SITL: `gcs fly` frozen (SIGSTOP) for longer than FS_GCS_TIMEOUT while the
vehicles climb after their takeoff command.

ArduCopter's own GCS failsafe (FS_GCS_ENABLE = 5, set by the bring-up) then switches them to
LAND. Before, the bring-up's climb wait did not look at that: it ran out its 60 s for vehicles
already landing by themselves ("climb to 5 m not reached within 60 s (armed=False,
mode=LAND)"). Now the climb is abandoned the moment a vehicle is seen out of GUIDED, the line
quotes ArduCopter's "GCS Failsafe", and every vehicle ends landed and disarmed. No timing
asserts. Skips where ArduCopter SITL is absent.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from tests.support.freezing import freeze_for, never_left_frozen
from tests.support.sitl import ardupilot_sitl
from tests.support.sitl_flights import X10, homes_at_starts

SPEEDUP = 3.0
#: wall seconds: 7.5 s of SITL time, over ArduCopter's 5 s FS_GCS_TIMEOUT
STALL_S = 2.5
#: metres above home that show a vehicle climbing after NAV_TAKEOFF (its start is at 5 m)
CLIMBING_M = 1.0

pytestmark = pytest.mark.skipif(
    not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP/SIGCONT (POSIX)"
)


def wait_all_climbing(tlog: Path, n: int, gcs: subprocess.Popen[str], timeout_s: float) -> None:
    """Follow the flight's own tlog until every vehicle is armed and at least ``CLIMBING_M``
    above its home: the takeoff was sent and taken, so a stall now falls in the climb (an
    armed-only wait let a loaded run freeze before the takeoff, when ArduCopter's failsafe
    disarms on the ground instead)."""
    deadline = time.monotonic() + timeout_s
    while not tlog.exists():
        assert gcs.poll() is None and time.monotonic() < deadline, "no tlog"
        time.sleep(0.1)
    log = mavutil.mavlink_connection(str(tlog))
    armed: set[int] = set()
    up: set[int] = set()
    while len(armed & up) < n:
        assert gcs.poll() is None and time.monotonic() < deadline, f"armed {armed}, up {up}"
        msg = log.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"])
        if msg is None:
            time.sleep(0.05)
        elif msg.get_type() == "GLOBAL_POSITION_INT":
            if msg.relative_alt > CLIMBING_M * 1000:
                up.add(msg.get_srcSystem())
        elif msg.type != mavutil.mavlink.MAV_TYPE_GCS and msg.base_mode & 128:
            armed.add(msg.get_srcSystem())


@pytest.mark.timeout(600)
def test_a_stall_during_the_climb_ends_the_bring_up_at_once_and_all_land(tmp_path: Path) -> None:
    from gcs.scenario.loading import load_scenario

    scenario = load_scenario(X10)
    out = Path(tempfile.mkdtemp(dir=tmp_path))
    lines: list[str] = []
    with ardupilot_sitl(5, homes=homes_at_starts(scenario), speedup=SPEEDUP) as sitl:
        args = [str(X10), "--method", "priority", "--speedup", str(SPEEDUP), "--json"]
        args += ["--out", str(out)]
        for url in sitl.connect:
            args += ["--connect", url]
        gcs = subprocess.Popen(
            [sys.executable, "-m", "gcs", "fly", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        assert gcs.stderr is not None and gcs.stdout is not None
        reader = threading.Thread(target=lambda: lines.extend(gcs.stderr), daemon=True)
        reader.start()
        with never_left_frozen(gcs):
            wait_all_climbing(out / "priority.tlog", len(sitl.connect), gcs, 240)
            freeze_for(gcs, STALL_S)
            gcs.stdout.read()
            gcs.wait(timeout=300)
        reader.join(10)
    err = "".join(lines)
    assert gcs.returncode == 1, err[-3000:]
    # in the climb after NAV_TAKEOFF, or (one that got there first) while being placed
    failed = [ln for ln in lines if "bring-up failed" in ln]
    assert failed, err[-3000:]
    print(failed[0])
    assert "climb to 5 m abandoned" in failed[0] or "left GUIDED while being placed" in failed[0]
    assert "LAND" in failed[0] and '"GCS Failsafe"' in failed[0], failed[0]
    assert "not reached within" not in err, err[-3000:]  # no climb budget run out
    summary = json.loads((out / "summary.json").read_text())
    for end in summary["flights"]["priority"]["end_states"]:
        assert end["armed"] is False and end["phase"] == "landed", (end, err[-3000:])
        assert abs(end["position_m"][2]) < 1.0, end

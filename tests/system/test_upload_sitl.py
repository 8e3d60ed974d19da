"""`gcs upload` against real ArduCopter 4.7 SITL (skipped where SITL is absent).

One SITL instance serves the module; its first client is `gcs upload` itself, so the upload
meets ArduPilot still booting (MAV_STATE_BOOT, when a MISSION_COUNT gets NO_SPACE: "Only 0
items are supported") as a user starting SITL and uploading at once does. Then: the example
.waypoints, the storage rules checked item by item on odd values, the emulator's ArduPilot
flavour compared with SITL, and a real difference in what SITL holds still reported.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.link.protocol.modes import Flavour
from gcs.link.protocol.storage import ARDUPILOT_RULES, PX4_RULES, compare_stored
from gcs.link.session.mission_upload import items_for_vehicle
from gcs.scenario.mission_files import load_mission
from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support import mission_client as mc
from tests.support.netutil import free_tcp_port
from tests.support.sitl import DEFAULT_HOME, SitlSwarm, ardupilot_sitl

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "missions" / "examples" / "survey-square.plan"
WAYPOINTS = ROOT / "missions" / "examples" / "survey-square.waypoints"

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def sitl() -> Iterator[SitlSwarm]:
    with ardupilot_sitl(1) as swarm:
        yield swarm


def gcs_upload(path: Path, url: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs", "upload", str(path), "--connect", url,
         "--sysid", "1", "--timeout", "30"],
        capture_output=True, text=True, timeout=90, cwd=ROOT,
    )  # fmt: skip


def test_plan_with_fence_and_rally_right_after_boot(sitl: SitlSwarm) -> None:
    res = gcs_upload(PLAN, sitl.connect[0])
    assert res.returncode == 0, res.stderr
    plan = load_mission(PLAN)
    n_mission = len(items_for_vehicle(plan, Flavour.ARDUPILOT))
    assert f"uploaded {n_mission} mission item(s); read back equal" in res.stdout
    assert f"uploaded {len(plan.fence)} fence item(s); read back equal" in res.stdout
    assert f"uploaded {len(plan.rally)} rally item(s); read back equal" in res.stdout
    assert len(plan.fence) == 4 and len(plan.rally) == 1


def test_waypoints_file(sitl: SitlSwarm) -> None:
    res = gcs_upload(WAYPOINTS, sitl.connect[0])
    assert res.returncode == 0, res.stderr
    assert "uploaded 9 mission item(s); read back equal" in res.stdout


def _connect(url: str):
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    mc.wait_booted(conn, 1)
    return conn


def _emulator_read_back() -> dict[int, list]:
    """The odd items through the emulator's ArduPilot flavour, read back."""
    port = free_tcp_port()
    emu = Emulator([VehicleSetup(1, *DEFAULT_HOME)], flavour="ardupilot", base_port=port,
                   clock=SimClock(5.0), boot_time_s=0.5)  # fmt: skip
    out = {}
    with emu.run_in_thread():
        conn = _connect(f"tcp:127.0.0.1:{port}")
        try:
            for mtype, pairs in ((0, mc.ODD_MISSION), (1, mc.ODD_FENCE), (2, mc.ODD_RALLY)):
                assert mc.upload(conn, mc.items([r for r, _ in pairs], mtype))[0] == 0
                out[mtype] = mc.download(conn, mtype)
        finally:
            conn.close()
    return out


def test_storage_rules_and_emulator_match_sitl(sitl: SitlSwarm) -> None:
    conn = _connect(sitl.connect[0])
    try:
        back = {}
        for mtype, pairs in ((0, mc.ODD_MISSION), (1, mc.ODD_FENCE), (2, mc.ODD_RALLY)):
            sent = mc.items([r for r, _ in pairs], mtype)
            ack, texts = mc.upload(conn, sent)
            assert ack == 0, (mtype, ack, texts)
            back[mtype] = mc.download(conn, mtype)
            # the GCS's ArduPilot rules predict every field SITL reports
            assert compare_stored(sent, back[mtype], ARDUPILOT_RULES) == []
            # and the values are the ones the emulator tests expect
            want = mc.expected_rows(pairs)
            for k, (got, w) in enumerate(zip(mc.as_rows(back[mtype]), want, strict=True)):
                if w is not None:
                    assert got == w, f"type {mtype} item {k}"
        refused = []
        for row, _ in mc.NAN_REFUSED:
            refused.append(mc.upload(conn, mc.items([mc.ODD_MISSION[0][0], row]))[0])
    finally:
        conn.close()
    assert refused == [result for _, result in mc.NAN_REFUSED]
    # without ArduPilot's rules the same read-back is "different" (the rules are needed)
    sent = mc.items([r for r, _ in mc.ODD_MISSION])
    assert compare_stored(sent, back[0], PX4_RULES) != []
    # the emulator's ArduPilot flavour reports exactly what SITL reports (home aside)
    emu = _emulator_read_back()
    for mtype in (0, 1, 2):
        skip = 1 if mtype == 0 else 0
        assert mc.as_rows(emu[mtype])[skip:] == mc.as_rows(back[mtype])[skip:]
        assert [i.autocontinue for i in emu[mtype]] == [i.autocontinue for i in back[mtype]]


def test_real_difference_in_sitl_read_back_is_reported(sitl: SitlSwarm) -> None:
    """SITL holds the .waypoints mission; a file differing in one stored coordinate, one
    stored param or one command is reported as different, field named."""
    plan = load_mission(WAYPOINTS)
    items = items_for_vehicle(plan, Flavour.ARDUPILOT)
    conn = _connect(sitl.connect[0])
    try:
        assert mc.upload(conn, [ARDUPILOT_RULES.prepare(it) for it in items])[0] == 0
        back = mc.download(conn, 0)
    finally:
        conn.close()
    assert compare_stored(items, back, ARDUPILOT_RULES) == []
    moved = list(items)
    moved[3] = replace(items[3], x=items[3].x + 10)  # ~1 m north
    assert compare_stored(moved, back, ARDUPILOT_RULES) == [
        f"item 3 x: uploaded {items[3].x + 10}, read back {items[3].x}"
    ]
    faster = list(items)
    faster[2] = replace(items[2], param2=5.0)  # DO_CHANGE_SPEED 3 -> 5 m/s
    assert compare_stored(faster, back, ARDUPILOT_RULES) == [
        "item 2 param2: uploaded 5.0, read back 3.0"
    ]
    other = list(items)
    other[4] = replace(items[4], command=82)  # WAYPOINT -> SPLINE_WAYPOINT
    assert compare_stored(other, back, ARDUPILOT_RULES) == [
        "item 4 command: uploaded 82, read back 16"
    ]


def test_plan_with_fence_and_rally_on_px4_sitl() -> None:
    """The same .plan against real PX4 1.15 SITL: accepted and read back equal under PX4's
    rules (fence items come back with autocontinue 0), and the .waypoints file too."""
    from tests.support.sitl import px4_sitl, require_px4

    require_px4()
    with px4_sitl(1, first_instance=8) as px4:
        url, sysid = px4.connect[0], px4.sysids[0]

        def upload(path: Path) -> subprocess.CompletedProcess[str]:
            return subprocess.run(
                [sys.executable, "-m", "gcs", "upload", str(path), "--connect", url,
                 "--sysid", str(sysid), "--timeout", "30"],
                capture_output=True, text=True, timeout=90, cwd=ROOT,
            )  # fmt: skip

        res = upload(PLAN)
        assert res.returncode == 0, res.stdout + res.stderr
        plan = load_mission(PLAN)
        n_mission = len(items_for_vehicle(plan, Flavour.PX4))
        assert f"uploaded {n_mission} mission item(s); read back equal" in res.stdout
        assert f"uploaded {len(plan.fence)} fence item(s); read back equal" in res.stdout
        assert f"uploaded {len(plan.rally)} rally item(s); read back equal" in res.stdout
        res = upload(WAYPOINTS)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "read back equal" in res.stdout

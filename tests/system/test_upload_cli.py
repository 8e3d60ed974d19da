"""`gcs upload` as a user runs it (the console entry point in a subprocess): uploads to the
emulated PX4 and ArduPilot read back equal; malformed input exits 2 and sends nothing; no
vehicle exits 1 with a clear line."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.modes import Flavour
from gcs.link.session.mission_upload import items_for_vehicle
from gcs.scenario.mission_files import load_mission
from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.netutil import LOOPBACK, free_port_block, free_tcp_port, udp_socket_on_loopback

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "missions" / "examples" / "survey-square.plan"
WAYPOINTS = ROOT / "missions" / "examples" / "survey-square.waypoints"

WPL_OK = "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.3977420\t8.5455940\t488\t1\n"
WPL_ROW = "1\t0\t3\t16\t0\t0\t0\t0\t47.3978\t8.5457\t10\t1\n"


def gcs_upload(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs", "upload", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def _plan_without_coordinates() -> str:
    doc = json.loads(PLAN.read_text())
    for item in doc["mission"]["items"]:
        if item.get("command") == 16:
            item["params"][4] = None
            break
    return json.dumps(doc)


def _plan_with(edit) -> str:
    """The example .plan, changed by ``edit(doc)``, as JSON text."""
    doc = json.loads(PLAN.read_text())
    edit(doc)
    return json.dumps(doc)


def _set(path: tuple, value: object):
    def edit(doc: dict) -> None:
        node = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return edit


TAKEOFF_LAT = ("mission", "items", 0, "params", 4)
WPL_LAND = "1\t0\t3\t21\t0\t0\t0\t0\t91.5\t8.5457\t0\t1\n"
HUGE = "9" * 5000

MALFORMED = [
    ("bad.plan", "{ this is not json", "bad.plan"),
    ("version.waypoints", "QGC WPL 100\n" + WPL_ROW, "expected 'QGC WPL 110'"),
    ("cmd.waypoints", WPL_OK + WPL_ROW.replace("\t16\t", "\t999\t"), "unknown MAV_CMD 999"),
    ("nocoord.plan", _plan_without_coordinates(), "has no coordinates"),
    ("deep.plan", "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (
        "digits.plan",
        _plan_with(_set(("mission", "cruiseSpeed"), 0)).replace(
            '"cruiseSpeed": 0', f'"cruiseSpeed": {HUGE}'
        ),
        "mission.cruiseSpeed: not a finite number",
    ),
    ("digits.waypoints", WPL_OK + WPL_ROW.replace("\t10\t1", f"\t{HUGE}\t1"), "line 3"),
    ("takeoff.plan", _plan_with(_set(TAKEOFF_LAT, 95.0)), "mission.items[0]: latitude/longitude"),
    ("land.waypoints", WPL_OK + WPL_LAND, "line 3: latitude/longitude 91.5"),
    (
        "home.plan",
        _plan_with(_set(("mission", "plannedHomePosition"), [47.4, 181.0, 488.0])),
        "plannedHomePosition: latitude/longitude",
    ),
    ("f32.plan", _plan_with(_set(("mission", "items", 1, "params", 1), 1e39)), "float32"),
    ("f32.waypoints", WPL_OK + WPL_ROW.replace("\t0\t0\t0\t0\t", "\t5e38\t0\t0\t0\t"), "float32"),
]


@pytest.fixture
def listener() -> socket.socket:
    """A UDP socket standing in for a vehicle: it records whatever the GCS sends it."""
    s = udp_socket_on_loopback(timeout_s=0.3)
    yield s
    s.close()


def _received_anything(s: socket.socket) -> bool:
    try:
        s.recv(4096)
        return True
    except TimeoutError:
        return False


@pytest.mark.parametrize(("name", "text", "fragment"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_file_exits_2_with_one_line_and_sends_nothing(
    tmp_path: Path, listener: socket.socket, name: str, text: str, fragment: str
) -> None:
    path = tmp_path / name
    path.write_text(text)
    port = listener.getsockname()[1]
    res = gcs_upload(str(path), "--connect", f"udpout:{LOOPBACK}:{port}", "--timeout", "1")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0]
    assert name in lines[0]  # names the file
    assert res.stdout == ""
    assert not _received_anything(listener)  # not even a heartbeat went out


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--connect", "udpout:127.0.0.1"], "missing ':PORT'"),
        (["--connect", "carrier-pigeon:1:2"], "unknown kind"),
        (["--connect", "udpout:127.0.0.1:9", "--signing-key", "abc"], "signing key"),
    ],
)
def test_bad_connection_or_key_exits_2(args: list[str], fragment: str) -> None:
    res = gcs_upload(str(PLAN), *args)
    assert res.returncode == 2
    assert fragment in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_no_vehicle_exits_1_naming_the_link(listener: socket.socket) -> None:
    port = listener.getsockname()[1]
    url = f"udpout:{LOOPBACK}:{port}"
    res = gcs_upload(str(WAYPOINTS), "--connect", url, "--timeout", "0.5")
    assert res.returncode == 1
    assert "no heartbeat" in res.stderr and url in res.stderr
    # it did talk (GCS heartbeats) but uploaded nothing: no MISSION_COUNT went out
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    kinds = set()
    while True:
        try:
            data = listener.recv(4096)
        except TimeoutError:
            break
        kinds |= {m.get_type() for m in parser.parse_buffer(data) or []}
    assert kinds == {"HEARTBEAT"}


# --- against the emulator: the real mission protocol, verified by read-back -----------------


async def _gcs_upload_async(*args: str) -> tuple[int, str, str]:
    """``gcs upload ARGS`` in a subprocess while this event loop keeps an emulator running."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "gcs",
        "upload",
        *args,
        cwd=ROOT,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(proc.communicate(), 60)
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


async def _upload_to_emulator(
    flavour: str, mission: Path, extra: list[str]
) -> tuple[int, str, str, Emulator]:
    transport = "udp" if flavour == "px4" else "tcp"
    base = free_port_block(1, transport)
    home = VehicleSetup(3, 47.3977420, 8.5455940, 488.0)
    emu = Emulator([home], flavour, transport, base_port=base, clock=SimClock(1.0))
    url = f"udpin:{LOOPBACK}:{base}" if flavour == "px4" else f"tcp:{LOOPBACK}:{base}"
    async with emu:
        code, out, err = await _gcs_upload_async(
            str(mission), "--connect", url, "--timeout", "20", *extra
        )
    return code, out, err, emu


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("mission", [PLAN, WAYPOINTS], ids=["plan", "waypoints"])
def test_upload_reads_back_equal_on_both_flavours(flavour: str, mission: Path) -> None:
    code, out, err, emu = asyncio.run(_upload_to_emulator(flavour, mission, ["--sysid", "3"]))
    assert code == 0, err
    plan = load_mission(mission)
    assert (
        f"uploaded {len(items_for_vehicle(plan, Flavour(flavour)))} mission item(s); "
        "read back equal"
        in out
    )
    # what the vehicle now holds is the file's mission, item by item
    stored = emu.autopilot(3).mission.server.items(0)
    nav = plan.nav_items
    offset = 1 if flavour == "ardupilot" else 0  # ArduPilot keeps home in seq 0
    assert len(stored) == len(nav) + offset
    for want, got in zip(nav, stored[offset:], strict=True):
        assert (got.command, got.x, got.y) == (want.command, want.x, want.y)
        assert got.z == pytest.approx(want.z)
    if plan.fence:
        assert "fence item(s); read back equal" in out
        assert len(emu.autopilot(3).mission.server.items(1)) == len(plan.fence)
    if plan.rally:
        assert len(emu.autopilot(3).mission.server.items(2)) == len(plan.rally)


def test_signed_upload_reads_back_equal() -> None:
    key = "ab" * 32

    async def run() -> tuple[int, str]:
        base = free_port_block(1, "udp")
        emu = Emulator(
            [VehicleSetup(1, 47.3977420, 8.5455940, 488.0)],
            "px4",
            "udp",
            base_port=base,
            clock=SimClock(1.0),
            signing_key=bytes.fromhex(key),
        )
        async with emu:
            code, out, err = await _gcs_upload_async(
                str(WAYPOINTS), "--connect", f"udpin:{LOOPBACK}:{base}", "--signing-key", key
            )
        stored = len(emu.autopilot(1).mission.server.items(0))
        assert stored == len(load_mission(WAYPOINTS).nav_items)
        return code, out + err

    code, text = asyncio.run(run())
    assert code == 0 and "read back equal" in text


def test_nothing_listening_on_tcp_exits_1_saying_so() -> None:
    port = free_tcp_port()  # free a moment ago: nobody listens there
    res = gcs_upload(str(PLAN), "--connect", f"tcp:{LOOPBACK}:{port}", "--timeout", "0.5")
    assert res.returncode == 1
    (line,) = res.stderr.strip().splitlines()
    assert "no heartbeat" in line and "never connected" in line

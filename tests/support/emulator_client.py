"""A small pymavlink ground-station client for the emulator tests (real sockets, no mocks)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import struct
import time
import warnings
from collections.abc import Awaitable, Callable, Iterator
from typing import Any, TypeVar

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub.emulator import Emulator
from sim_vehicle_stub.faults import FaultConfig
from sim_vehicle_stub.vehicles import VehicleSetup
from swarm_base.clock import SimClock
from tests.support.netutil import free_udp_port

GCS_SYSID = 255
GCS_COMPID = 190
VELOCITY_ONLY = 3527  # type_mask: ignore position, acceleration, yaw, yaw rate
HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
T = TypeVar("T")


def connect(url: str, key: bytes | None = None, sign: bool = True) -> Any:
    """A pymavlink connection speaking MAVLink 2 (optionally signing with ``key``).

    MAVLink 2 is chosen for the session by tests/conftest.py (MAVLINK20=1); refuse to build a
    MAVLink 1 connection silently if that did not happen.
    """
    if os.environ.get("MAVLINK20") != "1":
        raise RuntimeError("MAVLINK20=1 is not set; tests/conftest.py sets it for the session")
    conn = mavutil.mavlink_connection(
        url, source_system=GCS_SYSID, source_component=GCS_COMPID, dialect="ardupilotmega"
    )
    if key is not None:
        conn.setup_signing(key, sign_outgoing=sign)
    return conn


def wait_peer(conn: Any, timeout: float = 5.0) -> bool:
    """A udpin connection replies to whoever it last heard from: wait to hear something."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        conn.recv_match(blocking=True, timeout=0.2)
        if getattr(conn, "clients", None) or getattr(conn, "last_address", None):
            return True
    return False


def recv(
    conn: Any,
    msg_type: str | list[str],
    timeout: float,
    sysid: int | None = None,
    cond: Callable[[Any], bool] | None = None,
) -> Any | None:
    """First message of ``msg_type`` (from ``sysid``, satisfying ``cond``) within ``timeout`` s."""
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        msg = conn.recv_match(type=msg_type, blocking=True, timeout=min(left, 0.2))
        if msg is None:
            continue
        if sysid is not None and msg.get_srcSystem() != sysid:
            continue
        if cond is None or cond(msg):
            return msg
    return None


def command(
    conn: Any,
    sysid: int,
    cmd: int,
    *params: float,
    timeout: float = 1.0,
    attempts: int = 5,
) -> tuple[int | None, int]:
    """COMMAND_LONG with retries: (result or None if never acknowledged, attempts used)."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    for attempt in range(1, attempts + 1):
        conn.mav.command_long_send(sysid, 1, cmd, attempt - 1, *p)
        ack = recv(conn, "COMMAND_ACK", timeout, sysid=sysid, cond=lambda m: m.command == cmd)
        if ack is not None:
            return ack.result, attempt
    return None, attempts


def command_until(
    conn: Any, sysid: int, cmd: int, *params: float, within: float = 20.0
) -> int | None:
    """Repeat a command (as a GCS waiting for the EKF would) until it is ACCEPTED."""
    end = time.monotonic() + within
    result = None
    while time.monotonic() < end:
        result, _ = command(conn, sysid, cmd, *params)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            return result
        time.sleep(0.2)
    return result


def send_velocity_ned(conn: Any, sysid: int, vn: float, ve: float, vd: float) -> None:
    conn.mav.set_position_target_local_ned_send(
        0, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
        0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0,
    )  # fmt: skip


def wait_until(pred: Callable[[], bool], timeout: float, period: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period)
    return pred()


async def eventually(
    pred: Callable[[], Awaitable[bool]], timeout_s: float, period_s: float = 0.05
) -> bool:
    """Await ``pred()`` every ``period_s`` until it holds (True) or ``timeout_s`` passes."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if await pred():
            return True
        await asyncio.sleep(period_s)
    return False


def sim_sleep(clock: SimClock, sim_seconds: float) -> None:
    """Block for a simulated interval (the tests' notion of time)."""
    time.sleep(clock.wall_of(sim_seconds))


def speed(v: tuple[float, float, float]) -> float:
    return math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)


@contextlib.contextmanager
def px4_on_udp(
    vehicles: list[VehicleSetup] | None = None,
    clock: SimClock | None = None,
    faults: FaultConfig | None = None,
    transport: str = "udp",
) -> Iterator[tuple[Emulator, Any]]:
    """PX4 vehicles (default: sysid 1 at HOME) booted and ready to arm, on a free loopback UDP
    port, with a udpin connection that has heard them; both are closed afterwards."""
    port = free_udp_port()
    emu = Emulator(
        vehicles or [VehicleSetup(1, *HOME)],
        transport=transport,
        base_port=port,
        boot_time_s=0.0,
        clock=clock,
        faults=faults,
    )
    with emu.run_in_thread():
        conn = connect(f"udpin:127.0.0.1:{port}")
        try:
            assert wait_peer(conn)
            yield emu, conn
        finally:
            conn.close()


def observe_unthinned(
    make: Callable[[], Emulator], observe: Callable[[Emulator], T], attempts: int = 3
) -> T:
    """``observe`` a fresh emulator from ``make`` (run in a thread); taken again, up to
    ``attempts`` times, while the emulator reports that a sustained CPU overload made it thin
    its telemetry (its rates then say nothing about the emulator). The last attempt is kept
    either way, with a warning, so the checks still judge it."""
    for attempt in range(1, attempts + 1):
        emu = make()
        with emu.run_in_thread():
            result = observe(emu)
        thinned = emu.stats.thinned_wakeups
        if thinned == 0:
            return result
        warnings.warn(
            f"emulator overloaded in attempt {attempt} of {attempts} ({thinned} thinned wake-ups)",
            stacklevel=2,
        )
    return result


def set_px4_int_param(conn: Any, sysid: int, name: bytes, value: int) -> None:
    """PX4 int32 parameters travel bytewise in PARAM_SET's float field."""
    as_float = struct.unpack("<f", struct.pack("<i", value))[0]
    conn.mav.param_set_send(sysid, 1, name, as_float, mavlink.MAV_PARAM_TYPE_INT32)

"""Conformance: SYS_STATUS of the emulator's PX4 flavour against real PX4 1.15 SITL.

MAVSDK's ``health().is_armable`` and QGroundControl's readiness come from SYS_STATUS: PX4's
mavlink stream (src/modules/mavlink/streams/SYS_STATUS.hpp) sets MAV_SYS_STATUS_PREARM_CHECK
in the *health* word only, while the current mode could arm, and fills the sensor bits from
commander's health report. The same observation (the sensor words over the boot, read with
pymavlink) is made on the emulator and, where it is installed, on PX4 SITL (instance 6), and
compared with ``PX4_REFERENCE``: PX4 SITL SIH at first_instance 5, read once SYS_STATUS had
settled (the first message, 0.4 s after start, has empty present/enabled words).

Difference that remains: PX4 SITL's voltage/current are SIH's (16.2 V, current -1 A "unknown");
the emulator models a 4-cell pack draining, which the GCS's battery logic needs.
"""

from __future__ import annotations

import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle_stub import Emulator, SimClock, grid_setups
from tests.support.emulator_client import connect
from tests.support.netutil import free_udp_port
from tests.support.sitl import px4_sitl, require_px4

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
PX4_REFERENCE: dict[str, Any] = {
    "booting": (0x0220000D, 0x0221000D, 0x2200803F),  # before the estimator has a position
    "ready": (0x0220002D, 0x0221002D, 0x3220803F),  # pre-arm checks passed
}


def observe_sys_status(url: str, sysid: int, wall_s: float) -> dict[str, Any]:
    """Sensor words of every SYS_STATUS until the pre-arm bit is healthy (and 2 more)."""
    conn = connect(url)
    words: list[tuple[int, int, int]] = []
    after = 0
    end = time.monotonic() + wall_s
    try:
        while time.monotonic() < end and after < 2:
            m = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != sysid:
                continue
            w = (
                m.onboard_control_sensors_present,
                m.onboard_control_sensors_enabled,
                m.onboard_control_sensors_health,
            )
            if w[0] == 0:
                continue  # PX4's very first message, before commander reported anything
            words.append(w)
            if w[2] & PREARM:
                after += 1
    finally:
        conn.close()
    unhealthy = [w for w in words if not w[2] & PREARM]
    return {
        "first": words[0] if words else None,
        "ready": words[-1] if words else None,
        "prearm_unhealthy_first": bool(unhealthy) and words[0] == unhealthy[0],
        "prearm_never_present_or_enabled": all(not (w[0] | w[1]) & PREARM for w in words),
    }


def _emulator_observation() -> dict[str, Any]:
    port = free_udp_port()
    emu = Emulator(
        grid_setups(1), flavour="px4", base_port=port, clock=SimClock(4.0), boot_time_s=8.0
    )
    with emu.run_in_thread():
        return observe_sys_status(f"udpin:127.0.0.1:{port}", 1, 20.0)


def _check(obs: dict[str, Any], ref: dict[str, Any]) -> None:
    assert obs["prearm_unhealthy_first"] and obs["prearm_never_present_or_enabled"]
    assert obs["ready"] == tuple(ref["ready"])
    assert obs["ready"][2] & PREARM


@pytest.mark.timeout(60)
def test_emulated_px4_sys_status_matches_px4_sitl_reference() -> None:
    obs = _emulator_observation()
    _check(obs, PX4_REFERENCE)
    assert obs["first"] == PX4_REFERENCE["booting"]


@pytest.mark.timeout(120)
def test_emulated_px4_sys_status_matches_live_px4_sitl() -> None:
    require_px4()
    with px4_sitl(1, first_instance=6) as sitl:
        real = observe_sys_status(sitl.connect[0], sitl.sysids[0], 60.0)
    _check(_emulator_observation(), {"ready": real["ready"]})
    assert real["prearm_unhealthy_first"] and real["prearm_never_present_or_enabled"]

"""Conformance: the emulator's ArduPilot flavour against real ArduCopter 4.7 SITL.

One script of MAVLink exchanges (tests/support/ardupilot_script.py: pymavlink over the real TCP
socket) runs against the emulator and, where it is installed, against ArduCopter SITL; both
record what a ground station observes, timed in the vehicle's own simulated time, and the two
observations are compared with the rules in ``RULES``: ACK results, parameter values, modes and
which messages arrive must be equal; rates agree within 10 %; times within a factor; noisy
estimates must both lie in the band a real EKF shows. The script covers boot and stream
requests (only HEARTBEAT until asked, SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM and its MAV1_*
parameter), parameter read/set, GUIDED (ACK 0 even while the EKF boots), arm refusals with their
STATUSTEXTs and then success, GLOBAL_POSITION_INT zeros before the GPS fix and HOME_POSITION
only once home is set, NAV_TAKEOFF (ACK, spool-up, climb), the estimate noise on the ground and
in a steady hover, GUIDED velocity tracking (type_mask 3527, LOCAL_NED) and the stop after
GUID_TIMEOUT, LAND and auto-disarm, mission upload and download.

``SITL_REFERENCE`` is the observation of ArduCopter 4.7.0-dev SITL (../shared/sitl, speedup 5,
home 47.397742, 8.545594, 488 m): ``run_script`` on ``ardupilot_sitl(1, speedup=5)``, which is
what this module's SITL half runs (the boot timeline was the same at speedup 1). The emulator
half always runs and compares the emulator with that reference; the SITL half (behind
``require_ardupilot()``) measures SITL again and compares it with the emulator live.

Differences that remain, with the reason they are not fixed here:

- Mission upload: SITL asks for items with MISSION_REQUEST, the emulator with
  MISSION_REQUEST_INT (both answered with MISSION_ITEM_INT here), and a RETURN_TO_LAUNCH item
  sent in frame 6 comes back in frame 0 from SITL, frame 3 from the emulator. The mission
  protocol and its storage rules belong to the mission-upload work, not to this module.
- SITL sends extra messages the emulator does not model (AHRS2, SIMSTATE, ESC_TELEMETRY_1_TO_4,
  GPS_GLOBAL_ORIGIN, PARAM_VALUE for parameters it sets itself during boot) and boot chatter
  ("EKF3 IMU0 initialised", "GPS 1: detected u-blox", "Arm: Gyros inconsistent" while the
  simulated IMUs warm up). No ground-station decision depends on them.
- SITL's periodic pre-arm check turns MAV_SYS_STATUS_PREARM_CHECK healthy about 4 s after home
  is set when the copter waits in STABILIZE (it stays unhealthy in GUIDED until the EKF uses
  GPS); the emulator keeps it unhealthy until arming is allowed, in every mode, and refuses to
  arm in STABILIZE before that too.
- The estimate noise is statistical: the emulator reproduces its size (bands in ``RULES``),
  not SITL's sample path, and the velocity noise right after the EKF starts using GPS (about
  1 cm/s on SITL for a few seconds) is as large as later (about 2.4 cm/s).
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from sim_vehicle_stub import Emulator, SimClock, VehicleSetup
from tests.support.ardupilot_script import Observation, run_script
from tests.support.conformance_rules import (
    Check,
    absolute,
    at_least,
    band,
    equal,
    factor,
    rel,
    request_kinds,
)
from tests.support.conformance_rules import differences as rule_differences
from tests.support.emulator_client import observe_unthinned
from tests.support.netutil import free_tcp_port
from tests.support.sitl import DEFAULT_HOME, ardupilot_sitl, require_ardupilot

SPEEDUP = 5.0

SITL_REFERENCE: dict[str, Any] = {
    "hb_type": 2, "hb_autopilot": 3, "hb_custom_mode": 0, "hb_system_status": 1,
    "ack_interval_gpi": 0, "gpi_first_t": 2.451, "gpi_first_zero": True, "unasked_types": [],
    "gpi_rate_hz": 10.0324, "hb_rate_hz": 0.9709, "ack_interval_local": 0,
    "ack_interval_ext_sys_state": 0, "ack_interval_home": 0, "ack_interval_sys_status": 0,
    "attitude_rate_hz": 3.9987, "local_rate_hz": 0.0, "gpi_rate2_hz": 9.9967,
    "mav1_extra1": 4.0, "mav_sysid": 1.0, "guid_timeout": 3.0, "old_sysid_name_answered": False,
    "wpnav_speed": 1000.0, "param_set_echo": 800.0, "param_set_readback": 800.0,
    "mode_results": [0], "mode_ok_t": 12.942, "arm_results": [0, 4], "arm_ok_t": 43.141,
    "arm_refusals": 15, "home_first_t": 19.942, "home_before_fix": False, "home_alt_m": 488.1,
    "home_near_setup": True, "ground_rel_alt_m": -0.011, "ground_alt_amsl_m": 488.0929,
    "ground_local_z_m": 0.0116, "ground_local_hspeed": 0.0091, "ground_landed_state": [1],
    "sys_status_prearm_bits": [True, True, True], "sys_status_prearm_healthy_at_start": False,
    "ack_takeoff": 0, "takeoff_liftoff_s": 4.3, "takeoff_reached_s": 7.501,
    "takeoff_landed_states": [1, 3],
    "hover": {"n": 60.0, "hspeed_mean": 0.022, "hspeed_min": 0.0096, "hspeed_max": 0.0389,
              "vz_abs_mean": 0.0069, "xy_range": 0.0219, "z_range": 0.0217},
    "hover_rel_alt_m": 4.9936, "hover_gpi_hspeed_cms": 1.4581, "track_vy_mean": 2.0462,
    "guid_keep_s": 3.4, "guid_stop_s": 4.3, "mode_after_timeout": 4, "ack_land": 0,
    "land_touch_s": 9.9, "land_disarm_s": 13.201, "land_disarm_after_touch_s": 3.301,
    "mode_after_land": 9, "landed_rel_alt_m": 0.0025, "landed_local_hspeed": 0.0206,
    "landed_states": [1], "mission_request_types": ["MISSION_REQUEST"], "mission_requests": 5,
    "mission_ack": 0, "mission_count": 5,
    "mission_download": [[22, 3, 0.0, 0.0, 10.0], [16, 3, 0.0002, 0.0, 10.0],
                         [16, 3, 0.0002, 0.0003, 12.0], [20, 0, 0.0, 0.0, 0.0]],
    "mission_item0_frame": 0, "mission_item0_is_home": True, "gpi_zero_all_fields": True,
    "gpi_zero_until_t": 9.941, "gpi_fix_t": 10.041, "local_first_t": 41.441,
    "texts": {"arm_waiting_for_home": True, "arm_need_position": True,
              "prearm_need_position": True, "arming_motors": True, "disarming_motors": True,
              "home_text_before_position_text": True},
}  # fmt: skip


def _mission_items(a: Any, b: Any) -> bool:
    """Every item equal except the stored frame of RETURN_TO_LAUNCH (see the docstring)."""
    if a is None or b is None or len(a) != len(b):
        return False
    return all(
        list(x) == list(y) if x[0] != 20 else (x[0], x[2:]) == (y[0], y[2:])
        for x, y in zip(a, b, strict=True)
    )


RULES: dict[str, Check] = {
    # boot: what arrives before and after the GCS asks
    "hb_type": equal, "hb_autopilot": equal, "hb_custom_mode": equal,
    "hb_system_status": equal, "ack_interval_gpi": equal, "gpi_first_zero": equal,
    "gpi_first_t": factor(1.3), "unasked_types": equal, "hb_rate_hz": rel(0.1),
    "gpi_rate_hz": rel(0.1), "ack_interval_local": equal, "ack_interval_ext_sys_state": equal,
    "ack_interval_home": equal, "ack_interval_sys_status": equal,
    "attitude_rate_hz": rel(0.1), "gpi_rate2_hz": rel(0.1), "local_rate_hz": equal,
    "mav1_extra1": equal,
    # parameters
    "mav_sysid": equal, "guid_timeout": equal, "old_sysid_name_answered": equal,
    "wpnav_speed": equal, "param_set_echo": equal, "param_set_readback": equal,
    # EKF boot: mode, refusals, position, home, pre-arm bit
    "mode_results": equal, "arm_results": equal, "arm_ok_t": factor(1.25),
    "arm_refusals": at_least(5), "home_first_t": factor(1.3), "home_before_fix": equal,
    "home_near_setup": equal, "home_alt_m": absolute(0.05), "gpi_zero_all_fields": equal,
    "gpi_fix_t": factor(1.3), "local_first_t": factor(1.25),
    "sys_status_prearm_bits": equal, "sys_status_prearm_healthy_at_start": equal,
    # resting on the ground: the offset a GCS sees
    "ground_rel_alt_m": absolute(0.03), "ground_alt_amsl_m": absolute(0.05),
    "ground_local_z_m": absolute(0.03), "ground_local_hspeed": band(0.003, 0.05),
    "ground_landed_state": equal,
    # takeoff and hover
    "ack_takeoff": equal, "takeoff_liftoff_s": factor(1.4), "takeoff_reached_s": factor(1.3),
    "takeoff_landed_states": equal, "hover.hspeed_mean": band(0.012, 0.05),
    "hover.hspeed_min": band(0.005, 0.03), "hover.xy_range": band(0.005, 0.08),
    "hover.z_range": band(0.005, 0.08), "hover_rel_alt_m": absolute(0.1),
    "hover_gpi_hspeed_cms": band(0.3, 4.0),
    # GUIDED velocity and GUID_TIMEOUT
    "track_vy_mean": absolute(0.1), "guid_keep_s": factor(1.3), "guid_stop_s": factor(1.3),
    "mode_after_timeout": equal,
    # LAND and auto-disarm
    "ack_land": equal, "land_touch_s": factor(1.3), "land_disarm_s": factor(1.3),
    "land_disarm_after_touch_s": factor(1.5), "mode_after_land": equal,
    "landed_rel_alt_m": absolute(0.03), "landed_local_hspeed": band(0.003, 0.05),
    "landed_states": equal,
    # mission upload and download
    "mission_request_types": request_kinds, "mission_requests": equal, "mission_ack": equal,
    "mission_count": equal, "mission_download": _mission_items, "mission_item0_frame": equal,
    "mission_item0_is_home": equal,
    # what the operator reads
    "texts.arm_waiting_for_home": equal, "texts.arm_need_position": equal,
    "texts.prearm_need_position": equal, "texts.arming_motors": equal,
    "texts.disarming_motors": equal, "texts.home_text_before_position_text": equal,
}  # fmt: skip


def text_facts(obs: Observation) -> dict[str, bool]:
    """The STATUSTEXTs a GCS shows an operator during boot, arming and landing."""
    texts = [t for _, t in obs.texts]
    home = [i for i, t in enumerate(texts) if t == "Arm: AHRS: waiting for home"]
    pos = [i for i, t in enumerate(texts) if t == "Arm: Need Position Estimate"]
    return {
        "arm_waiting_for_home": bool(home),
        "arm_need_position": bool(pos),
        "prearm_need_position": "PreArm: Need Position Estimate" in texts,
        "arming_motors": "Arming motors" in texts,
        "disarming_motors": "Disarming motors" in texts,
        "home_text_before_position_text": bool(home) and bool(pos) and max(home) < min(pos),
    }


def _value(values: dict[str, Any], key: str) -> Any:
    head, _, tail = key.partition(".")
    v = values.get(head)
    if tail:
        return None if v is None else v.get(tail)
    return v


def differences(emulated: dict[str, Any], real: dict[str, Any]) -> list[str]:
    """Every rule the two observations break, as readable lines."""
    return rule_differences(RULES, emulated, real, _value, "ArduCopter")


def _observed(obs: Observation) -> dict[str, Any]:
    values = dict(obs.values)
    values["texts"] = text_facts(obs)
    return json.loads(json.dumps(values))  # tuples become lists, as in SITL_REFERENCE


@pytest.fixture(scope="module")
def emulator_observation() -> dict[str, Any]:
    """The script against the emulator's ArduPilot flavour (default boot time and noise)."""
    obs = observe_unthinned(
        lambda: Emulator(
            [VehicleSetup(1, *DEFAULT_HOME)],
            flavour="ardupilot",
            base_port=free_tcp_port(),
            clock=SimClock(SPEEDUP),
        ),
        lambda emu: run_script(f"tcp:127.0.0.1:{emu.base_port}", 1, SPEEDUP, DEFAULT_HOME),
    )
    return _observed(obs)


@pytest.mark.timeout(120)
def test_emulator_matches_arducopter_sitl_reference(emulator_observation: dict[str, Any]) -> None:
    assert differences(emulator_observation, SITL_REFERENCE) == []


@pytest.mark.timeout(120)
def test_reference_rules_catch_a_plain_emulator(emulator_observation: dict[str, Any]) -> None:
    """The rules are not vacuous: an exact, noise-free estimate or a wrong ACK fails them."""
    broken = dict(emulator_observation)
    broken["hover"] = dict(broken["hover"], hspeed_mean=0.0, hspeed_min=0.0)
    broken["ground_alt_amsl_m"] = DEFAULT_HOME[2]
    broken["mode_results"] = [4]
    found = differences(broken, SITL_REFERENCE)
    assert [line.split(":")[0] for line in found] == [
        "mode_results",
        "ground_alt_amsl_m",
        "hover.hspeed_mean",
        "hover.hspeed_min",
    ]


@pytest.mark.timeout(180)
def test_emulator_matches_live_arducopter_sitl(emulator_observation: dict[str, Any]) -> None:
    require_ardupilot()
    with ardupilot_sitl(1, homes=[DEFAULT_HOME], speedup=SPEEDUP) as sitl:
        real = _observed(run_script(sitl.connect[0], sitl.sysids[0], SPEEDUP, DEFAULT_HOME))
    assert differences(emulator_observation, real) == []

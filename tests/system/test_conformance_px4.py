"""Conformance: the emulator's PX4 flavour against real PX4 1.15 SITL (SIH physics).

One script of MAVLink exchanges (tests/support/px4_script.py: pymavlink over the real UDP socket, a
GCS HEARTBEAT each second) runs against the emulator and, where it is installed, against PX4 SITL;
both record what a ground station observes, timed in the vehicle's own clock, and the two are
compared with ``RULES``. The script covers HEARTBEAT and the boot mode, the stream intervals a GCS
sets (and a stream stopped), the parameters a swarm GCS reads (integers bytewise), the pre-arm bit,
the local frame's origin against home (HOME_POSITION x/y/z) and the resting relative altitude, the
OFFBOARD entry rules (asked without a stream, then with one), arming, a climb and 2 m/s velocity
tracking, the offboard-loss failsafe after COM_OF_LOSS_T, LAND and the disarm after it, the mission
protocol (upload, read back) and PX4's STATUSTEXTs. A second half has MAVSDK fly a mission in
AUTO.MISSION on a fresh vehicle (SIH refuses to arm again soon after a landing: "Preflight Fail:
height estimate not stable").

The emulator flies the ``px4-sih`` vehicle profile (swarm_base.vehicle_models), fitted to SIH.
``PX4_REFERENCE`` is PX4 SITL as observed by ``run_script`` on ``px4_sitl(1)`` (instance 6,
home 47.397742, 8.545594, 488 m) on 2026-12-20. Five runs that day differed where the rules
give bands: the EKF origin lay 0.4-1.6 m from home (HOME_POSITION z from -0.41 to +1.6 m), a
resting vehicle read relative_alt -0.08 to -0.16 m, LAND touched down in 3.5-5.5 s and
disarmed 11-20 s after the command. A later CI run saw relative_alt +0.04 m, local z 0.045 m
below home and a 2.5 s touchdown, so those rules take either sign and a factor 3.5.
On 2026-12-24 the shared airframe went back to stock (EKF2's own tilt alignment): two runs
then sent the first GLOBAL_POSITION_INT 34.6-35.0 s and the pre-arm bit 37.3-37.8 s into the
boot (``gpi_first_s``, ``prearm_s``; HOME_POSITION and LOCAL_POSITION_NED come within 3 s),
and one of them showed OFFBOARD in its HEARTBEAT right after a refused-for-now request (the
other, like every earlier run, stayed in AUTO.LOITER until the stream started), so
``mode_after_refusal`` takes either.

Differences that remain, with the reason they are not fixed here:

- Climb from the ground: SITL takes 8.6 s to 5 m at a commanded 1 m/s, the emulator 5.5 s,
  and SITL's EXTENDED_SYS_STATE still says ON_GROUND early in the climb: PX4 ramps a takeoff
  from the ground over MPC_TKO_RAMP_T (3 s) and its land detector needs time to call it in
  the air. The emulator has no takeoff ramp. A swarm flight climbs before it starts, so only
  bring-up time differs.
- After the offboard-loss failsafe (POSCTL without RC) SITL still moves at 0.3-0.5 m/s 4 s
  later, the emulator at < 0.1: SIH's position-mode braking is softer than the emulator's
  position hold.
- LAND: SITL touches down from 5 m in 2.5-5.5 s (faster than MPC_LAND_SPEED 0.7 m/s would
  give) and disarms 11-14 s after touchdown (its land detector on SIH); the emulator descends
  at MPC_LAND_SPEED (8 s) and disarms COM_DISARM_LAND (2 s) after touchdown. Both say
  "Landing detected" and "Disarmed by landing".
- Mission upload: SITL asks for the first item with MISSION_REQUEST and the rest with
  MISSION_REQUEST_INT; the emulator asks with MISSION_REQUEST_INT throughout (both answered
  with MISSION_ITEM_INT, read back equal).
- Texts: PX4 ends its texts with a tab (its events interface) and sends boot chatter
  ("[logger] ...", "Preflight Fail: vertical velocity unstable" while SIH's EKF settles);
  the emulator sends the texts without the tab and no chatter.
- Streams before any request: PX4's API link sends dozens of message types (ODOMETRY,
  HIGHRES_IMU, ...); the emulator the dozen a GCS reads. Not compared: a GCS asks for what it
  needs (and ``gcs fly`` stops the rest).
- SYS_STATUS battery and sensor words: see tests/system/test_conformance_px4_sys_status.py.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from sim_vehicle_stub import Emulator, SimClock, VehicleSetup
from swarm_base.vehicle_models import vehicle_model
from tests.support.conformance_rules import (
    Check,
    absolute,
    band,
    equal,
    factor,
    magnitude,
    one_of,
    rel,
    request_kinds,
)
from tests.support.conformance_rules import differences as rule_differences
from tests.support.emulator_client import HOME, observe_unthinned
from tests.support.netutil import free_udp_port
from tests.support.px4_script import Observation, run_mavsdk_mission, run_script
from tests.support.sitl import px4_sitl, require_px4

SPEEDUP = 4.0  # the emulator's; PX4 SITL runs in real time
SCRIPT_INSTANCE, MAVSDK_INSTANCE = 8, 9  # clear of the flight tests' PX4 instances

PX4_REFERENCE: dict[str, Any] = {
    "hb_type": 2, "hb_autopilot": 12, "hb_custom_flag": True, "hb_first_mode": "4.3",
    "hb_rate_hz": 1.0, "gpi_first_s": 34.8, "prearm_s": 37.5, "ack_interval_gpi": 0,
    "ack_interval_local": 0, "ack_stop_attitude": 0,
    "gpi_rate_hz": 20.0, "local_rate_hz": 20.0, "attitude_rate_hz": 0.0,
    "param_COM_OF_LOSS_T": [1.0, 9], "param_COM_OBL_RC_ACT": [0.0, 6],
    "param_NAV_DLL_ACT": [0.0, 6], "param_COM_DISARM_LAND": [2.0, 9],
    "param_MPC_LAND_SPEED": [0.7, 9], "param_MPC_LAND_ALT2": [5.0, 9],
    "param_MPC_Z_VEL_MAX_UP": [3.0, 9], "prearm_healthy": True, "ground_landed_state": [1],
    "boot_mode": "4.3", "ground_rel_alt_m": -0.1563, "ground_local_z_m": 1.754,
    "ground_local_from_home_m": 0.154,
    "home_seen": True, "home_local_m": [-0.36, -0.19, 1.6], "offboard_without_stream": 0,
    "mode_after_refusal": "4.3", "offboard_refusal_text": False, "mode_once_streaming": "6.0",
    "offboard_with_stream": 0, "mode_in_offboard": "6.0", "ack_arm": 0,
    "armed_after_arm": True, "climb_s": 8.592, "air_landed_states": [1, 2],
    "track_vy_1s": 1.219, "track_vy_3s": 1.51, "track_vy_end": 1.677,
    "loss_mode_change_s": 1.57, "mode_after_loss": "3.0", "loss_failsafe_text": True,
    "loss_hspeed_after_4s": 0.43, "armed_after_loss": True, "ack_land": 0,
    "mode_landing": "4.6", "land_touch_s": 4.4, "land_disarm_s": 16.0,
    "disarmed_by_landing_text": True, "landed_states": [1],
    "mission_request_types": ["MISSION_REQUEST", "MISSION_REQUEST_INT"], "mission_ack": 0,
    "mission_count": 4, "mission_read_back_equal": True,
    "texts": {"armed_by_external_command": True, "takeoff_detected": True,
              "failsafe_activated": True, "landing_at_current_position": True,
              "landing_detected": True, "disarmed_by_landing": True,
              "offboard_not_available": False},
    "mavsdk": {"downloaded_equal": True, "mission_finished": True,
               "progress_reached_all": True},
}  # fmt: skip

RULES: dict[str, Check] = {
    # identity, boot mode, the streams a GCS sets
    "hb_type": equal, "hb_autopilot": equal, "hb_custom_flag": equal,
    "hb_first_mode": equal, "hb_rate_hz": rel(0.05),
    # the boot timeline (stock airframe: EKF2's tilt alignment takes ~34 s)
    "gpi_first_s": factor(1.3), "prearm_s": factor(1.3), "ack_interval_gpi": equal,
    "ack_interval_local": equal, "ack_stop_attitude": equal, "gpi_rate_hz": rel(0.1),
    "local_rate_hz": rel(0.1), "attitude_rate_hz": equal,
    # parameters (values and types; PX4's integers are bytewise)
    "param_COM_OF_LOSS_T": equal, "param_COM_OBL_RC_ACT": equal, "param_NAV_DLL_ACT": equal,
    "param_COM_DISARM_LAND": equal, "param_MPC_LAND_SPEED": equal,
    "param_MPC_LAND_ALT2": equal, "param_MPC_Z_VEL_MAX_UP": equal,
    # ready on the ground: pre-arm bit, mode, the altitude and local frame a GCS sees
    "prearm_healthy": equal, "ground_landed_state": equal, "boot_mode": equal,
    # (live SITL read -0.16 to +0.04 m for both over the runs so far: never exactly zero)
    "ground_rel_alt_m": magnitude(0.01, 0.25), "home_seen": equal,
    # (live SITL: local z on the ground 0.007 to 0.16 m from home's; near zero is PX4 too)
    "home_local_m.off": band(0.2, 3.0), "ground_local_from_home_m": magnitude(0.0, 0.25),
    # OFFBOARD entry and arming
    "offboard_without_stream": equal, "mode_after_refusal": one_of("4.3", "6.0"),
    "offboard_refusal_text": equal, "mode_once_streaming": equal,
    "offboard_with_stream": equal, "mode_in_offboard": equal, "ack_arm": equal,
    "armed_after_arm": equal,
    # climb (see the docstring) and velocity tracking
    "climb_s": factor(1.7), "track_vy_1s": absolute(0.15), "track_vy_3s": absolute(0.15),
    "track_vy_end": absolute(0.15),
    # offboard loss: COM_OF_LOSS_T, then COM_OBL_RC_ACT 0 = position mode; seen at the next
    # 1 Hz HEARTBEAT, so within a second of it
    "loss_mode_change_s": band(1.0, 2.2), "mode_after_loss": equal,
    "loss_failsafe_text": equal, "armed_after_loss": equal,
    "loss_hspeed_after_4s": band(0.0, 0.6),
    # LAND and the disarm after it (timings: see the docstring)
    "ack_land": equal, "mode_landing": equal, "land_touch_s": factor(3.5),
    "land_disarm_s": factor(1.8), "disarmed_by_landing_text": equal, "landed_states": equal,
    # mission protocol
    "mission_request_types": request_kinds, "mission_ack": equal, "mission_count": equal,
    "mission_read_back_equal": equal,
    # what the operator reads
    "texts.armed_by_external_command": equal, "texts.takeoff_detected": equal,
    "texts.failsafe_activated": equal, "texts.landing_at_current_position": equal,
    "texts.landing_detected": equal, "texts.disarmed_by_landing": equal,
    "texts.offboard_not_available": equal,
    # AUTO.MISSION flown by MAVSDK
    "mavsdk.downloaded_equal": equal, "mavsdk.mission_finished": equal,
    "mavsdk.progress_reached_all": equal,
}  # fmt: skip


def text_facts(obs: Observation) -> dict[str, bool]:
    """The STATUSTEXTs a GCS shows an operator, PX4's trailing tab stripped."""
    texts = {t.strip() for _, t in obs.texts}
    return {
        "armed_by_external_command": "Armed by external command" in texts,
        "takeoff_detected": "Takeoff detected" in texts,
        "failsafe_activated": any(t.startswith("Failsafe activated") for t in texts),
        "landing_at_current_position": "Landing at current position" in texts,
        "landing_detected": "Landing detected" in texts,
        "disarmed_by_landing": "Disarmed by landing" in texts,
        "offboard_not_available": any("Offboard is currently not available" in t for t in texts),
    }


def _value(values: dict[str, Any], key: str) -> Any:
    head, _, tail = key.partition(".")
    v = values.get(head)
    if not tail or v is None:
        return v
    if head == "home_local_m":  # how far the local frame's origin is from home
        return (v[0] ** 2 + v[1] ** 2 + v[2] ** 2) ** 0.5
    return v.get(tail)


def differences(emulated: dict[str, Any], real: dict[str, Any]) -> list[str]:
    """Every rule the two observations break, as readable lines."""
    return rule_differences(RULES, emulated, real, _value, "PX4")


def _observed(obs: Observation, mavsdk: dict[str, Any]) -> dict[str, Any]:
    values = dict(obs.values)
    values["texts"] = text_facts(obs)
    # LOCAL_POSITION_NED's z at rest, counted from home (HOME_POSITION z): the estimate's
    # height below home, whatever the EKF origin
    z, home = values.get("ground_local_z_m"), values.get("home_local_m")
    values["ground_local_from_home_m"] = None if z is None or home is None else z - home[2]
    values["mavsdk"] = mavsdk
    return json.loads(json.dumps(values))  # tuples become lists, as in PX4_REFERENCE


def _emulator(port: int) -> Emulator:
    return Emulator(
        [VehicleSetup(1, *HOME)],
        flavour="px4",
        base_port=port,
        clock=SimClock(SPEEDUP),
        model=vehicle_model("px4-sih"),
    )


@pytest.fixture(scope="module")
def emulator_observation() -> dict[str, Any]:
    """The script against the emulator's PX4 (default boot and estimate), then MAVSDK's
    mission on a fresh one."""
    obs = observe_unthinned(
        lambda: _emulator(free_udp_port()),
        lambda emu: run_script(f"udpin:127.0.0.1:{emu.base_port}", 1, SPEEDUP),
    )
    port = free_udp_port()
    with _emulator(port).run_in_thread():
        mavsdk = run_mavsdk_mission(f"udpin://127.0.0.1:{port}", 1, HOME[:2], 60.0)
    return _observed(obs, mavsdk)


@pytest.mark.timeout(240)
def test_emulator_matches_px4_sitl_reference(emulator_observation: dict[str, Any]) -> None:
    assert differences(emulator_observation, PX4_REFERENCE) == []


@pytest.mark.timeout(240)
def test_reference_rules_catch_a_plain_emulator(emulator_observation: dict[str, Any]) -> None:
    """The rules are not vacuous: the old emulator's OFFBOARD refusal, a local frame at home
    and an exact altitude, or the point-mass velocity tracking, each fail them."""
    broken = dict(emulator_observation)
    broken["offboard_without_stream"] = 1
    broken["home_local_m"] = [0.0, 0.0, 0.0]
    broken["ground_rel_alt_m"] = 0.0
    broken["track_vy_3s"] = 2.0
    found = differences(broken, PX4_REFERENCE)
    assert [line.split(":")[0] for line in found] == [
        "ground_rel_alt_m",
        "home_local_m.off",
        "offboard_without_stream",
        "track_vy_3s",
    ]


@pytest.mark.timeout(400)
def test_emulator_matches_live_px4_sitl(emulator_observation: dict[str, Any]) -> None:
    require_px4()
    with px4_sitl(1, first_instance=SCRIPT_INSTANCE, homes=[HOME]) as sitl:
        obs = run_script(sitl.connect[0], sitl.sysids[0])
    with px4_sitl(1, first_instance=MAVSDK_INSTANCE, homes=[HOME]) as sitl:
        url = sitl.connect[0].replace("udpin:", "udpin://")
        mavsdk = run_mavsdk_mission(url, sitl.sysids[0], HOME[:2], 120.0)
    real = _observed(obs, mavsdk)
    print(json.dumps(real))
    assert differences(emulator_observation, real) == []

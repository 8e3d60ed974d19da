"""The GCS protocol machines against the emulator's autopilot in memory (tests/support/pairing.py):
lossy links and refusals, deterministic and socket-free. The same features keep one
real-socket test each in tests/system (test_upload_cli, test_link_emulator, test_swarm)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.command import CommandRequest, CommandStatus, CommandTransaction
from gcs.link.protocol.mission import MissionDownload, MissionUpload
from gcs.link.protocol.modes import Flavour
from gcs.link.protocol.params import ParamRead
from gcs.link.protocol.storage import compare_stored
from gcs.link.session.autopilots import profile
from gcs.link.session.mission_upload import items_for_vehicle
from gcs.scenario.mission_files import load_mission
from tests.support.pairing import GCS_SYSID, SYSID, MachinePair

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "missions" / "examples" / "survey-square.plan"
FLAVOURS = {"px4": Flavour.PX4, "ardupilot": Flavour.ARDUPILOT}


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_mission_round_trip_through_30_percent_loss_both_ways(flavour: str, seed: int) -> None:
    pair = MachinePair(flavour, loss_up=0.3, loss_down=0.3, seed=seed)
    rules = profile(FLAVOURS[flavour]).storage
    items = items_for_vehicle(load_mission(PLAN), FLAVOURS[flavour])
    up = pair.run(MissionUpload([rules.prepare(it) for it in items], SYSID, own_system=GCS_SYSID))
    assert up.ok, up.error
    down = pair.run(MissionDownload(SYSID, own_system=GCS_SYSID))
    assert down.ok, down.error
    assert compare_stored(items, down.items, rules) == []
    assert pair.lost_up > 0 and pair.lost_down > 0  # the loss really happened


def test_upload_over_a_dead_link_gives_up_with_a_reason() -> None:
    pair = MachinePair("px4", loss_up=1.0, seed=4)
    items = items_for_vehicle(load_mission(PLAN), Flavour.PX4)
    up = pair.run(MissionUpload(items, SYSID, own_system=GCS_SYSID, timeout_s=0.5, retries=3))
    assert up.done and not up.ok and up.error
    assert pair.now < 10.0  # bounded: a few timeouts, not the test's limit


@pytest.mark.parametrize("seed", [5, 6])
def test_failsafe_parameters_read_through_loss_match_the_vehicle(seed: int) -> None:
    pair = MachinePair("px4", loss_up=0.3, loss_down=0.3, seed=seed)
    names = ["COM_OBL_RC_ACT", "NAV_DLL_ACT", "MPC_ACC_HOR"]
    read = pair.run(ParamRead(names, SYSID, bytewise=profile(Flavour.PX4).bytewise_params))
    assert read.done and not read.missing
    for name in names:
        assert read.values[name] == pytest.approx(float(pair.vehicle.params[name]))


def test_arming_refused_while_booting_then_accepted_after_boot() -> None:
    pair = MachinePair("px4", boot_time_s=8.0)
    arm = CommandRequest.make(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target_system=SYSID, target_component=1
    )
    early = pair.run(CommandTransaction(arm, own_system=GCS_SYSID))
    assert early.outcome is not None and early.outcome.status is CommandStatus.REFUSED
    assert early.outcome.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert not pair.vehicle.armed
    pair.now = 9.0
    pair.vehicle.tick(pair.now)
    late = pair.run(CommandTransaction(arm, own_system=GCS_SYSID))
    assert late.outcome is not None and late.outcome.status is CommandStatus.ACCEPTED
    assert pair.vehicle.armed


def test_a_lost_ack_is_retried_and_the_command_still_completes() -> None:
    pair = MachinePair("ardupilot", loss_down=0.5, seed=7)
    guided = CommandRequest.make(
        mavlink.MAV_CMD_DO_SET_MODE,
        *profile(Flavour.ARDUPILOT).mode_step("CONTROL")[0].params,
        target_system=SYSID,
        target_component=1,
    )
    tx = pair.run(CommandTransaction(guided, own_system=GCS_SYSID, retries=8))
    assert tx.outcome is not None and tx.outcome.status is CommandStatus.ACCEPTED
    assert pair.vehicle.mode_name() == "GUIDED"

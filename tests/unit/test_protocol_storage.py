"""The per-autopilot storage rules, sans-IO: ArduPilot's rules turn what was sent into what
ArduCopter 4.7 SITL reported (the pairs in tests/support/mission_client.py were measured there), and
still report anything the vehicle does store differently."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from gcs.link.protocol.mission import compare_missions
from gcs.link.protocol.modes import Flavour
from gcs.link.protocol.storage import ARDUPILOT_RULES, PX4_RULES, compare_stored
from gcs.link.session.autopilots import profile
from tests.support import mission_client as mc

CASES = [(0, mc.ODD_MISSION), (1, mc.ODD_FENCE), (2, mc.ODD_RALLY)]


def _reported(pairs: list, mtype: int) -> list:
    """The read-back SITL gave, as items (home row: whatever, it is not compared)."""
    rows = [row if want is None else want for row, want in pairs]
    out = mc.items(rows, mtype)
    ac = 1 if mtype == 0 else 0
    return [replace(it, autocontinue=ac) for it in out]


@pytest.mark.parametrize(("mtype", "pairs"), CASES, ids=["mission", "fence", "rally"])
def test_ardupilot_rules_predict_what_sitl_reported(mtype: int, pairs: list) -> None:
    sent = mc.items([row for row, _ in pairs], mtype)
    assert compare_stored(sent, _reported(pairs, mtype), ARDUPILOT_RULES) == []
    # the same read-back is not what PX4's "kept as sent" rules expect
    assert compare_stored(sent, _reported(pairs, mtype), PX4_RULES) != []


def test_a_stored_field_that_differs_is_still_reported() -> None:
    sent = mc.items([row for row, _ in mc.ODD_MISSION])
    back = _reported(mc.ODD_MISSION, 0)
    back[2] = replace(back[2], y=back[2].y + 1)  # a coordinate ArduPilot keeps
    back[4] = replace(back[4], param2=3.5)  # DO_CHANGE_SPEED speed, kept as float
    back[5] = replace(back[5], param1=6.0)  # LOITER_TIME hold: 5.5 is stored as 5
    back[1] = replace(back[1], z=10.46)  # 10.456 m is stored as 10.45
    diffs = compare_stored(sent, back, ARDUPILOT_RULES)
    assert [d.split(":")[0] for d in diffs] == [
        "item 1 z", "item 2 y", "item 4 param2", "item 5 param1",
    ]  # fmt: skip
    assert "uploaded 5.5 (stored as 5.0), read back 6.0" in diffs[3]


def test_prepare_replaces_nan_only_where_ardupilot_refuses_it() -> None:
    sent = mc.items([mc.ODD_MISSION[0][0], *(row for row, _ in mc.NAN_REFUSED)])
    prepared = [ARDUPILOT_RULES.prepare(it) for it in sent]
    for it in prepared:
        assert not any(math.isnan(v) for v in (it.param1, it.param2, it.param3, it.param4))
    takeoff = mc.items([mc.ODD_MISSION[1][0]])[0]  # NaN param4 is fine on NAV_TAKEOFF
    assert math.isnan(ARDUPILOT_RULES.prepare(takeoff).param4)
    assert PX4_RULES.prepare(sent[1]) is sent[1]  # PX4 takes NaN as "unset"


def test_home_and_flavour_lookup() -> None:
    assert profile(Flavour.ARDUPILOT).storage is ARDUPILOT_RULES and ARDUPILOT_RULES.home_in_seq0
    assert profile(Flavour.PX4).storage is PX4_RULES and not PX4_RULES.home_in_seq0
    sent = mc.items([row for row, _ in mc.ODD_MISSION[:2]])
    moved_home = [replace(sent[0], x=0, y=0), sent[1]]
    assert compare_missions(sent, moved_home, rules=PX4_RULES) != []
    assert compare_missions(sent, moved_home, skip_home=True) == []

"""Failsafe parameters a dead ground station left set are put back by the next flight.

Bring-up sets every vehicle's ground-station-loss failsafe to land and the end restores the
old values; a ground station killed in between cannot. The ledger on disk remembers the values
from before, and the next flight of the same vehicles restores those, not the flight values.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
from gcs.results.run_directory import RunDirectory
from gcs.scenario.loading import load_scenario
from gcs.swarm.failsafe_ledger import FailsafeLedger

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
INT32 = mavlink.MAV_PARAM_TYPE_INT32
# what vehicle 2 had before a flight that died: offboard loss -> Return, link loss -> Hold
BEFORE = {"COM_OBL_RC_ACT": (3.0, INT32), "NAV_DLL_ACT": (1.0, INT32)}
FLIGHT_VALUES = {"COM_OBL_RC_ACT": 5.0, "NAV_DLL_ACT": 3.0}


@pytest.mark.timeout(120)
def test_the_next_flight_restores_what_a_dead_one_left_set(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SWARM_GCS_STATE_DIR", str(tmp_path / "state"))
    ledger = FailsafeLedger()
    ledger.record("px4", 2, dict(BEFORE), FLIGHT_VALUES)  # as the dead flight wrote it
    params: dict[int, object] = {}

    def left_set_by_the_dead_flight(emulator, flight) -> None:  # type: ignore[no-untyped-def]
        for sysid in range(1, 6):
            params[sysid] = emulator.autopilot(sysid).params
        for name, value in FLIGHT_VALUES.items():
            params[2].set(name, value)  # type: ignore[attr-defined]

    options = DemoOptions(speedup=10.0, boot_time_s=1.0)
    result = run_on_virtual_time(
        fly_demo_method(
            load_scenario(PAPER),
            "priority",
            RunDirectory(tmp_path / "run"),
            options,
            on_emulator=left_set_by_the_dead_flight,
        )
    )
    assert result.error is None, result.error
    said = [m for m in result.messages if "left by an earlier flight" in m]
    assert len(said) == 1 and said[0].startswith("vehicle 2:"), result.messages
    for name, (value, _) in BEFORE.items():
        assert params[2][name] == value, (name, params[2][name])  # type: ignore[index]
    for sysid in (1, 3, 4, 5):  # the others: their own (stock) values back, never the flight's
        assert params[sysid]["COM_OBL_RC_ACT"] == 0.0  # type: ignore[index]
        assert params[sysid]["NAV_DLL_ACT"] == 0.0  # type: ignore[index]
    assert ledger.left_over("px4", 2, FLIGHT_VALUES) == {}  # nothing is pending any more
    assert not any(ledger.left_over("px4", s, {k: 0.0 for k in BEFORE}) for s in range(1, 6))


def test_a_value_changed_since_is_not_touched(tmp_path: Path) -> None:
    ledger = FailsafeLedger(tmp_path / "ledger.json")
    ledger.record("px4", 7, dict(BEFORE), FLIGHT_VALUES)
    # someone set NAV_DLL_ACT to 2 since: only COM_OBL_RC_ACT is still the dead flight's
    assert ledger.left_over("px4", 7, {"COM_OBL_RC_ACT": 5.0, "NAV_DLL_ACT": 2.0}) == {
        "COM_OBL_RC_ACT": BEFORE["COM_OBL_RC_ACT"]
    }
    assert ledger.left_over("ardupilot", 7, {"COM_OBL_RC_ACT": 5.0}) == {}  # other autopilot
    ledger.restored("px4", 7, ["COM_OBL_RC_ACT", "NAV_DLL_ACT"])
    assert ledger.left_over("px4", 7, FLIGHT_VALUES) == {}
    (tmp_path / "ledger.json").write_text("{not json")  # a damaged file is started afresh
    assert ledger.left_over("px4", 7, FLIGHT_VALUES) == {}


def test_an_unusable_ledger_file_never_stops_anything(tmp_path: Path) -> None:
    blocked = tmp_path / "a-file"
    blocked.write_text("not a directory")
    ledger = FailsafeLedger(blocked / "ledger.json")  # its directory cannot be made
    ledger.record("px4", 1, dict(BEFORE), FLIGHT_VALUES)
    assert ledger.left_over("px4", 1, FLIGHT_VALUES) == {}
    ledger.restored("px4", 1, ["NAV_DLL_ACT"])
    assert ledger.trouble is not None and "a-file" in ledger.trouble


def test_a_swarm_bring_up_shares_file_writes_and_each_record_is_on_disk_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """300 vehicles reaching bring-up together: every one's record (and what an earlier
    flight left for vehicle 2) is in the file when its ``begin`` returns, in a handful of
    writes instead of one rewrite of the whole file per vehicle; the end restores all in one."""
    import asyncio
    import os

    path = tmp_path / "ledger.json"
    ledger = FailsafeLedger(path)
    ledger.record("px4", 2, dict(BEFORE), FLIGHT_VALUES)  # a dead flight's entry
    writes = []
    real_replace = os.replace
    monkeypatch.setattr(
        "gcs.swarm.failsafe_ledger.os.replace", lambda a, b: (writes.append(b), real_replace(a, b))
    )
    now = {"COM_OBL_RC_ACT": 5.0, "NAV_DLL_ACT": 3.0}  # vehicle 2 still has the flight values
    changed = {"COM_OBL_RC_ACT": (0.0, INT32), "NAV_DLL_ACT": (0.0, INT32)}

    async def bring_up(sysid: int) -> dict:
        await asyncio.sleep(sysid * 1e-4)  # reads complete spread over 30 ms
        left = await ledger.begin("px4", sysid, now, changed, FLIGHT_VALUES)
        # the record is on disk before this vehicle's parameters would be written
        assert FailsafeLedger(path).left_over("px4", sysid, now), sysid
        return left

    async def main() -> list[dict]:
        return await asyncio.gather(*(bring_up(s) for s in range(1, 301)))

    lefts = asyncio.run(main())
    assert lefts[1] == BEFORE and not any(lefts[:1] + lefts[2:])
    assert 1 <= len(writes) <= 5, len(writes)
    ledger.restored_many(("px4", s, list(FLIGHT_VALUES)) for s in range(1, 301))
    assert len(writes) <= 6
    assert not any(ledger.left_over("px4", s, now) for s in range(1, 301))

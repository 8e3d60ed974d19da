"""The ground station flying the emulator over loopback MAVLink: flavours, links, faults, scale.

Each test boots a fresh ``sim_vehicle_stub.Emulator`` on OS-chosen ports and flies it with
``SwarmFlight`` through the real link layer; results are judged from the recorded trajectories
(``gcs.results.metrics.summarize``) and from the emulator's ground truth.
"""

from __future__ import annotations

import asyncio
import shutil
from pathlib import Path

import numpy as np
import pytest

from gcs.cli.live_view import rows_of
from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.scenario.loading import load_scenario
from gcs.scenario.random_crossings import random_crossing
from gcs.swarm.frame import FlightFrame
from gcs.swarm.options import FlightOptions
from gcs.swarm.states import Phase
from sim_vehicle_stub.faults import FaultConfig
from tests.support.swarm_flights import PAPER, fly, fly_keeping_emulator, spec_of

TOLERANCE = 0.05


def assert_matches_sim(result, scenario, method) -> dict:  # type: ignore[no-untyped-def]
    flown = summarize(result.record)
    ref = summarize(simulate(scenario, method))
    assert flown["collisions"] == 0
    for v, r in zip(flown["vehicles"], ref["vehicles"], strict=True):
        assert v["arrived"], f"vehicle {v['sysid']} did not arrive"
        for key in ("travel_time_s", "travel_distance_m"):
            rel = abs(v[key] - r[key]) / r[key]
            assert rel <= TOLERANCE, f"vehicle {v['sysid']} {key}: {100 * rel:.1f} % from sim"
    return flown


@pytest.mark.timeout(120)
def test_ardupilot_guided_flight_matches_simulation(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    # boot_time > 0: arming is refused at first and the GCS must keep retrying
    result = fly(scenario, "priority", tmp_path, flavour="ardupilot", boot_time_s=15.0)
    assert result.record.extra["flavour"] == "ardupilot"
    assert_matches_sim(result, scenario, "priority")


@pytest.mark.timeout(120)
def test_one_shared_udp_link_carries_every_sysid(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    seen: dict[str, int] = {}

    def check(emulator, flight):  # type: ignore[no-untyped-def]
        seen["links"] = len(flight.ctx.links)

    result = fly(scenario, "priority", tmp_path, link="shared", boot_time_s=2.0, on_emulator=check)
    assert seen["links"] == 1
    assert_matches_sim(result, scenario, "priority")


@pytest.mark.timeout(180)
def test_twenty_drone_random_crossing_over_mavlink(tmp_path: Path) -> None:
    scenario = random_crossing(20, seed=7)
    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0)
    summary = summarize(result.record)
    assert summary["collisions"] == 0
    assert all(v["arrived"] for v in summary["vehicles"])
    assert summary["min_separation_m"] > scenario.collision_distance_m


@pytest.mark.timeout(120)
def test_link_cut_vehicle_is_lost_and_avoided(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    victim = 3  # the water drone: top priority, crossing the others' routes
    truth: dict[str, object] = {}

    async def cut_when_flying(emulator, flight):  # type: ignore[no-untyped-def]
        while flight.ctx.phase[0] is not Phase.FLYING:
            await asyncio.sleep(0.01)
        await flight.ctx.clock.sleep(4.0)
        emulator.cut_link(1e6, sysid=victim)
        k = scenario.vehicles.index(spec_of(scenario, victim))
        while flight.ctx.phase[k] is not Phase.LOST:
            await asyncio.sleep(0.01)
        truth["at_loss"] = emulator.state(victim).position_enu

    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=cut_when_flying)
    assert result.lost == [victim]
    summary = summarize(result.record)
    assert summary["collisions"] == 0
    for v in summary["vehicles"]:
        assert v["arrived"] == (v["sysid"] != victim), v
    # the others kept clear of where the lost vehicle really is
    k = [s.sysid for s in scenario.vehicles].index(victim)
    others = [i for i in range(len(scenario.vehicles)) if i != k]
    last = result.record.p[-1, k]
    gaps = np.linalg.norm(result.record.p[:, others] - last, axis=2)
    assert np.nanmin(gaps) > scenario.collision_distance_m
    assert truth["at_loss"] is not None


def test_every_link_cut_for_four_seconds_the_swarm_is_taken_back_and_flies_on(
    tmp_path: Path,
) -> None:
    """A radio unplugged for 4 s in flight: every vehicle is lost at once, so nobody is left
    to fly. The flight must not end there (that left all five armed in OFFBOARD with nobody
    commanding them): it waits, takes each one back when its link returns, and flies it on."""
    scenario = load_scenario(PAPER)

    async def cut_all_when_flying(emulator, flight):  # type: ignore[no-untyped-def]
        while flight.ctx.phase[0] is not Phase.FLYING:
            await asyncio.sleep(0.01)
        await flight.ctx.clock.sleep(4.0)
        emulator.cut_link(4.0)

    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=cut_all_when_flying)
    assert sorted(result.lost) == sorted(s.sysid for s in scenario.vehicles)
    assert any("waiting up to" in m for m in result.messages), result.messages
    summary = summarize(result.record)
    assert summary["collisions"] == 0
    for v in summary["vehicles"]:
        assert v["arrived"], v
    for end in result.end_states:
        assert end["phase"] == "landed" and end["armed"] is False, end


def test_vehicles_their_own_failsafe_lands_are_waited_for_until_they_disarm(
    tmp_path: Path,
) -> None:
    """Every vehicle switched to LAND by its autopilot (as ArduCopter's ground-station-loss
    failsafe does after the GCS stalled for over 5 s, seen on real SITL): nobody is left to
    fly, and each one lands by itself. The ground station must stay until they are down,
    not leave with them armed in the air (the end states said "uncommanded, ARMED")."""
    scenario = load_scenario(PAPER)

    async def failsafe_lands_all(emulator, flight):  # type: ignore[no-untyped-def]
        while flight.ctx.phase[0] is not Phase.FLYING:
            await asyncio.sleep(0.01)
        await flight.ctx.clock.sleep(3.0)
        for spec in scenario.vehicles:
            emulator.autopilot(spec.sysid).cmd_simple_mode("land", flight.ctx.clock.now(), [])

    result = fly(
        scenario, "priority", tmp_path, flavour="ardupilot", on_emulator=failsafe_lands_all
    )
    assert sum("left GUIDED (now LAND" in m for m in result.messages) == 5, result.messages
    assert summarize(result.record)["collisions"] == 0
    for end in result.end_states:
        assert end["phase"] == "landed" and end["armed"] is False, end
        assert end["position_m"] is not None and abs(end["position_m"][2]) < 0.3, end


def test_a_vehicle_leaving_offboard_while_being_placed_refuses_the_bring_up_at_once(
    tmp_path: Path,
) -> None:
    """PX4 holds a vehicle whose setpoint stream stopped (a GCS stall during bring-up, seen
    with the emulator): it then ignores the placing setpoints. The bring-up used to wait out
    its 90 s budget for it and fail as "not on their start point"; now it is refused as soon
    as the mode change is seen, and every vehicle lands."""
    scenario = load_scenario(PAPER)
    sysid = scenario.vehicles[0].sysid

    async def hold_while_placing(emulator, flight):  # type: ignore[no-untyped-def]
        while not (
            flight.ctx.phase[0] is Phase.CLIMBING and emulator.state(sysid).mode == "OFFBOARD"
        ):
            await asyncio.sleep(0.01)
        await flight.ctx.clock.sleep(1.0)
        emulator.autopilot(sysid).enter_hold_mode()  # as COM_OBL_RC_ACT = 5 does

    result = fly(scenario, "priority", tmp_path, on_emulator=hold_while_placing)
    assert result.error is not None and f"vehicle {sysid} left OFFBOARD while being placed" in (
        result.error
    ), result.error
    for end in result.end_states:
        assert end["phase"] == "landed" and end["armed"] is False, end


def test_lost_wait_must_be_a_finite_non_negative_time() -> None:
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="lost_wait_s"):
            FlightOptions(lost_wait_s=bad)
    assert FlightOptions(lost_wait_s=0.0).lost_wait_s == 0.0


@pytest.mark.timeout(150)
def test_ten_percent_packet_loss_both_ways(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    faults = FaultConfig(loss_in_pct=10.0, loss_out_pct=10.0, seed=3)
    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0, faults=faults)
    summary = summarize(result.record)
    assert summary["collisions"] == 0
    assert all(v["arrived"] for v in summary["vehicles"])
    assert result.lost == []
    stats = next(iter(result.record.extra["link_stats"].values()))
    assert stats["rx_packets"] > 0


@pytest.mark.timeout(150)
def test_priority_reload_in_flight_changes_who_yields(tmp_path: Path) -> None:
    scenario_dir = tmp_path / "scenario"
    shutil.copytree(PAPER, scenario_dir)
    scenario = load_scenario(scenario_dir)
    base = simulate(scenario, "priority")
    base_pairs = {(int(i), int(j)) for _, i, j in base.extra["yield_pairs"]}
    assert base_pairs, "the paper scenario has conflicts"
    # invert the mission ranks: whoever had to give way now has right of way
    ranks = scenario.ranks
    top = max(ranks.values())
    inverted = {m: top + 1 - r for m, r in ranks.items()}
    lines = ["[ranks]"] + [f"{m} = {r}" for m, r in inverted.items()]

    async def reload_when_flying(emulator, flight):  # type: ignore[no-untyped-def]
        while flight.ctx.phase[0] is not Phase.FLYING:
            await asyncio.sleep(0.01)
        (scenario_dir / "priorities.toml").write_text("\n".join(lines) + "\n")
        flight.request_priority_reload()  # what SIGHUP and `gcs priorities reload` trigger

    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0, on_emulator=reload_when_flying)
    assert any("priorities reloaded" in m for m in result.messages)
    assert result.record.priority_rank.tolist() == [inverted[s.mission] for s in scenario.vehicles]
    flown_pairs = {(int(i), int(j)) for _, i, j in result.record.extra["yield_pairs"]}
    assert flown_pairs, "conflicts still happen after the reload"
    assert flown_pairs != base_pairs
    # at least one conflict resolved the other way round
    assert any((j, i) in flown_pairs for i, j in base_pairs)
    summary = summarize(result.record)
    assert summary["collisions"] == 0


def test_flight_options_reject_unknown_actions() -> None:
    with pytest.raises(ValueError, match="at_target"):
        FlightOptions(at_target="crash")
    with pytest.raises(ValueError, match="rate_hz"):
        FlightOptions(rate_hz=0)


@pytest.mark.timeout(120)
def test_signed_flight_completes_and_rejects_nothing_it_needs(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    key = bytes(range(32))
    result = fly(scenario, "priority", tmp_path, boot_time_s=2.0, signing_key=key)
    summary = summarize(result.record)
    assert all(v["arrived"] for v in summary["vehicles"])
    assert summary["collisions"] == 0
    for stats in result.record.extra["link_stats"].values():
        assert stats["bad_signature"] == 0 and stats["unsigned_rejected"] == 0
    # everything the GCS sent is signed (MAVLink 2 incompat flag bit 0)
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "priority" / "priority.tlog"))
    sent = 0
    while (m := log.recv_match()) is not None:
        if m.get_srcSystem() == 255:
            sent += 1
            raw = bytes(m.get_msgbuf())
            assert raw[0] == 0xFD and raw[2] & 0x01, m  # MAVLink 2, signed
    assert sent > 100


@pytest.mark.timeout(120)
def test_geofence_breach_holds_the_vehicle_and_clamps_the_rest(tmp_path: Path) -> None:
    from dataclasses import replace

    from gcs.scenario.model import Geofence

    scenario = load_scenario(PAPER)
    # vehicles 1 and 3 start at y = 0, outside this fence; the others' targets at y = 0 lie
    # beyond its wall, so they are held back by the setpoint clamp
    fence = Geofence(np.array([-1.0, 0.1, -1.0]), np.array([4.0, 5.0, 3.0]))
    scenario = replace(scenario, geofence=fence)
    result, emulator = fly_keeping_emulator(
        scenario,
        "priority",
        tmp_path,
        boot_time_s=2.0,
        flight=FlightOptions(flight_timeout_s=15.0, on_stop="hold"),
    )
    assert sorted(result.fenced) == [1, 3]
    assert any("GEOFENCE BREACH: vehicle 3" in m for m in result.messages)
    for sysid in (1, 3):
        assert emulator.state(sysid).mode == "AUTO.LOITER"
    others = [i for i, s in enumerate(scenario.vehicles) if s.sysid not in (1, 3)]
    y = result.record.p[:, others, 1]
    assert np.nanmin(y) > 0.1 - 0.03  # nobody commanded through the wall
    assert summarize(result.record)["collisions"] == 0


@pytest.mark.timeout(120)
def test_hold_at_target_leaves_vehicles_hovering_in_hold(tmp_path: Path) -> None:
    scenario = load_scenario(PAPER)
    result, emulator = fly_keeping_emulator(
        scenario, "priority", tmp_path, boot_time_s=2.0, flight=FlightOptions(at_target="hold")
    )
    assert all(v["arrived"] for v in summarize(result.record)["vehicles"])
    for s in emulator.states():
        assert s.mode == "AUTO.LOITER" and s.armed and not s.landed, s


@pytest.mark.timeout(120)
def test_a_vehicle_running_out_of_battery_is_landed_and_the_rest_fly_on(tmp_path: Path) -> None:
    """Below the battery floor (5 %) a vehicle is landed where it is, loudly; it ends on the
    ground disarmed, the others still arrive and avoid it."""
    from dataclasses import replace

    scenario = load_scenario(PAPER)
    low = [replace(v, battery_pct=5.4) if v.sysid == 1 else v for v in scenario.vehicles]
    scenario = replace(scenario, vehicles=low)
    # ArduCopter's battery failsafe is off by default, so the ground station's floor acts
    result, emu = fly_keeping_emulator(
        scenario, "priority", tmp_path, flavour="ardupilot", boot_time_s=2.0
    )
    assert any("LOW BATTERY: vehicle 1" in m for m in result.messages), result.messages
    flown = summarize(result.record)
    by_sysid = {v["sysid"]: v for v in flown["vehicles"]}
    assert not by_sysid[1]["arrived"]
    assert all(by_sysid[s]["arrived"] for s in (2, 3, 4, 5))
    assert flown["collisions"] == 0
    end = {e["sysid"]: e for e in result.end_states}
    assert end[1]["phase"] == "landed" and end[1]["armed"] is False
    truth = emu.state(1)
    assert not truth.armed and truth.landed


@pytest.mark.timeout(120)
def test_a_home_30m_off_in_amsl_flies_above_its_own_ground_like_the_rest(
    tmp_path: Path,
) -> None:
    """Real GPS puts a vehicle's home AMSL altitude tens of metres off the scenario's origin,
    and PX4's local frame starts at its EKF origin, not at home (the emulated PX4 does both,
    as PX4 SITL does). The ground station says so once, flies every height above the
    vehicle's own home, and matches the offline simulation as closely as without the offset;
    while flying, no vehicle is ever more than the scenario's heights above its home."""
    scenario = load_scenario(PAPER)
    highest: dict[int, float] = {}

    async def watch(emu, flight) -> None:  # type: ignore[no-untyped-def]
        while True:
            for s in emu.states():
                up = -s.position_from_home_ned[2]
                highest[s.sysid] = max(highest.get(s.sysid, 0.0), up)
            await asyncio.sleep(0.05)

    result, emulator = fly_keeping_emulator(
        scenario,
        "priority",
        tmp_path,
        on_emulator=watch,
        boot_time_s=2.0,
        home_alt_offsets_m={1: 30.0},
    )
    said = [m for m in result.messages if "origin's altitude" in m]
    assert len(said) == 1 and said[0].startswith("vehicle 1:"), result.messages
    assert_matches_sim(result, scenario, "priority")
    ceiling = max(max(s.start[2], s.target[2]) for s in scenario.vehicles) + 1.0
    assert max(highest.values()) < ceiling, highest
    start_1 = next(s.start[2] for s in scenario.vehicles if s.sysid == 1)
    assert highest[1] > 0.8 * start_1  # it did climb to its start height, above its home
    for s in emulator.states():
        assert abs(s.position_from_home_ned[2]) < 0.3, s  # ends on its own ground


class RecordingView:
    """A ``FlightView`` that keeps what it was shown (the terminal table's interface)."""

    enabled = True

    def __init__(self) -> None:
        self.frames: list[FlightFrame] = []
        self.said: list[str] = []

    def message(self, text: str) -> None:
        self.said.append(text)

    def due(self) -> bool:
        return True

    def show(self, frame: FlightFrame) -> None:
        self.frames.append(frame)


def test_a_view_is_shown_the_flight_frame_by_frame_and_no_tick_fails(tmp_path: Path) -> None:
    view = RecordingView()
    result = fly(load_scenario(PAPER), "priority", tmp_path, view=view)
    assert not [m for m in result.messages if "tick failed" in m], result.messages
    assert view.said[:3] == ["waiting for 5 vehicles", "bringing vehicles up", "flying"]
    flying = [f for f in view.frames if f.flying]
    assert flying and flying[-1].t > flying[0].t
    last = view.frames[-1]
    assert list(last.sysid) == [1, 2, 3, 4, 5] and len(last.phase) == 5
    assert all(ph in ("arrived", "landing", "landed") for ph in last.phase), last.phase
    # the frame is what the table shows: its rows come out of it
    rows = rows_of(last)
    assert [r.sysid for r in rows] == [1, 2, 3, 4, 5]
    assert all(0.0 <= r.progress <= 1.0 for r in rows)

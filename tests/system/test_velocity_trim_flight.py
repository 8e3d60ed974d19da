"""Vehicles whose autopilots track a biased velocity estimate still fly the plan: trimmed
velocity setpoints, or position + velocity setpoints (PX4's default) with no trim at all.

The emulator is given PX4 SIH's failure: two vehicles' velocity estimates read 0.2 m/s off
(their loops track it; their positions stay true). With the trim the flight matches
``gcs simulate`` as an unbiased one does; without it, the biased vehicles never look still on
their start points (they sit 0.17 m off, reading 0.2 m/s), so bring-up cannot place them.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.results.run_directory import RunDirectory
from gcs.scenario.loading import load_scenario
from gcs.swarm.options import FlightOptions, FlightResult
from gcs.swarm.states import Phase

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"
# ENU m/s: what vehicles 1 and 4 report above the truth (and so fly below their setpoints)
BIAS = {1: (0.2, 0.0), 4: (-0.14, 0.14)}


def _fly(tmp_path: Path, trim: bool) -> FlightResult:
    scenario = load_scenario(PAPER)

    def bias_estimates(emulator, flight) -> None:  # type: ignore[no-untyped-def]
        for sysid, (e, n) in BIAS.items():
            emulator.world.velocity_bias[emulator.autopilot(sysid).index, :2] = (e, n)

    options = DemoOptions(speedup=10.0, boot_time_s=2.0, flight=FlightOptions(velocity_trim=trim))
    return run_on_virtual_time(
        fly_demo_method(
            scenario,
            "priority",
            RunDirectory(tmp_path / f"trim-{trim}"),
            options,
            on_emulator=bias_estimates,
        )
    )


def _time_errors(summary: dict) -> dict[int, float]:
    ref = summarize(simulate(load_scenario(PAPER), "priority"))
    return {
        v["sysid"]: (v["travel_time_s"] - r["travel_time_s"]) / r["travel_time_s"]
        for v, r in zip(summary["vehicles"], ref["vehicles"], strict=True)
    }


@pytest.mark.timeout(180)
def test_trim_finds_each_bias_and_the_flight_keeps_to_the_plan(tmp_path: Path) -> None:
    result = _fly(tmp_path, trim=True)
    assert result.error is None, result.error
    summary, found = summarize(result.record), result.record.extra["velocity_trim_mps"]
    assert summary["collisions"] == 0
    assert all(v["arrived"] for v in summary["vehicles"])
    for sysid, bias in BIAS.items():
        assert np.allclose(found[str(sysid)], bias, atol=0.03), (sysid, found[str(sysid)])
    for sysid in (2, 3, 5):
        assert np.hypot(*found[str(sysid)]) < 0.03, (sysid, found[str(sysid)])
    errors = _time_errors(summary)
    assert max(abs(e) for e in errors.values()) <= 0.05, errors


@pytest.mark.timeout(180)
def test_without_the_trim_the_biased_vehicles_cannot_be_placed(tmp_path: Path) -> None:
    result = _fly(tmp_path, trim=False)
    assert result.error is not None and "not on their start point" in result.error
    named = result.error.split("not on their start point")[0]
    assert "vehicle(s) 1 (" in named and ", 4 (" in named, result.error
    for sysid in (2, 3, 5):
        assert f" {sysid} (" not in named, result.error
    # every vehicle it armed is left landed and disarmed
    assert all(s["armed"] is False and s["phase"] == "landed" for s in result.end_states), (
        result.end_states
    )


#: From the start of the flight (placing with a bias is the tests above) vehicles 1 and 4
#: report this much more velocity than they fly (ENU m/s): a fifth of the paper's 0.25 m/s
#: cruise, as SIH's 0.1-0.6 m/s is of the x10 scenario's 2.3-3.2 m/s. The trim is off, so
#: only the setpoints decide
FLIGHT_BIAS = {1: (0.05, 0.0), 4: (-0.035, 0.035)}


def _fly_biased_in_flight(tmp_path: Path, setpoint: str) -> FlightResult:
    scenario = load_scenario(PAPER)

    async def bias_when_flying(emulator, flight) -> None:  # type: ignore[no-untyped-def]
        while not flight.ctx.phase.count(Phase.FLYING):
            await asyncio.sleep(0.01)
        for sysid, (e, n) in FLIGHT_BIAS.items():
            emulator.world.velocity_bias[emulator.autopilot(sysid).index, :2] = (e, n)

    flight = FlightOptions(setpoint=setpoint, velocity_trim=False)
    options = DemoOptions(speedup=10.0, boot_time_s=2.0, flight=flight)
    return run_on_virtual_time(
        fly_demo_method(
            scenario,
            "priority",
            RunDirectory(tmp_path / f"bias-{setpoint}"),
            options,
            on_emulator=bias_when_flying,
        )
    )


@pytest.mark.timeout(180)
def test_a_biased_px4_flies_to_plan_on_position_velocity_setpoints(tmp_path: Path) -> None:
    """PX4's default (position + velocity): its own position loop holds the integrated target
    on its GPS-anchored position, whatever its velocity estimate says."""
    result = _fly_biased_in_flight(tmp_path, "position-velocity")
    assert result.error is None, result.error
    summary = summarize(result.record)
    assert summary["collisions"] == 0
    assert all(v["arrived"] for v in summary["vehicles"])
    errors = _time_errors(summary)
    print(f"position + velocity: {errors}")
    assert max(abs(e) for e in errors.values()) <= 0.05, errors


@pytest.mark.timeout(180)
def test_a_biased_px4_flies_off_the_plan_on_velocity_setpoints(tmp_path: Path) -> None:
    """The same flight on velocity setpoints: the biased vehicles fly the bias off their
    setpoints, slower or faster (measured: vehicle 1 +8 %, vehicle 4 -17 %; position +
    velocity: within 3.2 % for every vehicle)."""
    result = _fly_biased_in_flight(tmp_path, "velocity")
    assert result.error is None, result.error
    errors = _time_errors(summarize(result.record))
    print(f"velocity only: {errors}")
    assert max(abs(errors[sysid]) for sysid in FLIGHT_BIAS) > 0.05, errors

"""`gcs fly` against real ArduCopter SITL: the x10 paper scenario on five instances.

Real autopilots are the judge of bring-up, flight and landing: the EKF's boot wait, zero
positions before the GPS fix, estimate noise, a copter's own acceleration limits and its
landing and auto-disarm. Homes are the start points on the ground, as a field user would set
them up. SITL runs faster than real time (the GCS's ``--speedup`` matches it); every check is
on what the vehicles did, never on wall-clock time. Skips where SITL is absent (see
``tests/support/sitl.py``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from gcs.offline import simulate
from gcs.results.metrics import summarize
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import Scenario
from tests.support.sitl import ardupilot_sitl, battery_blind, loop_overload, require_ardupilot
from tests.support.sitl_flights import X10, homes_at_starts, run_gcs_fly

SPEEDUP = 3.0


def _timing_report(run: dict, offline: dict, flights: dict) -> str:
    """What a failed timing check needs to be understood from CI's output alone: every
    vehicle's flown and offline figures, and how the ground station's loop kept time."""
    lines = []
    for v in run["vehicles"]:
        sim = offline[v["sysid"]]
        lines.append(
            f"vehicle {v['sysid']}: flown {v['vehicle_clock']['travel_time_s']:.2f} s"
            f" (clock rate {v['vehicle_clock']['rate']:.3f},"
            f" silent {v['vehicle_clock']['max_silence_s']:.2f} s, {v['travel_distance_m']:.2f} m,"
            f" {v['avoids']} avoiding ticks) vs simulate {sim['travel_time_s']:.2f} s"
            f" ({sim['travel_distance_m']:.2f} m, {sim['avoids']}); end {v['end']['position_m']}"
        )
    for name, f in flights.items():
        keys = ("ticks", "late_ticks", "tick_ms_p50", "tick_ms_p99", "lost", "events")
        lines.append(f"flight {name}: " + json.dumps({k: f.get(k) for k in keys}))
    return "\n".join(lines)


def _fly_x10_once(x10: Path, scenario: Scenario, out: Path) -> tuple[str | None, str | None]:
    """One priority flight of the x10 scenario on five fresh SITL instances, every check on
    what the vehicles did asserted; returns the timing report if a drone's travel time was
    outside 10 % of `gcs simulate`'s (else None), and why the loop could not keep time (else
    None, see ``loop_overload``)."""
    with ardupilot_sitl(5, homes=homes_at_starts(scenario), speedup=SPEEDUP) as sitl:
        args = [str(x10), "--method", "priority", "--speedup", str(SPEEDUP), "--json"]
        args += ["--out", str(out)]
        for url in sitl.connect:
            args += ["--connect", url]
        proc = run_gcs_fly(args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(proc.stdout)["runs"]["priority"]
    assert run["collisions"] == 0
    assert run["min_separation_m"] > scenario.collision_distance_m
    offline = {v["sysid"]: v for v in summarize(simulate(scenario, "priority"))["vehicles"]}
    summary = json.loads((out / "summary.json").read_text())
    timing = _timing_report(run, offline, summary["flights"])
    off = []
    for v in run["vehicles"]:
        assert v["arrived"], v
        # every vehicle landed itself and disarmed, near its target
        end = v["end"]
        assert end["armed"] is False and end["phase"] == "landed", end
        target = next(s.target for s in scenario.vehicles if s.sysid == v["sysid"])
        assert np.linalg.norm(np.array(end["position_m"][:2]) - target[:2]) < 3.0, end
        assert abs(end["position_m"][2]) < 0.5, end
        # the real autopilot flies the law as the offline simulator predicts, in its own
        # time (a SITL on a loaded machine may fall behind the ground station's clock)
        sim_t = offline[v["sysid"]]["travel_time_s"]
        if abs(v["vehicle_clock"]["travel_time_s"] - sim_t) > 0.10 * sim_t:
            off.append(v["sysid"])
    assert all(
        "end" in v and v["end"]["armed"] is False for v in summary["runs"]["priority"]["vehicles"]
    )
    assert "law capped" not in proc.stderr  # SITL's limits are a stock quad's, as the sim's
    return (f"vehicles {off} outside 10 %:\n{timing}" if off else None), loop_overload(summary)


def test_x10_paper_scenario_flies_lands_and_disarms_on_five_sitl_instances(
    tmp_path: Path,
) -> None:
    """Arrived, landed, disarmed, no collision, each drone within 10 % of `gcs simulate`.

    The timing part alone gets a second flight: in each of 12 flights on a development
    machine (some with two CPU hogs beside them) every drone was within 7 %, but one CI flight
    had drone 2 at +28 % (the four-way crossing it yields in, resolved another way). The
    first flight's report is kept as a warning, so a repeat shows in CI's output; two misses
    in a row fail, unless the ground station itself reported that its loop ran late in both
    (more than 2 % of ticks: a CPU-starved host, seen once in CI with 106 and 112 late ticks
    of ~1465): then its vehicles did not fly the law at its rate and the timing part is an
    XFAIL with those figures."""
    require_ardupilot()
    x10 = battery_blind(X10, tmp_path)  # the priority order as offline (see battery_blind)
    scenario = load_scenario(x10)
    miss, overload = _fly_x10_once(x10, scenario, tmp_path / "run")
    if miss is not None:
        warnings.warn(f"first x10 flight ({overload or 'loop on time'}): {miss}", stacklevel=1)
        again, overload_again = _fly_x10_once(x10, scenario, tmp_path / "run-again")
        if again is not None and overload and overload_again:
            pytest.xfail(f"ground station loop starved in both flights: {overload}; "
                         f"{overload_again}\n{again}")  # fmt: skip
        assert again is None, f"first flight: {miss}\nsecond flight: {again}"


def test_signed_flight_on_sitl_keyed_through_setup_signing(tmp_path: Path) -> None:
    """Two crossing drones of the x10 scenario: each SITL gets a key with `gcs signing setup`
    (SETUP_SIGNING), then `gcs fly --signing-key` flies them over SERIAL1, where ArduPilot
    refuses unsigned packets: the flight can only work signed, and it must arrive and land."""
    require_ardupilot()
    from dataclasses import replace

    from gcs.scenario.saving import save_scenario

    full = load_scenario(X10)
    pair = [replace(v, sysid=k + 1) for k, v in enumerate(full.vehicles[3:5])]  # 4 and 5 cross
    scenario_dir = save_scenario(replace(full, name="x10-pair", vehicles=pair), tmp_path / "pair")
    scenario = load_scenario(scenario_dir)
    key = "5a" * 32
    with ardupilot_sitl(2, homes=homes_at_starts(scenario), speedup=SPEEDUP) as sitl:
        for sysid, url in zip(sitl.sysids, sitl.connect, strict=True):
            cli = [sys.executable, "-m", "gcs", "signing", "setup", "--connect", url]
            setup = subprocess.run(
                [*cli, "--key", key, "--sysid", str(sysid), "--timeout", "60"],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert setup.returncode == 0, setup.stderr
        args = [str(scenario_dir), "--method", "priority", "--speedup", str(SPEEDUP), "--json"]
        args += ["--signing-key", key, "--out", str(tmp_path / "run")]
        for url in sitl.connect:
            host, port = url.rsplit(":", 1)
            args += ["--connect", f"{host}:{int(port) + 2}"]  # SERIAL1: signed packets only
        proc = run_gcs_fly(args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(proc.stdout)["runs"]["priority"]
    assert run["collisions"] == 0
    for v in run["vehicles"]:
        assert v["arrived"] and v["end"]["armed"] is False, v
    # what the vehicles sent was signed: MAVLink 2 frames with the signed flag, in the tlog
    raw = (tmp_path / "run" / "priority.tlog").read_bytes()
    signed = unsigned = 0
    i = 0
    while i + 8 + 10 <= len(raw):
        frame = raw[i + 8 :]
        if frame[0] != 0xFD:
            break
        length, flags, sysid = frame[1], frame[2], frame[5]
        size = 12 + length + (13 if flags & 1 else 0)
        if sysid in (1, 2):
            signed, unsigned = signed + bool(flags & 1), unsigned + (not flags & 1)
        i += 8 + size
    assert signed > 100 and unsigned == 0, (signed, unsigned)

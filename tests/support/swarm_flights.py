"""The ground station flying the emulator in one process, as `gcs demo` flies it (on virtual
time), for the tests that judge a flight by its record and the emulator's ground truth."""

from __future__ import annotations

from pathlib import Path

from gcs.demo import DemoOptions, fly_demo_method, run_on_virtual_time
from gcs.results.run_directory import RunDirectory

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions" / "paper-scenario-1"


def fly(scenario, method, tmp_path, on_emulator=None, view=None, **demo):  # type: ignore[no-untyped-def]
    opts = DemoOptions(speedup=demo.pop("speedup", 10.0), **demo)
    # on virtual time, as `gcs demo` flies: the same run on an idle or a loaded machine
    return run_on_virtual_time(
        fly_demo_method(
            scenario,
            method,
            RunDirectory(tmp_path / method),
            opts,
            on_emulator=on_emulator,
            view=view,
        )
    )


def fly_keeping_emulator(scenario, method, tmp_path, on_emulator=None, **demo):  # type: ignore[no-untyped-def]
    """``fly``, and the emulator it flew against (its vehicles' end state stays readable);
    ``on_emulator`` is still called (and its coroutine run) as ``fly`` would."""
    kept = []

    def keep(emu, flight):  # type: ignore[no-untyped-def]
        kept.append(emu)
        return on_emulator(emu, flight) if on_emulator is not None else None

    result = fly(scenario, method, tmp_path, on_emulator=keep, **demo)
    return result, kept[0]


def spec_of(scenario, sysid):  # type: ignore[no-untyped-def]
    """The scenario's vehicle with this sysid."""
    return next(s for s in scenario.vehicles if s.sysid == sysid)

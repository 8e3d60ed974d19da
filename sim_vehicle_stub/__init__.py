"""A MAVLink vehicle emulator that real clients accept as a PX4 or an ArduPilot multicopter.

Library API (see ``Emulator`` for every option)::

    from sim_vehicle_stub import Emulator, VehicleSetup, FaultConfig, grid_setups

    emu = Emulator(grid_setups(3), flavour="px4", base_port=14540, boot_time_s=0.5)
    async with emu:                      # or: await emu.start() ... await emu.stop()
        ...                              # connect MAVSDK to udpin://0.0.0.0:14540..14542
        emu.state(1).position_enu        # ground truth for assertions
        emu.cut_link(3.0, sysid=1)       # run-time faults: cut_link, set_loss, set_silent

    Emulator(..., flavour="ardupilot", estimate_noise=False)   # exact telemetry, no EKF noise

    runner = emu.run_in_thread()         # or in its own thread (own event loop) ...
    runner.stop()

or as a process: ``sim-vehicle --count 3 --flavour px4`` (see ``sim_vehicle_stub.cli``).
"""

from __future__ import annotations

import importlib

# not ``from typing import TYPE_CHECKING``: typing's import is the slowest part of starting
# ``sim-vehicle`` (its Ctrl-C handler is installed only after this package is imported)
TYPE_CHECKING = False
if TYPE_CHECKING:
    from typing import Any

    from sim_vehicle_stub.emulator import DEFAULT_BOOT_TIME_S, Emulator
    from sim_vehicle_stub.emulator_thread import EmulatorThread
    from sim_vehicle_stub.endpoint import parse_signing_key
    from sim_vehicle_stub.faults import FaultConfig, LinkCut
    from sim_vehicle_stub.scenario_file import ScenarioFileError, load_scenario_vehicles
    from sim_vehicle_stub.vehicles import VehicleSetup, VehicleState, grid_setups
    from swarm_base.clock import SimClock

# Public name -> the module that defines it. The package imports nothing up front (PEP 562
# ``__getattr__`` below), so ``import swarm_base.dynamics`` (as gcs.sim does) stays cheap
# and does not load the emulator, the autopilots or pymavlink.
_EXPORTS = {
    "DEFAULT_BOOT_TIME_S": "sim_vehicle_stub.emulator",
    "Emulator": "sim_vehicle_stub.emulator",
    "EmulatorThread": "sim_vehicle_stub.emulator_thread",
    "FaultConfig": "sim_vehicle_stub.faults",
    "LinkCut": "sim_vehicle_stub.faults",
    "ScenarioFileError": "sim_vehicle_stub.scenario_file",
    "SimClock": "swarm_base.clock",
    "VehicleSetup": "sim_vehicle_stub.vehicles",
    "VehicleState": "sim_vehicle_stub.vehicles",
    "grid_setups": "sim_vehicle_stub.vehicles",
    "load_scenario_vehicles": "sim_vehicle_stub.scenario_file",
    "parse_signing_key": "sim_vehicle_stub.endpoint",
}

__all__ = [
    "DEFAULT_BOOT_TIME_S",
    "Emulator",
    "EmulatorThread",
    "FaultConfig",
    "LinkCut",
    "ScenarioFileError",
    "SimClock",
    "VehicleSetup",
    "VehicleState",
    "grid_setups",
    "load_scenario_vehicles",
    "parse_signing_key",
]


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use (and keep the name for the next lookup)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

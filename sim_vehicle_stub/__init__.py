"""A MAVLink vehicle emulator that real clients accept as a PX4 or an ArduPilot multicopter.

Library API (see ``Emulator`` for every option)::

    from sim_vehicle_stub import Emulator, VehicleSetup, FaultConfig, grid_setups

    emu = Emulator(grid_setups(3), flavor="px4", base_port=14540, boot_time_s=0.5)
    async with emu:                      # or: await emu.start() ... await emu.stop()
        ...                              # connect MAVSDK to udpin://0.0.0.0:14540..14542
        emu.state(1).position_enu        # ground truth for assertions
        emu.cut_link(3.0, sysid=1)       # run-time faults: cut_link, set_loss, set_silent

    Emulator(..., flavor="ardupilot", estimate_noise=False)   # exact telemetry, no EKF noise

    runner = emu.run_in_thread()         # or in its own thread (own event loop) ...
    runner.stop()

or as a process: ``sim-vehicle --count 3 --flavor px4`` (see ``sim_vehicle_stub.cli``).
"""

from gcs.clock import SimClock
from sim_vehicle_stub.emulator import (
    DEFAULT_BOOT_TIME_S,
    Emulator,
    EmulatorThread,
    VehicleSetup,
    VehicleState,
    grid_setups,
)
from sim_vehicle_stub.endpoint import parse_signing_key
from sim_vehicle_stub.faults import FaultConfig, LinkCut
from sim_vehicle_stub.scenario_file import ScenarioFileError, load_scenario_vehicles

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

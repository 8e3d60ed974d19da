"""A MAVLink vehicle emulator that real clients accept as a PX4 or an ArduPilot multicopter."""

"""`sim-vehicle`: run N emulated PX4 or ArduPilot vehicles on loopback."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, help="MAVLink vehicle emulator (PX4 / ArduPilot flavours).")


def main() -> None:
    """Console-script entry point."""
    app()

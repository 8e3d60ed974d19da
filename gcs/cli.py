"""Command line: thin wrappers that parse arguments and call the library.

Exit codes: 0 success, 1 the mission failed (a vehicle did not arrive, a collision),
2 bad input (a malformed file, a wrong connection string).
"""

from __future__ import annotations

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Swarm GCS: fly a MAVLink swarm with the priority flocking law.",
)
scenario_app = typer.Typer(no_args_is_help=True, help="Create scenario files.")
app.add_typer(scenario_app, name="scenario")


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()

"""`gcs scenario random`: write a random-crossing scenario."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from gcs.cli.common import (
    exit_bad_input,
)


def scenario_random(
    vehicles: Annotated[
        int, typer.Option("--vehicles", "-n", min=1, max=255, help="Number of drones.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Directory to write the scenario into.")],
    seed: Annotated[int, typer.Option("--seed", min=0, help="Random seed (>= 0).")] = 0,
    force: Annotated[
        bool, typer.Option("--force", help="Overwrite an existing scenario in --out.")
    ] = False,
) -> None:
    """Write a random crossing scenario (scenario.toml + priorities.toml) for tests and sweeps."""
    from gcs.scenario.model import SCENARIO_FILE
    from gcs.scenario.random_crossings import random_crossing
    from gcs.scenario.saving import save_scenario

    if (out / SCENARIO_FILE).exists() and not force:
        raise exit_bad_input(f"{out / SCENARIO_FILE}: already exists (use --force to overwrite)")
    if out.exists() and not out.is_dir():
        raise exit_bad_input(f"{out}: not a directory")
    path = save_scenario(random_crossing(vehicles, seed), out)
    print(f"wrote {path} ({vehicles} vehicles, seed {seed})")

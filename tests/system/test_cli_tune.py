"""`gcs tune`: a few trials give a [law] table a scenario loads, never worse than the defaults."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli.app import app
from gcs.evaluate.runner import session
from gcs.evaluate.runs import RunSpec
from gcs.evaluate.tune import tune
from gcs.scenario.law import law_config
from gcs.scenario.loading import load_scenario
from gcs.scenario.random_crossings import random_crossing
from gcs.scenario.saving import save_scenario


def test_tune_writes_a_law_table_that_a_scenario_file_loads(tmp_path: Path) -> None:
    out = tmp_path / "tuned.toml"
    args = ["tune", "-f", "crossing", "-n", "4", "--seeds", "2", "--holdout", "1"]
    args += ["--trials", "3", "--params", "k3,return_tau", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "defaults vs tuned" in result.output and "held-out tuned" in result.output
    law = tomllib.loads(out.read_text())["law"]
    assert set(law) == {"k3", "return_tau"}
    path = save_scenario(random_crossing(4, 0), tmp_path / "scn")
    path.write_text(path.read_text() + "\n" + out.read_text())  # the table as tune printed it
    cfg = law_config(load_scenario(tmp_path / "scn"))
    assert cfg.k3 == pytest.approx(law["k3"]) and cfg.return_tau == pytest.approx(law["return_tau"])


def test_the_tuned_set_is_not_worse_than_the_defaults_on_the_training_set() -> None:
    train = [RunSpec("circle", 6, s, "priority") for s in range(2)]
    with session() as run:
        res = tune(run, train, ["r_avoid", "filter_side_gain"], trials=4, timeout_s=300)
    assert res.trials >= 1
    assert res.train_tuned.key() <= res.train_default.key()


def test_unknown_tune_parameter_is_bad_input() -> None:
    result = CliRunner().invoke(app, ["tune", "--params", "warp_factor"])
    assert result.exit_code == 2

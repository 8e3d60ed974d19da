"""ORCA as the evaluator's peer: it flies our scenarios in the plane and is measured as ours."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.evaluate.runner import run_batch
from gcs.evaluate.runs import PEER_ORCA, RunSpec
from gcs.scenario.families import _scenario

pytest.importorskip("pyrvo", reason='ORCA peer needs pyrvo (pip install ".[orca]")')


def _two(starts: list[list[float]], targets: list[list[float]]):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    return _scenario("two", np.array(starts), np.array(targets), np.full(2, 0.3), rng, (50, 60), {})


def test_orca_crosses_two_paths_apart_and_both_land() -> None:
    from gcs.evaluate import orca_peer
    from gcs.scenario.law import scaled_law

    # (not exactly symmetric: two discs meeting in mirror image deadlock in ORCA, 1.4 m on)
    sc = _two([[-3.0, 0.0, 1.0], [0.0, -3.6, 1.0]], [[3.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    cfg = scaled_law(0.5, [0.35], None, {"filter_distance": 0.15})
    rec = orca_peer.fly_orca(sc, cfg, timeout_s=120.0)
    assert rec.method == "orca" and not rec.extra["timed_out"]
    gap = np.linalg.norm(rec.p[:, 0] - rec.p[:, 1], axis=1)
    assert gap.min() >= 0.9 * (cfg.filter_distance + cfg.filter_margin)  # its discs' sum
    assert np.allclose(rec.p[:, :, 2], rec.p[0, 0, 2])  # flown in one plane
    np.testing.assert_allclose(rec.p[-1, :, :2], [[3.0, 0.0], [0.0, 3.0]], atol=cfg.arrival_radius)


def test_the_peer_runs_as_a_method_of_the_evaluator() -> None:
    rows = run_batch([RunSpec("pads", 12, seed, PEER_ORCA) for seed in (0, 1)])
    for row in rows:
        assert row["method"] == "orca" and row["collisions"] == 0
        assert row["arrived"] == 12 and row["makespan_ratio"] is not None


def test_orca_is_not_flown_on_the_volumetric_families() -> None:
    from gcs.evaluate.runner import build_specs, planar_peer_skips

    specs = build_specs(
        ["sphere", "circle", "box"], [12], range(2), ["priority", "orca"], [True], (0.0, 0, 0.0), {}
    )
    assert {(s.family, s.method) for s in specs} == {
        ("sphere", "priority"), ("circle", "priority"), ("box", "priority"), ("circle", "orca"),
    }  # fmt: skip
    assert planar_peer_skips(["sphere", "circle", "box"]) == ["sphere", "box"]

"""The report's figures: expected panels, titles, labels, one line per drone, close
approaches and potential collision points marked and named, colours constant per sysid."""

from __future__ import annotations

import re
from collections.abc import Iterator

import numpy as np
import pytest
from matplotlib.colors import to_rgb

from gcs.report import conflicts as report_conflicts
from gcs.report import figures as report_figures
from gcs.report.build import close_approach_events
from gcs.report.compare import comparison_rows
from gcs.report.conflicts import planned_positions, potential_collisions
from gcs.report.figures import (
    drone_colour,
    fig_comparison,
    nearest_neighbour_distance,
    plt,
    run_figures,
)
from gcs.results.metrics import close_approaches, summarize
from tests.support.synthetic_runs import HEAD_ON, straight_run

PANELS = {  # figure -> titles of its axes (method appended), in order
    "paths_3d": ["3D paths"],
    "top_view": ["Top view (x, y)"],
    "side_views": ["Side view (z, x)", "Side view (z, y)"],
    "altitude": ["Altitude over time"],
    "speed": ["Speed over time"],
    "separation": ["Separation over time"],
    "travel_bars": ["Travel vs real time", "Travel vs real distance"],
}
PATH_FIGURES = ("paths_3d", "top_view", "side_views")


@pytest.fixture(scope="module")
def classic() -> object:
    return straight_run("classic", bumps={1: 0.3, 2: 0.2, 5: 0.5})


@pytest.fixture(scope="module")
def priority() -> object:
    return straight_run("priority", bumps={5: 0.8})


@pytest.fixture(scope="module")
def classic_figures(classic: object) -> Iterator[dict]:
    """The classic run's figures, built once for the tests that only inspect them."""
    figs = run_figures(classic, summarize(classic)["vehicles"], close_approach_events(classic))
    yield figs
    for fig in figs.values():
        plt.close(fig)


def _close_all() -> None:
    plt.close("all")


def test_every_run_figure_has_its_panels_lines_and_labels(
    classic: object, classic_figures: dict
) -> None:
    assert len(close_approach_events(classic)) >= 1  # the paper's crossing lines meet
    figs = classic_figures
    assert set(figs) == set(PANELS) | {"potential_collisions"}  # the plan has conflicts
    for key in PANELS:
        fig = figs[key]
        titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
        assert titles == [f"{t} — classic" for t in PANELS[key]], key
        for ax in fig.axes:
            if not ax.get_title():
                continue
            assert ax.get_xlabel() and ax.get_ylabel(), (key, ax.get_title())
            if key in ("travel_bars",):
                assert len(ax.patches) == 2 * classic.n  # real and travel bar per drone
            else:
                assert len(ax.lines) == classic.n, key  # one line per drone, nothing else
    assert figs["paths_3d"].axes[0].get_zlabel() == "z up (m)"
    assert figs["altitude"].axes[0].get_ylabel() == "altitude z (m)"
    assert figs["speed"].axes[0].get_xlabel() == "time (s)"
    sep = figs["separation"].axes[0]
    thresholds = [c for c in sep.collections if c.get_gid() == "thresholds"]
    assert len(thresholds) == 1 and len(thresholds[0].get_segments()) == 2


def test_separation_figure_shows_each_drones_nearest_neighbour() -> None:
    rec = straight_run("classic", vehicles=HEAD_ON)  # 4 m apart, closing at 1 m/s
    sep = run_figures(rec, summarize(rec)["vehicles"])["separation"].axes[0]
    both = [line.get_ydata() for line in sep.lines]
    assert len(both) == 2
    np.testing.assert_allclose(both[0], both[1])  # a pair: each is the other's neighbour
    expected = np.linalg.norm(rec.p[:, 0] - rec.p[:, 1], axis=1)
    np.testing.assert_allclose(both[0], expected)
    assert float(np.min(both[0])) == pytest.approx(summarize(rec)["min_separation_m"])
    _close_all()


def test_close_approaches_are_marked_and_named_on_every_path_plot(
    classic: object, classic_figures: dict
) -> None:
    events = close_approach_events(classic)
    pairs = {f"{a}-{b}" for a, b in (e["sysids"] for e in events)}
    figs = classic_figures
    for key in PATH_FIGURES:
        for ax in figs[key].axes:
            marks = [c for c in ax.collections if c.get_gid() == "close_approaches"]
            assert len(marks) == 1, key
            assert len(marks[0].get_offsets()) == len(events)
            texts = {t.get_text().strip() for t in ax.texts}
            assert pairs <= texts, (key, pairs, texts)
    # the marks sit where the pair met: the midpoint of the two drones at that moment
    top = figs["top_view"].axes[0]
    mark = next(c for c in top.collections if c.get_gid() == "close_approaches")
    e = events[0]
    i, j = (classic.sysid.tolist().index(s) for s in e["sysids"])
    k = int(np.argmin(np.abs(classic.t - e["t"])))
    mid = (classic.p[k, i] + classic.p[k, j]) / 2
    np.testing.assert_allclose(mark.get_offsets()[0], mid[:2], atol=1e-6)


def test_no_close_approach_means_no_marker() -> None:
    far = straight_run("priority", vehicles=[HEAD_ON[0]])
    figs = run_figures(far, summarize(far)["vehicles"], close_approach_events(far))
    for key in PATH_FIGURES:
        for ax in figs[key].axes:
            assert not [c for c in ax.collections if c.get_gid() == "close_approaches"]
    _close_all()


def test_head_on_pair_is_named_in_the_marker() -> None:
    rec = straight_run("classic", vehicles=HEAD_ON)
    events = close_approach_events(rec)
    assert [tuple(e["sysids"]) for e in events] == [(1, 2)]
    assert len(close_approaches(rec)) == 1
    ax = run_figures(rec, summarize(rec)["vehicles"], events)["top_view"].axes[0]
    assert "1-2" in {t.get_text().strip() for t in ax.texts}
    _close_all()


def test_drone_colours_are_the_same_in_every_figure(classic: object, priority: object) -> None:
    seen: dict[int, set] = {}
    for rec in (classic, priority):
        figs = run_figures(rec, summarize(rec)["vehicles"], close_approach_events(rec))
        for fig in figs.values():
            for ax in fig.axes:
                for line in ax.lines:
                    sysid = int(re.search(r"drone (\d+)", line.get_label()).group(1))
                    seen.setdefault(sysid, set()).add(tuple(np.round(to_rgb(line.get_color()), 4)))
    assert set(seen) == {1, 2, 3, 4, 5}
    for sysid, colours in seen.items():
        assert colours == {tuple(np.round(drone_colour(sysid), 4))}
    assert len({c for cs in seen.values() for c in cs}) == 5  # five distinct colours
    assert len({drone_colour(s) for s in range(1, 60)}) == 59
    _close_all()


def test_legend_names_sysid_and_mission(classic_figures: dict) -> None:
    fig = classic_figures["top_view"]
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend[:5] == [
        "drone 1 · clothes",
        "drone 2 · food",
        "drone 3 · water",
        "drone 4 · medicine",
        "drone 5 · monitoring",
    ]


def test_comparison_figure_and_rows(classic: object, priority: object) -> None:
    rows = comparison_rows(summarize(classic)["vehicles"], summarize(priority)["vehicles"])
    assert [r["sysid"] for r in rows] == [1, 2, 3, 4, 5]
    r5 = rows[4]
    assert r5["distance_saved_m"] == pytest.approx(
        r5["classic_distance_m"] - r5["priority_distance_m"]
    )
    assert r5["distance_saved_m"] < 0  # drone 5 detours more under "priority" here
    fig = fig_comparison(rows)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == [
        "Distance evaluation: classic vs priority",
        "Time evaluation: classic vs priority",
    ]
    for ax in fig.axes:
        assert len(ax.patches) == 2 * len(rows)
        assert {"classic", "priority"} <= {t.get_text() for t in ax.get_legend().get_texts()}
    _close_all()


def test_potential_collision_points_come_from_the_plan() -> None:
    """Head-on on one line at 0.5 m/s each from 4 m apart: the plan meets at t = 4 s in the
    middle; drone 1 flies a 0.5 m sideways bump, so the flown pair never gets that close."""
    rec = straight_run("priority", vehicles=HEAD_ON, bumps={1: 0.5})
    plan = planned_positions(rec)
    k = int(np.argmin(np.abs(rec.t - 4.0)))
    np.testing.assert_allclose(plan[k], [[2.0, 0.0, 1.0], [2.0, 0.0, 1.0]], atol=1e-9)
    np.testing.assert_allclose(plan[-1], [HEAD_ON[0][5], HEAD_ON[1][5]])  # waits at target
    conflicts = potential_collisions(rec)
    assert len(conflicts) == 1
    c = conflicts[0]
    assert c["sysids"] == [1, 2]
    assert c["t"] == pytest.approx(4.0, abs=0.05)
    assert c["planned_distance_m"] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(c["point"], [2.0, 0.0, 1.0], atol=1e-6)
    assert c["flown_min_distance_m"] == pytest.approx(0.5, abs=0.02)
    assert potential_collisions(rec, radius=1e-3) == conflicts[:1]
    assert potential_collisions(straight_run(vehicles=[HEAD_ON[0]])) == []


def test_potential_collision_figure_has_one_zoomed_panel_per_point(
    classic: object, classic_figures: dict
) -> None:
    conflicts = potential_collisions(classic)
    assert len(conflicts) >= 2
    axes = classic_figures["potential_collisions"].axes
    assert len(axes) == len(conflicts)
    for n, (ax, c) in enumerate(zip(axes, conflicts, strict=True), start=1):
        a, b = c["sysids"]
        assert ax.get_title() == f"Potential collision {n}: {a}-{b} — classic"
        assert len(ax.lines) == 4  # flown track and planned route of each drone of the pair
        assert {line.get_label() for line in ax.lines if not line.get_label().startswith("_")} == {
            f"drone {a} · {classic.mission[a - 1]}",
            f"drone {b} · {classic.mission[b - 1]}",
        }
        assert np.mean(ax.get_xlim()) == pytest.approx(c["point"][0])
        assert np.mean(ax.get_ylim()) == pytest.approx(c["point"][1])
        assert [col.get_gid() for col in ax.collections].count("flown_at") == 2


def test_big_swarm_paths_give_the_same_answers(monkeypatch: pytest.MonkeyPatch) -> None:
    """The KD-tree paths used for big swarms agree with the all-pairs ones (forced here on a
    small random swarm with one drone unobserved for a while)."""
    rng = np.random.default_rng(7)
    vehicles = [
        (k + 1, "food", 3, 50.0, tuple(rng.uniform(0, 4, 3)), tuple(rng.uniform(0, 4, 3)), 0.5)
        for k in range(12)
    ]
    rec = straight_run(vehicles=vehicles, dt=0.1)
    rec.p[10:20, 3] = np.nan
    dense_nn = nearest_neighbour_distance(rec)
    dense_pc = potential_collisions(rec, radius=0.8)
    assert dense_pc  # the random plan has conflicts to compare
    monkeypatch.setattr(report_figures, "_NN_TREE_MIN_N", 1)
    monkeypatch.setattr(report_conflicts, "_DENSE_MAX_N", 1)
    np.testing.assert_allclose(nearest_neighbour_distance(rec), dense_nn)
    tree_pc = potential_collisions(rec, radius=0.8)
    assert [c["sysids"] for c in tree_pc] == [c["sysids"] for c in dense_pc]
    for a, b in zip(tree_pc, dense_pc, strict=True):
        assert a["t"] == b["t"]
        assert a["planned_distance_m"] == pytest.approx(b["planned_distance_m"])

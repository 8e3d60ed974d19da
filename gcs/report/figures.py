"""The paper's figures for one run (and the classic-vs-priority comparison), as matplotlib
figures built on the headless Agg backend.

Every function returns a ``Figure`` and draws only from a ``RunRecord`` plus the per-run
summary (``gcs.results.summary_schema``) and the close-approach events, so the same figures
come out of an offline simulation, a flight, or a log from another GCS. Conventions that tests
and readers rely on:

- path and time-series axes hold exactly one line per drone; start / target markers and close
  approaches are scatter collections with ``gid`` ``"starts"``, ``"targets"`` and
  ``"close_approaches"``; a potential-collision panel holds the pair's two flown tracks and
  two planned routes (the routes labelled with a leading "_", so legends skip them);
- a drone has the same colour in every figure (``drone_colour(sysid)``), and legends name
  sysid and mission.
"""

from __future__ import annotations

import colorsys
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: reports are made in CI and over SSH; set before pyplot

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from scipy.spatial import cKDTree

from gcs.report.conflicts import potential_collisions
from gcs.results.metrics import RunRecord

_TAB10 = plt.get_cmap("tab10").colors
_APPROACH_COLOUR = "black"  # no drone is black (tab10 has no black)
_COLLISION_COLOUR = "dimgray"  # not a drone colour (tab10 grey is lighter)
_NN_TREE_MIN_N = 100  # nearest neighbours from a KD-tree above this many drones
_APPROACH_LIMIT = 40  # label at most this many close approaches per axes (the rest: markers)


def drone_colour(sysid: int) -> tuple[float, float, float]:
    """A fixed colour per sysid, whatever the run or figure: tab10 for 1-10, then hues spread
    by the golden ratio so neighbouring sysids stay distinguishable."""
    if 1 <= sysid <= 10:
        return tuple(_TAB10[sysid - 1])
    hue = (sysid * 0.618033988749895) % 1.0
    return colorsys.hsv_to_rgb(hue, 0.75, 0.85)


def drone_label(sysid: int, mission: str) -> str:
    """Legend text: sysid and mission."""
    return f"drone {sysid} · {mission}" if mission else f"drone {sysid}"


_LEGEND_MAX_N = 60  # above this a per-drone legend is unreadable; the tables name the drones


def _legend(ax: Axes, n: int) -> None:
    """Per-drone legend: inside for small swarms, beside the plot for bigger ones, left out
    (with a note) for swarms too big to list."""
    if n <= 12:
        ax.legend(fontsize="small", loc="best")
    elif n <= _LEGEND_MAX_N:
        ax.legend(
            fontsize="xx-small",
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            ncol=-(-n // 30),
        )
    else:
        ax.figure.text(
            0.99,
            0.005,
            f"{n} drones: colour by sysid, see the tables",
            ha="right",
            va="bottom",
            fontsize="x-small",
        )


def _title(kind: str, record: RunRecord) -> str:
    return f"{kind} — {record.method}"


def _endpoints(record: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    """Planned start and target of every drone, (N, 3) each."""
    starts = np.array([r[0] for r in record.route], dtype=float).reshape(-1, 3)
    targets = np.array([r[-1] for r in record.route], dtype=float).reshape(-1, 3)
    return starts, targets


def _approach_points(approaches: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, list[str]]:
    pts = np.array([a["point"] for a in approaches], dtype=float).reshape(-1, 3)
    labels = [f"{a['sysids'][0]}-{a['sysids'][1]}" for a in approaches]
    return pts, labels


def _mark_approaches_2d(
    ax: Axes, approaches: Sequence[Mapping[str, Any]], dims: tuple[int, int]
) -> None:
    """Cross at every close approach, named by the pair (the paper's collision points)."""
    if not approaches:
        return
    pts, labels = _approach_points(approaches)
    a, b = dims
    ax.scatter(
        pts[:, a],
        pts[:, b],
        marker="x",
        s=60,
        color=_APPROACH_COLOUR,
        zorder=5,
        gid="close_approaches",
        label=f"close approach ({len(approaches)})",
    )
    for (x, y), text in list(zip(pts[:, [a, b]], labels, strict=True))[:_APPROACH_LIMIT]:
        ax.annotate(
            text,
            (x, y),
            xytext=(4, 4),
            textcoords="offset points",
            fontsize="x-small",
            color=_APPROACH_COLOUR,
        )


def fig_paths_3d(record: RunRecord, approaches: Sequence[Mapping[str, Any]] = ()) -> Figure:
    """3D flight paths, one line per drone (paper figs. 3 and 13)."""
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    for i, sysid in enumerate(record.sysid.tolist()):
        p = record.p[:, i]
        ax.plot(
            p[:, 0],
            p[:, 1],
            p[:, 2],
            color=drone_colour(sysid),
            label=drone_label(sysid, record.mission[i]),
        )
    starts, targets = _endpoints(record)
    colours = [drone_colour(s) for s in record.sysid.tolist()]
    ax.scatter(*starts.T, marker="o", color=colours, gid="starts")
    ax.scatter(*targets.T, marker="*", s=80, color=colours, gid="targets")
    if approaches:
        pts, labels = _approach_points(approaches)
        ax.scatter(
            *pts.T,
            marker="x",
            s=60,
            color=_APPROACH_COLOUR,
            gid="close_approaches",
            label=f"close approach ({len(approaches)})",
        )
        for pt, text in list(zip(pts, labels, strict=True))[:_APPROACH_LIMIT]:
            ax.text(*pt, f" {text}", fontsize="x-small", color=_APPROACH_COLOUR)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(_title("3D paths", record))
    _legend(ax, record.n)
    return fig


def fig_top_view(record: RunRecord, approaches: Sequence[Mapping[str, Any]] = ()) -> Figure:
    """Top view (x, y): the sideways avoidance (paper figs. 4 and 14)."""
    fig, ax = plt.subplots(figsize=(7, 6))
    _plan_view(ax, record, approaches, (0, 1))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(_title("Top view (x, y)", record))
    _legend(ax, record.n)
    fig.tight_layout()
    return fig


def _plan_view(
    ax: Axes, record: RunRecord, approaches: Sequence[Mapping[str, Any]], dims: tuple[int, int]
) -> None:
    a, b = dims
    for i, sysid in enumerate(record.sysid.tolist()):
        p = record.p[:, i]
        ax.plot(
            p[:, a], p[:, b], color=drone_colour(sysid), label=drone_label(sysid, record.mission[i])
        )
    starts, targets = _endpoints(record)
    colours = [drone_colour(s) for s in record.sysid.tolist()]
    ax.scatter(starts[:, a], starts[:, b], marker="o", color=colours, gid="starts")
    ax.scatter(targets[:, a], targets[:, b], marker="*", s=80, color=colours, gid="targets")
    _mark_approaches_2d(ax, approaches, dims)
    ax.grid(True, alpha=0.3)


def fig_side_views(record: RunRecord, approaches: Sequence[Mapping[str, Any]] = ()) -> Figure:
    """Side views (z, x) and (z, y): the vertical avoidance (paper figs. 15 and 16)."""
    fig, (ax_x, ax_y) = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    _plan_view(ax_x, record, approaches, (0, 2))
    ax_x.set_xlabel("x east (m)")
    ax_x.set_ylabel("z up (m)")
    ax_x.set_title(_title("Side view (z, x)", record))
    _plan_view(ax_y, record, approaches, (1, 2))
    ax_y.set_xlabel("y north (m)")
    ax_y.set_ylabel("z up (m)")
    ax_y.set_title(_title("Side view (z, y)", record))
    _legend(ax_y, record.n)
    fig.tight_layout()
    return fig


def _per_drone_lines(
    record: RunRecord, values: np.ndarray, kind: str, ylabel: str
) -> tuple[Figure, Axes]:
    """One line per drone of a (T, N) quantity against time, in the drone's colour."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, sysid in enumerate(record.sysid.tolist()):
        ax.plot(
            record.t,
            values[:, i],
            color=drone_colour(sysid),
            label=drone_label(sysid, record.mission[i]),
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(_title(kind, record))
    ax.grid(True, alpha=0.3)
    return fig, ax


def _time_series(record: RunRecord, values: np.ndarray, kind: str, ylabel: str) -> Figure:
    fig, ax = _per_drone_lines(record, values, kind, ylabel)
    _legend(ax, record.n)
    fig.tight_layout()
    return fig


def fig_altitude(record: RunRecord) -> Figure:
    """Altitude over time: who changed height to avoid (paper figs. 8 and 20)."""
    return _time_series(record, record.p[:, :, 2], "Altitude over time", "altitude z (m)")


def fig_speed(record: RunRecord) -> Figure:
    """Speed over time: slow-downs and speed-ups while avoiding (paper figs. 9 and 21)."""
    speed = np.linalg.norm(record.v, axis=2)
    return _time_series(record, speed, "Speed over time", "speed (m/s)")


def nearest_neighbour_distance(record: RunRecord) -> np.ndarray:
    """(T, N) distance from each drone to its nearest other drone (NaN if unobserved or
    alone), computed in time chunks so big swarms stay within memory."""
    t_count, n = record.p.shape[:2]
    out = np.full((t_count, n), np.nan)
    if n < 2:
        return out
    if n > _NN_TREE_MIN_N:  # big swarms: a KD-tree per sample instead of all pairs
        for k in range(t_count):
            ok = np.flatnonzero(np.all(np.isfinite(record.p[k]), axis=1))
            if ok.size >= 2:
                d, _ = cKDTree(record.p[k, ok]).query(record.p[k, ok], k=2)
                out[k, ok] = d[:, 1]
        return out
    chunk = max(1, 4_000_000 // (n * n))
    eye = np.eye(n, dtype=bool)
    for a in range(0, t_count, chunk):
        p = record.p[a : a + chunk]
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
        d[:, eye] = np.inf
        d = np.where(np.isnan(d), np.inf, d)  # an unobserved drone is nobody's neighbour
        best = d.min(axis=2)
        out[a : a + chunk] = np.where(np.isfinite(best), best, np.nan)
    return out


def fig_separation(record: RunRecord) -> Figure:
    """Each drone's distance to its nearest neighbour over time, against the safe and the
    collision distance (the paper shows none; a swarm flight is judged by it)."""
    fig, ax = _per_drone_lines(
        record,
        nearest_neighbour_distance(record),
        "Separation over time",
        "distance to nearest drone (m)",
    )
    if record.t.size:
        ax.hlines(
            [record.safe_distance_m, record.collision_distance_m],
            record.t[0],
            record.t[-1],
            colors=["black", _COLLISION_COLOUR],
            linestyles=["dashed", "dotted"],
            gid="thresholds",
            label=(
                f"safe {record.safe_distance_m:g} m, collision {record.collision_distance_m:g} m"
            ),
        )
    ax.set_ylim(bottom=0.0)
    _legend(ax, record.n)
    fig.tight_layout()
    return fig


def _paired_bars(
    ax: Axes,
    sysids: Sequence[int],
    first: Sequence[float],
    second: Sequence[float],
    labels: tuple[str, str],
) -> None:
    """Two bars per drone in the drone's colour: the first hatched and pale, the second solid."""
    x = np.arange(len(sysids))
    colours = [drone_colour(s) for s in sysids]
    w = 0.38
    ax.bar(
        x - w / 2,
        first,
        w,
        color=colours,
        alpha=0.45,
        hatch="//",
        edgecolor="black",
        linewidth=0.5,
        label=labels[0],
    )
    ax.bar(x + w / 2, second, w, color=colours, edgecolor="black", linewidth=0.5, label=labels[1])
    every = max(1, -(-len(sysids) // 25))  # at most ~25 tick labels
    ax.set_xticks(x[::every], [str(s) for s in sysids][::every], fontsize="small")
    ax.set_xlabel("drone (sysid)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize="small")


def _bar_width(n: int) -> float:
    """Figure width (inches) that leaves every drone's bars visible."""
    return float(min(30.0, max(11.0, 0.22 * n)))


def _column(vehicles: Sequence[Mapping[str, Any]], key: str) -> list[float]:
    return [float("nan") if v.get(key) is None else float(v[key]) for v in vehicles]


def fig_travel_bars(record: RunRecord, vehicles: Sequence[Mapping[str, Any]]) -> Figure:
    """Per drone: travel vs real time and travel vs real distance (paper figs. 11-12, 23-24)."""
    sysids = [int(v["sysid"]) for v in vehicles]
    fig, (ax_t, ax_d) = plt.subplots(1, 2, figsize=(_bar_width(len(sysids)), 4.5))
    _paired_bars(
        ax_t,
        sysids,
        _column(vehicles, "real_time_s"),
        _column(vehicles, "travel_time_s"),
        ("real time", "travel time"),
    )
    ax_t.set_ylabel("time (s)")
    ax_t.set_title(_title("Travel vs real time", record))
    _paired_bars(
        ax_d,
        sysids,
        _column(vehicles, "real_distance_m"),
        _column(vehicles, "travel_distance_m"),
        ("real distance", "travel distance"),
    )
    ax_d.set_ylabel("distance (m)")
    ax_d.set_title(_title("Travel vs real distance", record))
    fig.tight_layout()
    return fig


def fig_comparison(rows: Sequence[Mapping[str, Any]]) -> Figure:
    """Classic vs priority per drone: travel distance and travel time (paper figs. 25-26)."""
    sysids = [int(r["sysid"]) for r in rows]
    fig, (ax_d, ax_t) = plt.subplots(1, 2, figsize=(_bar_width(len(sysids)), 4.5))
    _paired_bars(
        ax_d,
        sysids,
        _column(rows, "classic_distance_m"),
        _column(rows, "priority_distance_m"),
        ("classic", "priority"),
    )
    x = np.arange(len(sysids))
    ax_d.hlines(
        _column(rows, "real_distance_m"),
        x - 0.45,
        x + 0.45,
        color="black",
        zorder=5,
        gid="real_distance",
        label="real distance",
    )
    ax_d.legend(fontsize="small")
    ax_d.set_ylabel("travel distance (m)")
    ax_d.set_title("Distance evaluation: classic vs priority")
    _paired_bars(
        ax_t,
        sysids,
        _column(rows, "classic_time_s"),
        _column(rows, "priority_time_s"),
        ("classic", "priority"),
    )
    ax_t.set_ylabel("travel time (s)")
    ax_t.set_title("Time evaluation: classic vs priority")
    fig.tight_layout()
    return fig


_MAX_CONFLICT_PANELS = 6


def fig_potential_collisions(record: RunRecord, conflicts: Sequence[Mapping[str, Any]]) -> Figure:
    """One zoomed top view per potential collision point (paper figs. 5-7 and 17-19): both
    drones' flown tracks (solid) against their planned routes (dashed), where the plan put
    them at the critical moment (hollow) and where they really were (filled)."""
    shown = list(conflicts)[:_MAX_CONFLICT_PANELS]
    cols = min(3, len(shown))
    rows = -(-len(shown) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.4 * rows), squeeze=False)
    half = max(0.75, 2.0 * record.safe_distance_m)
    index = {s: k for k, s in enumerate(record.sysid.tolist())}
    for n_panel, (ax, c) in enumerate(zip(axes.flat, shown, strict=False), start=1):
        k = int(np.argmin(np.abs(record.t - c["t"])))
        for sysid in c["sysids"]:
            i = index[int(sysid)]
            colour = drone_colour(int(sysid))
            label = drone_label(int(sysid), record.mission[i])
            ax.plot(record.p[:, i, 0], record.p[:, i, 1], color=colour, label=label)
            route = np.asarray(record.route[i], dtype=float)
            ax.plot(
                route[:, 0],
                route[:, 1],
                color=colour,
                linestyle="--",
                alpha=0.6,
                label=f"_planned route of drone {sysid}",  # "_": not in the legend
            )
            ax.scatter(*record.p[k, i, :2], s=50, color=colour, zorder=4, gid="flown_at")
        planned = np.asarray(c["point"], dtype=float)
        ax.scatter(*planned[:2], s=120, facecolors="none", edgecolors="black", gid="planned_at")
        flown = c.get("flown_min_distance_m")
        flown_txt = "–" if flown is None else f"{flown:.2f} m"
        ax.text(
            0.02,
            0.02,
            f"planned {c['planned_distance_m']:.2f} m at {c['t']:.1f} s\nflown min {flown_txt}",
            transform=ax.transAxes,
            fontsize="small",
            va="bottom",
        )
        ax.set_xlim(planned[0] - half, planned[0] + half)
        ax.set_ylim(planned[1] - half, planned[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        a, b = c["sysids"]
        ax.set_title(_title(f"Potential collision {n_panel}: {a}-{b}", record), fontsize="medium")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper right")
    for ax in list(axes.flat)[len(shown) :]:
        ax.remove()
    fig.tight_layout()
    return fig


def run_figures(
    record: RunRecord,
    vehicles: Sequence[Mapping[str, Any]],
    approaches: Sequence[Mapping[str, Any]] = (),
    conflicts: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Figure]:
    """Every per-run figure, keyed by a short name used for file names and HTML anchors;
    ``potential_collisions`` only when the plan has any (``gcs.report.conflicts``)."""
    figs = {
        "paths_3d": fig_paths_3d(record, approaches),
        "top_view": fig_top_view(record, approaches),
        "side_views": fig_side_views(record, approaches),
        "altitude": fig_altitude(record),
        "speed": fig_speed(record),
        "separation": fig_separation(record),
        "travel_bars": fig_travel_bars(record, vehicles),
    }
    if conflicts is None:
        conflicts = potential_collisions(record)
    if conflicts:
        figs["potential_collisions"] = fig_potential_collisions(record, conflicts)
    return figs

"""The evaluator's summary: rows grouped by family, size, method and filter, one table each family.

Per group: collisions (pairs, and runs with any), the distribution of each run's minimum
separation (min / 5th percentile / median), arrival rate, stalls, and per priority class the
mean delay (s beyond the planned time) and detour (% beyond the planned distance) of the
drones that arrived; the urgent class (rank 1) also with its 95th percentiles. Both can be
slightly negative: the flock's alignment speeds slow drones up, and intermediate waypoints
count as passed within ``waypoint_radius`` (corners are cut). "timed out" counts runs that hit
their limit with some drone still flying (not arrived but moving is a livelock, not a stall).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from rich import box
from rich.table import Table

Row = Mapping[str, Any]
GROUP_KEYS = ("family", "n", "method", "filter", "noise_m", "latency_ticks", "loss_p")
RANKS = (1, 2, 3)  # the paper's classes: 1 water (urgent), 2 medicine, 3 the rest
URGENT_RANK = 2  # ranks 1-2 keep their route: their p95 delay (% of the plan) and detour


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if values else None


def group_key(row: Row) -> tuple[Any, ...]:
    return (*(row[k] for k in GROUP_KEYS), tuple(sorted(row.get("law", {}).items())))


def summarize_group(rows: Sequence[Row]) -> dict[str, Any]:
    """Aggregate figures of runs sharing one group key."""
    seps = [float(r["min_separation_m"]) for r in rows if r["min_separation_m"] is not None]
    vehicles = [v for r in rows for v in r["vehicles"]]
    spans = [float(r["makespan_ratio"]) for r in rows if r.get("makespan_ratio") is not None]
    out: dict[str, Any] = {k: rows[0][k] for k in GROUP_KEYS}
    out.update(
        runs=len(rows),
        seeds=sorted({int(r["seed"]) for r in rows}),
        collisions=sum(int(r["collisions"]) for r in rows),
        collision_runs=sum(int(r["collisions"]) > 0 for r in rows),
        sep_min=min(seps) if seps else None,
        sep_p5=_pct(seps, 5),
        sep_median=_pct(seps, 50),
        arrival_rate=sum(v["arrived"] for v in vehicles) / max(1, len(vehicles)),
        stalls=sum(bool(v["stalled"]) for v in vehicles),
        timed_out=sum(bool(r["timed_out"]) for r in rows),
        makespan_mean=_mean(spans) if len(spans) == len(rows) else None,
        makespan_max=max(spans) if spans and len(spans) == len(rows) else None,
    )
    for rank in RANKS:
        mine = [v for v in vehicles if int(v["rank"]) == rank]
        done = [v for v in mine if v["arrived"]]
        delay = [float(v["delay_s"]) for v in done]
        detour = [float(v["detour_pct"]) for v in done]
        out[f"r{rank}_count"] = len(mine)
        out[f"r{rank}_delay_s"] = _mean(delay)
        out[f"r{rank}_detour_pct"] = _mean(detour)
        out[f"r{rank}_delay_p95_s"] = _pct(delay, 95)
        out[f"r{rank}_detour_p95_pct"] = _pct(detour, 95)
    urgent = [v for v in vehicles if int(v["rank"]) <= URGENT_RANK and v["arrived"]]
    out["urgent_delay_p95_pct"] = _pct([float(v["delay_pct"]) for v in urgent], 95)
    out["urgent_detour_p95_pct"] = _pct([float(v["detour_pct"]) for v in urgent], 95)
    return out


def summarize_rows(rows: Iterable[Row]) -> list[dict[str, Any]]:
    """One summary per group, sorted by family, size, method, filter."""
    groups: dict[tuple[Any, ...], list[Row]] = {}
    for r in rows:
        groups.setdefault(group_key(r), []).append(r)
    out = [summarize_group(g) for g in groups.values()]
    out.sort(key=lambda s: (s["family"], s["n"], s["method"], not s["filter"], s["noise_m"]))
    return out


def _f(x: Any, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{float(x):.{digits}f}"


def family_table(family: str, summaries: Sequence[Mapping[str, Any]]) -> Table:
    """The rich table of one family: a row per size x method x filter (x link model)."""
    table = Table(title=f"{family}", title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    for name, justify in (
        ("N", "right"),
        ("method", "left"),
        ("filter", "left"),
        ("link", "left"),
        ("runs", "right"),
        ("coll\npairs/runs", "right"),
        ("min sep m\nmin/p5/med", "right"),
        ("arrived", "right"),
        ("stalls", "right"),
        ("timed\nout", "right"),
        ("makespan x\nmean/max", "right"),
        ("delay s\nr1/r2/r3", "right"),
        ("detour %\nr1/r2/r3", "right"),
        ("[bold]urgent p95[/]\ndelay s/detour %", "right"),
    ):
        table.add_column(name, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for s in summaries:
        link = "ideal"
        if s["noise_m"] or s["latency_ticks"] or s["loss_p"]:
            link = f"σ{s['noise_m']:g} d{s['latency_ticks']} p{s['loss_p']:g}"
        coll = f"{s['collisions']}/{s['collision_runs']}"
        table.add_row(
            str(s["n"]),
            s["method"],
            "on" if s["filter"] else "off",
            link,
            str(s["runs"]),
            f"[red]{coll}[/]" if s["collisions"] else coll,
            f"{_f(s['sep_min'])}/{_f(s['sep_p5'])}/{_f(s['sep_median'])}",
            f"{100 * s['arrival_rate']:.1f}%",
            str(s["stalls"]),
            str(s["timed_out"]),
            f"{_f(s['makespan_mean'])}/{_f(s['makespan_max'])}",
            "/".join(_f(s[f"r{k}_delay_s"], 1) for k in RANKS),
            "/".join(_f(s[f"r{k}_detour_pct"], 1) for k in RANKS),
            f"[bold]{_f(s['r1_delay_p95_s'], 1)}/{_f(s['r1_detour_p95_pct'], 1)}[/]",
        )
    return table


def tables(summaries: Sequence[Mapping[str, Any]]) -> list[Table]:
    """One table per family, in first-seen order."""
    fams: dict[str, list[Mapping[str, Any]]] = {}
    for s in summaries:
        fams.setdefault(str(s["family"]), []).append(s)
    return [family_table(f, rows) for f, rows in fams.items()]

"""Reports people look at: the paper's figures and tables for any run.

``write_report(records, out_dir)`` turns ``RunRecord``s keyed by method name (``"classic"``,
``"priority"``, or any label) into PNG files plus one self-contained ``report.html`` and returns
the HTML path; ``gcs simulate --plots`` and ``gcs demo --plots`` call it.

``gcs report RUN`` reads what a flight left behind. RUN is either a single ``.tlog`` (from this
GCS or any other MAVLink GCS) or a run directory laid out as::

    runs/<timestamp>/
        <method>.tlog      one telemetry log per flown method: classic.tlog, priority.tlog
        summary.json       optional (gcs.results.summary_schema): mission names, ranks and planned
                           speeds only (never its metrics); an optional "scenario_path" field
                           names the scenario file, whose routes and origin are then used

A run directory holding a single ``.tlog`` of another name is labelled with the one method in
``summary.json`` if there is exactly one, else with the file's stem. Metrics always come from
the logs' GLOBAL_POSITION_INT (``gcs.results.tlog.read_tlog``), never from the flight's bookkeeping.
The report directory gets ``<method>_<figure>.png``, ``comparison.png`` (both methods present),
``report.html`` and ``report_summary.json`` (the metrics shown).
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from gcs.report.compare import comparison_rows
from gcs.report.conflicts import potential_collisions
from gcs.report.figures import fig_comparison, plt, run_figures
from gcs.report.html import Section, Table, fmt, render
from gcs.results import metrics
from gcs.results.jsonable import jsonable
from gcs.results.metrics import RunRecord
from gcs.results.tlog import TlogError, read_tlog
from gcs.scenario.errors import ScenarioError
from gcs.scenario.loading import load_scenario
from gcs.scenario.model import Scenario

HTML_NAME = "report.html"
# the metrics behind the page; not "summary.json", which is the flight's own record when
# --plots points into a run directory
REPORT_SUMMARY_NAME = "report_summary.json"
_DPI = 100


class ReportError(ValueError):
    """Bad report input: a missing run, no telemetry log in it, a malformed summary.json."""


def close_approach_events(record: RunRecord) -> list[dict[str, Any]]:
    """Episodes below the safe distance (``gcs.results.metrics.close_approaches``) as dicts: ``t``,
    ``sysids`` [a, b], ``distance_m``, ``point`` [x, y, z] at the closest moment."""
    return [c.as_dict() for c in metrics.close_approaches(record)]


# ------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------

_FIGURE_CAPTIONS = {
    "paths_3d": "3D paths",
    "top_view": "Top view (x, y)",
    "side_views": "Side views (z, x) and (z, y)",
    "altitude": "Altitude over time",
    "speed": "Speed over time",
    "separation": "Distance to the nearest drone over time (safe and collision distance)",
    "travel_bars": "Travel vs real time and travel vs real distance per drone",
    "potential_collisions": "Potential collision points: where the plan puts two drones "
    "closer than the safe distance, and how they were flown past",
}


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    plt.close(fig)
    return buf.getvalue()


def _vehicle_table(method: str, summary: Mapping[str, Any]) -> Table:
    rows = [
        [
            fmt(v.get("sysid")),
            fmt(v.get("mission") or ""),
            fmt(v.get("priority_rank")),
            fmt(v.get("battery_start"), 0),
            fmt(v.get("battery_end"), 0),
            fmt(v.get("real_distance_m"), 3),
            fmt(v.get("travel_distance_m"), 3),
            fmt(v.get("real_time_s")),
            fmt(v.get("travel_time_s")),
            fmt(v.get("avoids")),
            fmt(v.get("arrived")),
        ]
        for v in summary["vehicles"]
    ]
    headers = [
        "drone",
        "mission",
        "rank",
        "battery start %",
        "battery end %",
        "real dist (m)",
        "travel dist (m)",
        "real time (s)",
        "travel time (s)",
        "avoids",
        "arrived",
    ]
    return Table(f"{method}: per-drone results", headers, rows)


def _approach_table(method: str, events: Sequence[Mapping[str, Any]]) -> Table:
    rows = [
        [
            fmt(e["t"]),
            f"{e['sysids'][0]}-{e['sysids'][1]}",
            fmt(e["distance_m"], 3),
            ", ".join(fmt(float(c)) for c in e["point"]),
        ]
        for e in events
    ]
    if not rows:
        rows = [["–", "none", "–", "–"]]
    headers = ["time (s)", "pair", "distance (m)", "point x, y, z (m)"]
    return Table(f"{method}: close approaches below the safe distance", headers, rows)


def _potential_table(method: str, conflicts: Sequence[Mapping[str, Any]]) -> Table:
    rows = [
        [
            fmt(c["t"]),
            f"{c['sysids'][0]}-{c['sysids'][1]}",
            fmt(c["planned_distance_m"], 3),
            fmt(c["flown_min_distance_m"], 3),
            ", ".join(fmt(float(v)) for v in c["point"]),
        ]
        for c in conflicts
    ] or [["–", "none", "–", "–", "–"]]
    headers = ["planned time (s)", "pair", "planned dist (m)", "flown min (m)", "point x, y, z"]
    return Table(
        f"{method}: potential collision points (planned routes at cruise speed, no avoidance)",
        headers,
        rows,
    )


def _comparison_table(rows: Sequence[Mapping[str, Any]]) -> Table:
    body = [
        [
            fmt(r["sysid"]),
            fmt(r["mission"]),
            fmt(r["real_distance_m"], 3),
            fmt(r["classic_distance_m"], 3),
            fmt(r["priority_distance_m"], 3),
            fmt(r["distance_saved_m"], 3),
            fmt(r["classic_time_s"]),
            fmt(r["priority_time_s"]),
            fmt(r["time_saved_s"]),
        ]
        for r in rows
    ]

    def total(key: str) -> float | None:
        vals = [r[key] for r in rows]
        return None if any(v is None for v in vals) else float(sum(vals))

    body.append(
        [
            "total",
            "",
            fmt(total("real_distance_m"), 3),
            fmt(total("classic_distance_m"), 3),
            fmt(total("priority_distance_m"), 3),
            fmt(total("distance_saved_m"), 3),
            fmt(total("classic_time_s")),
            fmt(total("priority_time_s")),
            fmt(total("time_saved_s")),
        ]
    )
    headers = [
        "drone",
        "mission",
        "real dist (m)",
        "classic dist (m)",
        "priority dist (m)",
        "distance saved (m)",
        "classic time (s)",
        "priority time (s)",
        "time saved (s)",
    ]
    return Table("Classic vs priority: distance and time saved by priority", headers, body)


def _run_notes(record: RunRecord, summary: Mapping[str, Any]) -> list[str]:
    notes = [
        f"scenario {record.scenario}; {record.n} drones; duration {fmt(summary.get('duration_s'))}"
        f" s; minimum separation {fmt(summary.get('min_separation_m'), 3)} m; collisions "
        f"(closer than {record.collision_distance_m:g} m): {summary.get('collisions')}; safe "
        f"distance {record.safe_distance_m:g} m."
    ]
    tlog = record.extra.get("tlog_stats")  # set by gcs.results.tlog.read_tlog
    if isinstance(tlog, dict):
        notes.append(
            f"from telemetry log {record.extra.get('source')}: {tlog['records']} records, "
            f"{tlog['bad']} corrupt (skipped), truncated tail {tlog['truncated_tail_bytes']} "
            f"bytes; time base {record.extra.get('time_base')}; first "
            f"{fmt(record.extra.get('trimmed_s'))} s before departure left out."
        )
    return notes


def write_report(
    records: dict[str, RunRecord], out_dir: str | Path, *, notes: Sequence[str] = ()
) -> Path:
    """Figures (PNG) and one self-contained HTML page for runs keyed by method name.

    Per method: 3D paths, top view, side views, altitude, speed and nearest-neighbour
    separation over time, travel vs real bars, potential collision points of the plan, with
    close approaches marked on the path plots; tables of drones, potential collision points
    and close approaches; plus the classic-vs-priority comparison when both are present.
    ``notes`` are shown at the top of the page. Returns the path of the HTML page.
    """
    if not records:
        raise ReportError("no runs to report")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sections = []
    summaries = {}
    for method, record in records.items():
        summary = metrics.summarize(record)
        summaries[method] = summary
        events = close_approach_events(record)
        section = Section(title=f"Method: {method}", anchor=f"method-{method}")
        section.notes = _run_notes(record, summary)
        conflicts = potential_collisions(record)
        section.tables = [
            _vehicle_table(method, summary),
            _potential_table(method, conflicts),
            _approach_table(method, events),
        ]
        for key, fig in run_figures(record, summary["vehicles"], events, conflicts).items():
            png = _png(fig)
            name = f"{method}_{key}.png"
            (out / name).write_bytes(png)
            section.figures.append((f"{method}_{key}", f"{method}: {_FIGURE_CAPTIONS[key]}", png))
        sections.append(section)
    if "classic" in summaries and "priority" in summaries:
        rows = comparison_rows(summaries["classic"]["vehicles"], summaries["priority"]["vehicles"])
        section = Section(title="Classic vs priority", anchor="comparison")
        section.tables = [_comparison_table(rows)]
        png = _png(fig_comparison(rows))
        (out / "comparison.png").write_bytes(png)
        section.figures.append(("comparison", "Classic vs priority: distance and time", png))
        sections.append(section)
    scenario = next(iter(records.values())).scenario
    meta = {
        "methods": ", ".join(records),
        "generated": datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
    }
    meta.update({f"note {k}": note for k, note in enumerate(notes, start=1)})
    page = render(f"Swarm GCS report — {scenario}", sections, meta)
    html_path = out / HTML_NAME
    html_path.write_text(page, encoding="utf-8")
    (out / REPORT_SUMMARY_NAME).write_text(
        json.dumps(jsonable({"scenario": scenario, "runs": summaries}), indent=2, allow_nan=False),
        encoding="utf-8",
    )
    return html_path


# ------------------------------------------------------------------------------------------
# Reading a run back
# ------------------------------------------------------------------------------------------


def _read_summary(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: line {e.lineno}: not valid JSON ({e.msg})") from None
    except OSError as e:
        raise ReportError(f"{path}: {e.strerror}") from None
    if not isinstance(data, dict) or not isinstance(data.get("runs", {}), dict):
        raise ReportError(f"{path}: field 'runs': expected an object keyed by method")
    return data


def _apply_summary_labels(record: RunRecord, run: Mapping[str, Any]) -> None:
    """Mission names, ranks and cruise speeds the log cannot carry, taken from summary.json."""
    by_sysid = {}
    for v in run.get("vehicles", []):
        if isinstance(v, Mapping) and "sysid" in v:
            by_sysid[int(v["sysid"])] = v
    for i, sysid in enumerate(record.sysid.tolist()):
        v = by_sysid.get(int(sysid))
        if v is None:
            continue
        if not record.mission[i] and v.get("mission"):
            record.mission[i] = str(v["mission"])
        if record.priority_rank[i] == 0 and v.get("priority_rank") is not None:
            record.priority_rank[i] = int(v["priority_rank"])
        real_d, real_t = v.get("real_distance_m"), v.get("real_time_s")
        if "scenario_cruise" not in record.extra and real_d and real_t:
            record.cruise_speed[i] = float(real_d) / float(real_t)


def _scenario_from_summary(run_dir: Path, ref: str) -> Scenario | None:
    """The scenario a run's summary.json points to (relative to the run or the cwd), if it
    still loads; None otherwise (the report then relies on the log alone)."""
    for candidate in (run_dir / ref, Path(ref)):
        if candidate.exists():
            try:
                return load_scenario(candidate)
            except ScenarioError:
                return None
    return None


def load_run(
    path: str | Path, scenario: Scenario | None = None, skipped: list[str] | None = None
) -> dict[str, RunRecord]:
    """RunRecords keyed by method from a run directory or a single .tlog (see module doc).

    In a directory, a log with nothing to analyse (e.g. a run killed before takeoff) is left
    out and its one-line reason appended to ``skipped``, as long as another log is usable."""
    p = Path(path)
    if not p.exists():
        raise ReportError(f"{p}: no such file or directory")
    if p.is_dir():
        tlogs = sorted(p.glob("*.tlog"))
        if not tlogs:
            raise ReportError(f"{p}: no .tlog file in this run directory")
        summary_path = p / "summary.json"
        summary = _read_summary(summary_path) if summary_path.exists() else {}
    else:
        tlogs, summary = [p], {}
    runs = summary.get("runs", {}) if summary else {}
    if scenario is None and summary.get("scenario_path"):
        scenario = _scenario_from_summary(p, str(summary["scenario_path"]))
    records = {}
    errors = []
    for tlog in tlogs:
        method = tlog.stem
        if len(tlogs) == 1 and method not in runs and len(runs) == 1:
            method = next(iter(runs))
        try:
            record = read_tlog(tlog, scenario=scenario, method=method)
        except TlogError as e:
            errors.append(str(e))
            continue
        if scenario is not None:
            record.extra["scenario_cruise"] = True
        elif summary.get("scenario"):
            record.scenario = str(summary["scenario"])
        if method in runs:
            _apply_summary_labels(record, runs[method])
        records[method] = record
    if not records:
        raise ReportError(errors[0])
    if skipped is not None:
        skipped.extend(f"left out: {e}" for e in errors)
    return records


def report_run(
    run: str | Path, out_dir: str | Path | None = None, scenario: Scenario | None = None
) -> Path:
    """``gcs report``: read a run (directory or .tlog) and write its report; HTML path back."""
    skipped: list[str] = []
    records = load_run(run, scenario=scenario, skipped=skipped)
    p = Path(run)
    default = p / "report" if p.is_dir() else p.with_name(f"{p.stem}_report")
    return write_report(records, out_dir if out_dir is not None else default, notes=skipped)

"""Live terminal view of a flight (rich ``Live``): one row per vehicle, redrawn often.

The flight hands over its ``FlightFrame`` (``LiveView.show``); this module never touches MAVLink
or the controller, so a slow terminal cannot stall a tick (the redraw is rate-limited and rich's
own refresh thread is off). With ``--json`` or a stdout that is not a terminal the view is a
no-op, so machine-readable output stays clean.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from gcs.swarm.frame import FlightFrame


@dataclass(frozen=True)
class VehicleRow:
    """What the operator sees about one vehicle at one instant."""

    sysid: int
    mission: str
    mode: str
    armed: bool
    battery_pct: float
    priority_rank: int
    yielding_to: tuple[int, ...]  # sysids this vehicle currently gives way to
    distance_to_target_m: float
    speed_mps: float
    link_quality_pct: float  # received / expected packets, 100 = nothing lost
    progress: float  # 0..1 along the planned route
    status: str  # "flying", "arrived", "lost", "landed", ...


def _fmt(value: float, spec: str, unknown: str = "-") -> str:
    return unknown if value != value else format(value, spec)  # NaN check


class LiveView:
    """Rate-limited rich table of the swarm; disabled (a no-op) when ``enabled`` is False."""

    def __init__(
        self,
        title: str,
        enabled: bool | None = None,
        console: Console | None = None,
        max_fps: float = 4.0,
    ) -> None:
        if enabled is None:
            enabled = sys.stdout.isatty()
        self.enabled = enabled
        self.title = title
        self._console = console or Console(stderr=False)
        self._min_interval = 1.0 / max_fps
        self._last_draw = -1e9
        self._live: Live | None = None

    def __enter__(self) -> LiveView:
        if self.enabled:
            self._live = Live(
                Text(f"{self.title}: connecting…"),
                console=self._console,
                auto_refresh=False,
                transient=True,
            )
            self._live.__enter__()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._live is not None:
            self._live.__exit__(exc_type, exc, tb)
            self._live = None

    def message(self, text: str) -> None:
        """A one-line status (bring-up phase, warnings) shown above the table."""
        if self._live is not None:
            self._live.update(Text(f"{self.title}: {text}"), refresh=True)

    def due(self) -> bool:
        """True when a redraw would be shown now (lets callers skip building rows)."""
        return self._live is not None and time.monotonic() - self._last_draw >= self._min_interval

    def show(self, frame: FlightFrame) -> None:
        """Redraw from a flight's frame (``gcs.swarm.frame``), rate-limited as ``update``."""
        if self._live is None:
            return
        self.update(frame.t, rows_of(frame), frame.late_ticks)

    def update(
        self,
        t_s: float,
        rows: Sequence[VehicleRow],
        late_ticks: int = 0,
        force: bool = False,
    ) -> None:
        """Redraw with the latest snapshot, at most ``max_fps`` times per wall second."""
        if self._live is None:
            return
        now = time.monotonic()
        if not force and now - self._last_draw < self._min_interval:
            return
        self._last_draw = now
        self._live.update(render_table(self.title, t_s, rows, late_ticks), refresh=True)


def rows_of(frame: FlightFrame) -> list[VehicleRow]:
    """One table row per vehicle of a flight's frame."""
    yields = frame.yielding_to()
    return [
        VehicleRow(
            sysid=int(frame.sysid[i]),
            mission=frame.mission[i],
            mode=frame.mode[i],
            armed=bool(frame.armed[i]),
            battery_pct=float(frame.battery[i]),
            priority_rank=int(frame.rank[i]),
            yielding_to=yields[i] if frame.flying else (),
            distance_to_target_m=float(frame.distance_to_target_m[i]),
            speed_mps=float(np.linalg.norm(frame.v[i])),
            link_quality_pct=float(frame.link_pct[i]),
            progress=float(frame.progress[i]),
            status=frame.phase[i],
        )
        for i in range(len(frame.sysid))
    ]


def render_table(title: str, t_s: float, rows: Sequence[VehicleRow], late_ticks: int) -> Group:
    """The swarm table plus an overall arrival bar (separate so tests can render it)."""
    table = Table(
        title=f"{title} — t = {t_s:6.1f} s, late ticks {late_ticks}",
        expand=False,
        padding=(0, 1),
        pad_edge=False,
    )
    for name, justify in (
        ("id", "right"),
        ("mission", "left"),
        ("status", "left"),
        ("mode", "left"),
        ("arm", "center"),
        ("bat%", "right"),
        ("rank", "right"),
        ("yields to", "left"),
        ("tgt m", "right"),
        ("m/s", "right"),
        ("link%", "right"),
        ("progress", "left"),
    ):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for r in rows:
        status_style = {"lost": "bold red", "arrived": "green", "landed": "green"}.get(r.status, "")
        table.add_row(
            str(r.sysid),
            r.mission,
            Text(r.status, style=status_style),
            r.mode,
            "yes" if r.armed else "no",
            _fmt(r.battery_pct, ".0f"),
            str(r.priority_rank),
            ",".join(str(s) for s in r.yielding_to) or "-",
            _fmt(r.distance_to_target_m, ".2f"),
            _fmt(r.speed_mps, ".2f"),
            _fmt(r.link_quality_pct, ".0f"),
            ProgressBar(total=1.0, completed=max(0.0, min(1.0, r.progress)), width=10),
        )
    done = sum(1 for r in rows if r.status in ("arrived", "landed"))
    overall = Table.grid(padding=(0, 1))
    overall.add_row(
        Text(f"arrived {done}/{len(rows)}"),
        ProgressBar(total=max(1, len(rows)), completed=done, width=40),
    )
    return Group(table, overall)

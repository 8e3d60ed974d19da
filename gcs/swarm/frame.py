"""What a flight shows the outside: one typed frame of the whole swarm, and the interfaces of
the views that read it (the terminal table, the web map).

Why: a view that reads a flight's own attributes breaks whenever the flight changes inside.
The flight builds a ``FlightFrame`` on request (between two ticks, in its own asyncio loop,
so a frame is never half a tick); views get that and the few controls of ``ObservedFlight``,
nothing else, and the flight never imports a view.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from gcs.control import LawConfig
    from gcs.scenario.model import Scenario


@dataclass(frozen=True)
class FlightFrame:
    """The whole swarm at one instant (rows follow the scenario's vehicle order)."""

    t: float  # flight seconds (0 before the flight starts)
    p: NDArray[np.float64]  # (N, 3) shared ENU metres; NaN unknown
    v: NDArray[np.float64]  # (N, 3) ENU m/s
    phase: Sequence[str]  # "flying", "lost", ...
    mode: Sequence[str]  # the autopilot's mode name
    battery: NDArray[np.float64]  # (N,) percent; NaN unknown
    link_pct: NDArray[np.float64]  # (N,) packets received / expected; NaN unknown
    armed: NDArray[np.bool_]
    order: NDArray[np.int64]  # (N,) place in the priority order, 0 = most urgent
    yields: NDArray[np.intp]  # (M, 2) rows (i, j): vehicle i gives way to vehicle j
    filter_active: NDArray[np.bool_] | None = None  # separation filter bent the command
    hard: NDArray[np.bool_] | None = None  # hard bubble active
    failsafe: NDArray[np.bool_] | None = None  # the autopilot reports a failsafe state
    lost: NDArray[np.bool_] | None = None
    late_ticks: int = 0
    method: str = ""
    flying: bool = False
    sysid: Sequence[int] = ()
    mission: Sequence[str] = ()
    rank: Sequence[int] = ()  # each vehicle's mission rank (1 = most urgent)
    distance_to_target_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    progress: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))  # 0..1

    def yielding_to(self) -> list[tuple[int, ...]]:
        """Per vehicle, the sysids it gives way to now (one pass over ``yields``)."""
        out: list[tuple[int, ...]] = [()] * len(self.sysid)
        for a, j in self.yields.tolist():
            out[a] = (*out[a], int(self.sysid[j]))
        return out


class FlightView(Protocol):
    """A view the flight drives (the terminal table): told the phase, shown frames."""

    enabled: bool

    def message(self, text: str) -> None: ...

    def due(self) -> bool:
        """True when a frame would be shown now (the flight builds none otherwise)."""
        ...

    def show(self, frame: FlightFrame) -> None: ...


class ObservedFlight(Protocol):
    """What an observer (the web map) may read of a flight, and ask of it."""

    scenario: Scenario
    method: str
    law: LawConfig

    @property
    def stopping(self) -> bool: ...

    def frame(self) -> FlightFrame: ...

    def track(self, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """Vehicle ``i``'s recorded times, positions and yielding flags so far."""
        ...

    def request_stop(self, then: str | None = None) -> None: ...

    def request_priority_reload(self) -> None: ...

    def note(self, text: str) -> None: ...


class FlightObserver(Protocol):
    """Told once, when a flight is made, which flight to watch."""

    def attach(self, flight: ObservedFlight) -> None: ...

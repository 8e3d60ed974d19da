# no "from __future__ import annotations": TypedDict must see NotRequired at runtime
"""The layout of what a run reports: ``--json`` on stdout and ``summary.json`` in a run folder.

This module is the contract: the code that writes these objects is annotated with these
types, the help texts point here, and a test reads real output against it. Every number is
in SI units (metres, seconds, percent); a value that could not be measured is ``null``.

``gcs simulate --json`` / ``gcs fly --json`` / ``gcs demo --json`` print one ``Summary``;
``gcs fly`` and ``gcs demo`` write one ``SummaryFile`` to ``<run folder>/summary.json``.
"""

from typing import Any, NotRequired, TypedDict


class VehicleSummary(TypedDict):
    """One vehicle of one run (the paper's table row)."""

    sysid: int
    mission: str
    priority_rank: int  # 1 = most urgent mission type
    battery_start: float | None  # percent
    battery_end: float | None
    real_distance_m: float  # the planned route's length
    travel_distance_m: float  # flown, up to arrival (the whole path if it never arrived)
    real_time_s: float  # route length / cruise speed
    travel_time_s: float | None  # time of arrival from the run's start; None: never arrived
    avoids: int | None  # control ticks it spent giving way (None: not recorded)
    arrived: bool
    vehicle_clock: NotRequired[dict[str, Any]]  # live runs: the autopilot's own timing
    end: NotRequired[dict[str, Any]]  # live runs: the vehicle's state when the run ended


class RunSummary(TypedDict):
    """One method's run over the whole swarm."""

    vehicles: list[VehicleSummary]
    min_separation_m: float | None  # smallest distance between any two vehicles
    collisions: int  # vehicle pairs that ever came closer than the collision distance
    duration_s: float  # time span of the record


class Summary(TypedDict):
    """What ``--json`` prints: the scenario and one run per method flown."""

    scenario: str
    runs: dict[str, RunSummary]  # method ("classic", "priority") -> its run


class FlightFacts(TypedDict):
    """How a live flight went, beside its metrics (``summary.json``'s ``flights``)."""

    tlog: str  # the MAVLink telemetry log of this method's flight
    ticks: int
    late_ticks: int  # control ticks that started later than one period
    tick_ms_p50: float | None
    tick_ms_p99: float | None
    lost: list[int]  # sysids whose link was lost at some point
    fenced: list[int]  # sysids that left the geofence
    stopped: bool  # the operator stopped the flight
    timed_out: bool  # the flight's time budget ran out
    error: str | None  # why the flight failed, if it did
    end_states: list[dict[str, Any]]  # per vehicle: phase, armed, mode at the end
    events: list[str]  # every operator message of the flight, in order
    flight_phase: dict[str, Any] | None  # tick times, CPU, setpoint rate while flying
    velocity_trim_mps: dict[str, list[float]] | None  # sysid -> velocity-estimate bias (E, N)


class SummaryFile(Summary):
    """``<run folder>/summary.json``: the ``Summary`` plus the flights and the scenario."""

    flights: dict[str, FlightFacts]  # method -> its flight
    scenario_path: NotRequired[str]  # absolute path of the scenario flown


__all__ = ["FlightFacts", "RunSummary", "Summary", "SummaryFile", "VehicleSummary"]

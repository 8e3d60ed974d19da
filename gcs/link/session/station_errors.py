"""What the station's requests raise or report: a refused command, a failed mission transfer
or sequence, a vehicle that never showed up, and a verified upload."""

from __future__ import annotations

from dataclasses import dataclass

from gcs.link.protocol.command import CommandOutcome
from gcs.scenario.mission_items import MissionItem


class CommandError(RuntimeError):
    """A command the vehicle refused or never acknowledged (message says which and why)."""

    def __init__(self, outcome: CommandOutcome, cause: str = "") -> None:
        super().__init__(outcome.describe() + (f"; {cause}" if cause else ""))
        self.outcome = outcome


class MissionError(RuntimeError):
    """A mission upload/download that failed, or a read-back that differs."""


class SequenceError(RuntimeError):
    """A mode/arm/takeoff sequence that did not complete."""


class NoVehicleError(TimeoutError):
    """No (matching) vehicle heartbeat within the timeout."""


@dataclass
class UploadReport:
    """What ``upload_and_verify`` did."""

    uploaded: list[MissionItem]
    read_back: list[MissionItem]
    differences: list[str]
    resends: int

    @property
    def equal(self) -> bool:
        return not self.differences

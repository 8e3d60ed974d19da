"""Command protocol, client side, sans-IO: COMMAND_LONG / COMMAND_INT -> COMMAND_ACK.

One ``CommandTransaction`` per command. Feed it received messages and the time; it returns the
messages to send (the first attempt, retries with ``confirmation`` incremented) and finishes
with a ``CommandOutcome``. ACKs are matched on command id and sender; an IN_PROGRESS result
stops the retries and extends the wait, as the MAVLink command protocol asks.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

DEFAULT_TIMEOUT_S = 1.0
DEFAULT_RETRIES = 4  # attempts = 1 + retries
DEFAULT_IN_PROGRESS_TIMEOUT_S = 5.0


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD({command})"


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT({result})"


@dataclass(frozen=True)
class CommandRequest:
    """What to send. ``params`` are param1..param7; for COMMAND_INT, 5 and 6 are x and y."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    target_system: int
    target_component: int = 0
    use_int: bool = False
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

    @staticmethod
    def make(
        command: int,
        *params: float,
        target_system: int,
        target_component: int = 0,
        use_int: bool = False,
        frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ) -> CommandRequest:
        """Build a request from up to seven params (the rest are 0)."""
        if len(params) > 7:
            raise ValueError("a MAVLink command has at most 7 params")
        padded = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        return CommandRequest(command, padded, target_system, target_component, use_int, frame)  # type: ignore[arg-type]

    @property
    def name(self) -> str:
        return command_name(self.command)

    def message(self, confirmation: int) -> Any:
        p = self.params
        if self.use_int:
            return mavlink.MAVLink_command_int_message(
                self.target_system,
                self.target_component,
                self.frame,
                self.command,
                0,  # current: unused
                0,  # autocontinue: unused
                p[0],
                p[1],
                p[2],
                p[3],
                int(p[4]),
                int(p[5]),
                p[6],
            )
        return mavlink.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            self.command,
            confirmation & 0xFF,
            *p,
        )


class CommandStatus(StrEnum):
    PENDING = "pending"
    IN_PROGRESS = "in_progress"
    ACCEPTED = "accepted"
    REFUSED = "refused"  # a final ACK other than ACCEPTED
    TIMED_OUT = "timed_out"


@dataclass(frozen=True)
class CommandOutcome:
    """How a command ended."""

    request: CommandRequest
    status: CommandStatus
    result: int | None  # MAV_RESULT of the final ACK; None when it timed out
    attempts: int
    progress: int | None = None  # last IN_PROGRESS percentage, if any
    result_param2: int = 0

    @property
    def ok(self) -> bool:
        return self.status is CommandStatus.ACCEPTED

    def describe(self) -> str:
        """One line for logs and error messages."""
        who = f"vehicle {self.request.target_system}"
        if self.status is CommandStatus.ACCEPTED:
            return f"{who}: {self.request.name} accepted after {self.attempts} attempt(s)"
        if self.status is CommandStatus.TIMED_OUT:
            return f"{who}: {self.request.name} got no ACK after {self.attempts} attempt(s)"
        assert self.result is not None
        return (
            f"{who}: {self.request.name} refused with {result_name(self.result)} "
            f"(result {self.result}) after {self.attempts} attempt(s)"
        )


class CommandTransaction:
    """Send one command until a final ACK arrives or the retries run out."""

    def __init__(
        self,
        request: CommandRequest,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        in_progress_timeout_s: float = DEFAULT_IN_PROGRESS_TIMEOUT_S,
        own_system: int | None = None,
        own_component: int | None = None,
    ) -> None:
        self.request = request
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self.own_system = own_system
        self.own_component = own_component
        self.status = CommandStatus.PENDING
        self.attempts = 0
        self.deadline: float | None = None
        self.outcome: CommandOutcome | None = None
        self._progress: int | None = None

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def start(self, now: float) -> list[Any]:
        """The first attempt."""
        if self.attempts:
            raise RuntimeError("transaction already started")
        return self._send(now)

    def _send(self, now: float) -> list[Any]:
        self.attempts += 1
        self.deadline = now + self.timeout_s
        return [self.request.message(confirmation=self.attempts - 1)]

    def matches(self, msg: Any) -> bool:
        """Is ``msg`` the ACK for this command (right command, sender and addressee)?"""
        if msg.get_type() != "COMMAND_ACK" or msg.command != self.request.command:
            return False
        if self.request.target_system and msg.get_srcSystem() != self.request.target_system:
            return False
        tc = self.request.target_component
        if tc and msg.get_srcComponent() != tc:
            return False
        # MAVLink 2 extension fields: when filled in they must name us
        ts = getattr(msg, "target_system", 0) or 0
        if ts and self.own_system is not None and ts != self.own_system:
            return False
        tcomp = getattr(msg, "target_component", 0) or 0
        return not (tcomp and self.own_component is not None and tcomp != self.own_component)

    def receive(self, msg: Any, now: float) -> list[Any]:
        """Feed a received message; returns messages to send (always none today)."""
        if self.done or not self.attempts or not self.matches(msg):
            return []
        result = int(msg.result)
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            self.status = CommandStatus.IN_PROGRESS
            self._progress = int(getattr(msg, "progress", 0) or 0)
            self.deadline = now + self.in_progress_timeout_s
            return []
        accepted = result == mavlink.MAV_RESULT_ACCEPTED
        status = CommandStatus.ACCEPTED if accepted else CommandStatus.REFUSED
        self._finish(status, result, int(getattr(msg, "result_param2", 0) or 0))
        return []

    def poll(self, now: float) -> list[Any]:
        """Advance time: a retry when the ACK is late, or the final timeout."""
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.status is CommandStatus.IN_PROGRESS or self.attempts > self.retries:
            self._finish(CommandStatus.TIMED_OUT, None)
            return []
        return self._send(now)

    def _finish(self, status: CommandStatus, result: int | None, param2: int = 0) -> None:
        self.status = status
        self.deadline = None
        self.outcome = CommandOutcome(
            self.request, status, result, self.attempts, self._progress, param2
        )

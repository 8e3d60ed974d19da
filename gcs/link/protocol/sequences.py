"""Per-autopilot command sequences (arm, offboard/guided, takeoff, land, hold, RTL), sans-IO.

A sequence is a list of steps: commands (with an optional "keep retrying while refused" window,
because ArduCopter refuses to arm for ~40 s after boot until its EKF uses GPS) and waits for a
condition on the vehicle's state. ``SequenceMachine`` walks the steps; the driver issues the
commands it asks for, feeds back their outcomes and the vehicle's status, and sleeps when told.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.protocol.command import CommandOutcome, CommandRequest, CommandStatus
from gcs.link.protocol.modes import ROLE_MODES, Flavour, mode_params

#: Results that mean "not now" rather than "never": worth retrying during boot.
RETRYABLE_REFUSALS = frozenset({mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED})


@dataclass(frozen=True)
class VehicleStatus:
    """What sequence conditions may look at (filled in by the driver)."""

    armed: bool
    mode: str
    altitude_m: float  # above home (GLOBAL_POSITION_INT.relative_alt); NaN unknown
    landed_state: int  # MAV_LANDED_STATE
    setpoint_stream_s: float  # how long setpoints have been streaming without a gap


@dataclass(frozen=True)
class CommandStep:
    name: str
    command: int
    params: tuple[float, ...] = ()
    retry_refused_for_s: float = 0.0  # re-issue while refused (FAILED/TEMP_REJECTED) this long
    retry_interval_s: float = 2.0


@dataclass(frozen=True)
class WaitStep:
    name: str
    condition: Callable[[VehicleStatus], bool]
    timeout_s: float
    poll_s: float = 0.1
    #: what must stay true while waiting, once seen true (armed in our mode): when it stops,
    #: the step fails at once instead of running out its timeout (a failsafe took over)
    holds: Callable[[VehicleStatus], bool] | None = None
    #: ``holds`` never seen true this long after the step began fails it too: the vehicle was
    #: taken before the first look (a ground-station stall between the command and the wait),
    #: while a status merely older than the command shows true within a heartbeat or two
    held_within_s: float = 5.0


Step = CommandStep | WaitStep


@dataclass(frozen=True)
class IssueCommand:
    request: CommandRequest
    step: str


@dataclass(frozen=True)
class WaitUntil:
    t: float


@dataclass(frozen=True)
class Finished:
    pass


@dataclass(frozen=True)
class Failed:
    error: str


Action = IssueCommand | WaitUntil | Finished | Failed


@dataclass
class SequenceMachine:
    """Walks ``steps`` for one vehicle; see the module docstring for the driver's part."""

    steps: Sequence[Step]
    target_system: int
    target_component: int = 0
    #: refusals that mean "not now" for this autopilot (the profile's ``retry_refusals``)
    retry_refusals: frozenset[int] = RETRYABLE_REFUSALS
    index: int = 0
    log: list[str] = field(default_factory=list)
    _step_started: float | None = None
    _awaiting: bool = False
    _retry_at: float | None = None
    _failed: str | None = None
    _held: bool = False  # the current wait step's ``holds`` was seen true

    def _advance(self, now: float, note: str) -> None:
        self.log.append(note)
        self.index += 1
        self._step_started = None
        self._retry_at = None
        self._held = False

    def next_action(self, now: float, status: VehicleStatus) -> Action:
        if self._failed is not None:
            return Failed(self._failed)
        while self.index < len(self.steps):
            step = self.steps[self.index]
            if self._step_started is None:
                self._step_started = now
            if isinstance(step, CommandStep):
                if self._awaiting:
                    raise RuntimeError("next_action called before on_outcome")
                if self._retry_at is not None and now < self._retry_at:
                    return WaitUntil(self._retry_at)
                self._awaiting = True
                req = CommandRequest.make(
                    step.command,
                    *step.params,
                    target_system=self.target_system,
                    target_component=self.target_component,
                )
                return IssueCommand(req, step.name)
            if step.condition(status):
                self._advance(now, f"{step.name}: done")
                continue
            if step.holds is not None:
                if step.holds(status):
                    self._held = True
                elif self._held:  # (debounced state: seen armed in our mode, now not)
                    return self._wait_failed(step, "abandoned: it left our control", status)
                elif now - self._step_started > step.held_within_s:
                    why = f"abandoned: not seen in our control within {step.held_within_s:g} s"
                    return self._wait_failed(step, why, status)
            if now - self._step_started > step.timeout_s:
                why = f"not reached within {step.timeout_s:g} s"
                return self._wait_failed(step, why, status, taken=False)
            return WaitUntil(now + step.poll_s)
        return Finished()

    def _wait_failed(
        self, step: WaitStep, why: str, status: VehicleStatus, taken: bool = True
    ) -> Failed:
        """Fail a wait step, saying what the vehicle was doing (and, when it left our
        control, who may have taken it)."""
        who = ": its pilot or its own failsafe" if taken else ""
        self._failed = (
            f"vehicle {self.target_system}: {step.name} {why} (armed={status.armed}, "
            f"mode={status.mode}, altitude={status.altitude_m:.1f} m{who})"
        )
        return Failed(self._failed)

    def on_outcome(self, outcome: CommandOutcome, now: float) -> None:
        """Feed back the outcome of the command last asked for."""
        if not self._awaiting:
            raise RuntimeError("on_outcome without an IssueCommand")
        self._awaiting = False
        step = self.steps[self.index]
        assert isinstance(step, CommandStep) and self._step_started is not None
        if outcome.ok:
            self._advance(now, f"{step.name}: {outcome.describe()}")
            return
        retryable = (
            outcome.status is CommandStatus.REFUSED and outcome.result in self.retry_refusals
        )
        if retryable and now - self._step_started < step.retry_refused_for_s:
            self.log.append(f"{step.name}: {outcome.describe()}; retrying")
            self._retry_at = now + step.retry_interval_s
            return
        self._failed = f"{step.name} failed: {outcome.describe()}"


# --------------------------------------------------------------------------- steps


def set_mode_step(flavour: Flavour, mode: str, retry_refused_for_s: float = 0.0) -> CommandStep:
    """MAV_CMD_DO_SET_MODE for a mode named by role (CONTROL, HOLD, LAND, RTL) or as the
    autopilot names it (OFFBOARD, GUIDED, AUTO.LOITER, ...)."""
    return CommandStep(
        f"set mode {mode}",
        mavlink.MAV_CMD_DO_SET_MODE,
        mode_params(flavour, mode),
        retry_refused_for_s=retry_refused_for_s,
    )


def arm_step(retry_refused_for_s: float) -> CommandStep:
    return CommandStep(
        "arm",
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        (1.0,),
        retry_refused_for_s=retry_refused_for_s,
    )


def px4_offboard_start(
    min_stream_s: float = 1.0, arm_wait_s: float = 30.0, timeout_s: float = 10.0
) -> list[Step]:
    """PX4: setpoints must already stream (> 2 Hz) before OFFBOARD is accepted; then arm.

    The climb itself is the control loop's job (velocity setpoints).
    """
    return [
        WaitStep(
            "setpoint stream running",
            lambda s: s.setpoint_stream_s >= min_stream_s,
            timeout_s,
        ),
        set_mode_step(Flavour.PX4, "CONTROL", retry_refused_for_s=arm_wait_s),
        arm_step(arm_wait_s),
        WaitStep("armed in OFFBOARD", lambda s: s.armed and s.mode == "OFFBOARD", timeout_s),
    ]


def ardupilot_guided_takeoff(
    altitude_m: float, arm_wait_s: float = 60.0, climb_timeout_s: float = 60.0
) -> list[Step]:
    """ArduCopter: GUIDED, arm (retried through the EKF wait after boot), NAV_TAKEOFF, climb."""
    reached = max(0.9 * altitude_m, altitude_m - 0.5)
    return [
        set_mode_step(Flavour.ARDUPILOT, "CONTROL", retry_refused_for_s=arm_wait_s),
        arm_step(arm_wait_s),
        CommandStep(
            "takeoff",
            mavlink.MAV_CMD_NAV_TAKEOFF,
            (0, 0, 0, 0, 0, 0, float(altitude_m)),
            retry_refused_for_s=5.0,
            retry_interval_s=1.0,
        ),
        WaitStep(
            f"climb to {altitude_m:g} m",
            lambda s: s.altitude_m >= reached,
            climb_timeout_s,
            holds=lambda s: s.armed and s.mode == "GUIDED",
        ),
    ]


def resume_sequence(flavour: Flavour, timeout_s: float = 10.0) -> list[Step]:
    """Take an armed, airborne vehicle back under velocity control (after a link loss).
    PX4 accepts OFFBOARD only while setpoints stream: the caller streams first."""
    mode = ROLE_MODES.get(flavour, {}).get("CONTROL")
    if mode is None:
        raise ValueError(f"no control mode known for a {flavour} vehicle")
    return [
        set_mode_step(flavour, "CONTROL", retry_refused_for_s=3.0),
        WaitStep(f"in {mode}", lambda s: s.mode == mode, timeout_s),
    ]

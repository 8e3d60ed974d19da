"""Parameter protocol, client side, sans-IO: PARAM_REQUEST_READ -> PARAM_VALUE.

One ``ParamRead`` reads a set of parameters of one vehicle by name: it asks for each, retries
the ones whose PARAM_VALUE is late, and ends with the values it got (a name the autopilot does
not have simply stays missing after the retries). The ground station reads the airframe's
acceleration and speed limits this way at bring-up, so the law never asks for more.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

DEFAULT_TIMEOUT_S = 1.0
DEFAULT_RETRIES = 3


#: MAV_PARAM_TYPEs that hold integers
INT_TYPES = frozenset(
    {
        mavlink.MAV_PARAM_TYPE_UINT8,
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_UINT16,
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_UINT32,
        mavlink.MAV_PARAM_TYPE_INT32,
    }
)


def decode_value(raw: float, param_type: int, bytewise: bool) -> float:
    """A PARAM_VALUE's value. PX4 sends integer parameters bytewise (the int32's bytes in the
    float field); ArduPilot converts them to float."""
    if bytewise and param_type in INT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float field of a PARAM_SET for ``value`` (the inverse of ``decode_value``)."""
    if bytewise and param_type in INT_TYPES:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def _param_id(raw: Any) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


class ParamRead:
    """Read parameters ``names`` of vehicle ``target_system``; ``values`` holds what came
    (``bytewise``: the autopilot encodes integers bytewise, as PX4 does)."""

    def __init__(
        self,
        names: Iterable[str],
        target_system: int,
        target_component: int = 0,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        bytewise: bool = False,
    ) -> None:
        self.names = list(dict.fromkeys(names))
        self.bytewise = bytewise
        for name in self.names:
            if not 0 < len(name) <= 16:
                raise ValueError(f"parameter name {name!r} must be 1-16 characters")
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.values: dict[str, float] = {}
        self.types: dict[str, int] = {}  # MAV_PARAM_TYPE as the autopilot reported it
        self.attempts = 0
        self.deadline: float | None = None
        self._finished = False

    @property
    def done(self) -> bool:
        return self._finished

    @property
    def missing(self) -> list[str]:
        return [n for n in self.names if n not in self.values]

    def _requests(self, now: float) -> list[Any]:
        self.attempts += 1
        self.deadline = now + self.timeout_s
        return [
            mavlink.MAVLink_param_request_read_message(
                self.target_system, self.target_component, name.encode(), -1
            )
            for name in self.missing
        ]

    def start(self, now: float) -> list[Any]:
        if self.attempts:
            raise RuntimeError("read already started")
        if not self.names:
            self._finish()
            return []
        return self._requests(now)

    def receive(self, msg: Any, now: float) -> list[Any]:
        if self.done or msg.get_type() != "PARAM_VALUE":
            return []
        if self.target_system and msg.get_srcSystem() != self.target_system:
            return []
        name = _param_id(msg.param_id)
        if name in self.names:
            self.types[name] = int(msg.param_type)
            self.values[name] = decode_value(msg.param_value, msg.param_type, self.bytewise)
            if not self.missing:
                self._finish()
        return []

    def poll(self, now: float) -> list[Any]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.attempts > self.retries:
            self._finish()
            return []
        return self._requests(now)

    def _finish(self) -> None:
        self._finished = True
        self.deadline = None


class ParamWrite:
    """Set parameters of one vehicle: PARAM_SET for each until its PARAM_VALUE echoes the new
    value (the autopilot's confirmation), retried when late; ``confirmed`` lists what took.

    ``values`` maps name -> (value, MAV_PARAM_TYPE); the type must be the one the autopilot
    reported (PX4 refuses a PARAM_SET of the wrong type)."""

    def __init__(
        self,
        values: dict[str, tuple[float, int]],
        target_system: int,
        target_component: int = 0,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
        bytewise: bool = False,
    ) -> None:
        self.values = dict(values)
        self.bytewise = bytewise
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.confirmed: dict[str, float] = {}
        self.attempts = 0
        self.deadline: float | None = None
        self._finished = False

    @property
    def done(self) -> bool:
        return self._finished

    @property
    def missing(self) -> list[str]:
        return [n for n in self.values if n not in self.confirmed]

    def _sets(self, now: float) -> list[Any]:
        self.attempts += 1
        self.deadline = now + self.timeout_s
        return [
            mavlink.MAVLink_param_set_message(
                self.target_system,
                self.target_component,
                name.encode(),
                encode_value(self.values[name][0], self.values[name][1], self.bytewise),
                int(self.values[name][1]),
            )
            for name in self.missing
        ]

    def start(self, now: float) -> list[Any]:
        if self.attempts:
            raise RuntimeError("write already started")
        if not self.values:
            self._finished = True
            return []
        return self._sets(now)

    def receive(self, msg: Any, now: float) -> list[Any]:
        if self.done or msg.get_type() != "PARAM_VALUE":
            return []
        if self.target_system and msg.get_srcSystem() != self.target_system:
            return []
        name = _param_id(msg.param_id)
        wanted = self.values.get(name)
        got = decode_value(msg.param_value, msg.param_type, self.bytewise)
        if wanted is not None and abs(got - wanted[0]) < 1e-6:
            self.confirmed[name] = got
            if not self.missing:
                self._finished = True
                self.deadline = None
        return []

    def poll(self, now: float) -> list[Any]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.attempts > self.retries:
            self._finished = True
            self.deadline = None
            return []
        return self._sets(now)

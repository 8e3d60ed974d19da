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


class _ParamExchange:
    """What reading and writing share: one message per parameter still missing, re-sent
    every ``timeout_s`` up to ``retries`` times, answered by PARAM_VALUEs of the vehicle."""

    def __init__(
        self,
        names: Iterable[str],
        target_system: int,
        target_component: int,
        timeout_s: float,
        retries: int,
        bytewise: bool,
    ) -> None:
        self.names = list(dict.fromkeys(names))
        for name in self.names:
            if not 0 < len(name) <= 16:
                raise ValueError(f"parameter name {name!r} must be 1-16 characters")
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.bytewise = bytewise
        self.got: dict[str, float] = {}  # name -> value the vehicle answered with
        self.attempts = 0
        self.deadline: float | None = None
        self._finished = False

    @property
    def done(self) -> bool:
        return self._finished

    @property
    def missing(self) -> list[str]:
        return [n for n in self.names if n not in self.got]

    def _message(self, name: str) -> Any:
        raise NotImplementedError

    def _accept(self, name: str, value: float, param_type: int) -> bool:
        """Whether this PARAM_VALUE completes ``name``."""
        raise NotImplementedError

    def _send(self, now: float) -> list[Any]:
        self.attempts += 1
        self.deadline = now + self.timeout_s
        return [self._message(name) for name in self.missing]

    def start(self, now: float) -> list[Any]:
        if self.attempts:
            raise RuntimeError("parameter exchange already started")
        if not self.names:
            self._finish()
            return []
        return self._send(now)

    def receive(self, msg: Any, now: float) -> list[Any]:
        if self.done or msg.get_type() != "PARAM_VALUE":
            return []
        if self.target_system and msg.get_srcSystem() != self.target_system:
            return []
        name = _param_id(msg.param_id)
        if name in self.names:
            value = decode_value(msg.param_value, msg.param_type, self.bytewise)
            if self._accept(name, value, int(msg.param_type)):
                self.got[name] = value
                if not self.missing:
                    self._finish()
        return []

    def poll(self, now: float) -> list[Any]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.attempts > self.retries:
            self._finish()
            return []
        return self._send(now)

    def _finish(self) -> None:
        self._finished = True
        self.deadline = None


class ParamRead(_ParamExchange):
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
        super().__init__(names, target_system, target_component, timeout_s, retries, bytewise)
        self.types: dict[str, int] = {}  # MAV_PARAM_TYPE as the autopilot reported it

    @property
    def values(self) -> dict[str, float]:
        return self.got

    def _message(self, name: str) -> Any:
        return mavlink.MAVLink_param_request_read_message(
            self.target_system, self.target_component, name.encode(), -1
        )

    def _accept(self, name: str, value: float, param_type: int) -> bool:
        self.types[name] = param_type
        return True


class ParamWrite(_ParamExchange):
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
        super().__init__(values, target_system, target_component, timeout_s, retries, bytewise)
        self.values = dict(values)

    def _message(self, name: str) -> Any:
        value, param_type = self.values[name]
        return mavlink.MAVLink_param_set_message(
            self.target_system,
            self.target_component,
            name.encode(),
            encode_value(value, param_type, self.bytewise),
            int(param_type),
        )

    def _accept(self, name: str, value: float, param_type: int) -> bool:
        return abs(value - self.values[name][0]) < 1e-6

"""How the conformance tests compare an emulator observation with a real autopilot's: one
check per observed value, each taking (emulator value, autopilot value)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Check = Callable[[Any, Any], bool]


def equal(a: Any, b: Any) -> bool:
    return a == b


def rel(tol: float) -> Check:
    """Same within ``tol`` relative (rates)."""
    return lambda a, b: a is not None and b is not None and abs(a - b) <= tol * max(abs(b), 1e-9)


def factor(f: float) -> Check:
    """Both present and within a factor ``f`` of each other (times)."""
    return lambda a, b: (
        a is not None and b is not None and a > 0 and b > 0 and (max(a, b) / min(a, b) <= f)
    )


def one_of(*allowed: Any) -> Check:
    """Both among ``allowed`` (a real autopilot seen doing either on different runs)."""
    return lambda a, b: a in allowed and b in allowed


def absolute(tol: float) -> Check:
    return lambda a, b: a is not None and b is not None and abs(a - b) <= tol


def band(lo: float, hi: float) -> Check:
    """Both inside [lo, hi] (a real estimate's error: never zero, never large)."""
    return lambda a, b: a is not None and b is not None and lo <= a <= hi and lo <= b <= hi


def magnitude(lo: float, hi: float) -> Check:
    """Both of a size inside [lo, hi], either sign (an estimate's small error about zero)."""
    return lambda a, b: (
        a is not None and b is not None and lo <= abs(a) <= hi and lo <= abs(b) <= hi
    )


def at_least(n: float) -> Check:
    return lambda a, b: a is not None and b is not None and a >= n and b >= n


def request_kinds(a: Any, b: Any) -> bool:
    """Both asked for mission items, with MISSION_REQUEST or MISSION_REQUEST_INT."""
    ok = {"MISSION_REQUEST", "MISSION_REQUEST_INT"}
    return bool(a) and bool(b) and set(a) <= ok and set(b) <= ok


def differences(
    rules: dict[str, Check],
    emulated: dict[str, Any],
    real: dict[str, Any],
    value: Callable[[dict[str, Any], str], Any],
    autopilot: str,
) -> list[str]:
    """Every rule the two observations break, as readable lines."""
    out = []
    for key, check in rules.items():
        a, b = value(emulated, key), value(real, key)
        if not check(a, b):
            out.append(f"{key}: emulator {a!r} vs {autopilot} {b!r}")
    return out

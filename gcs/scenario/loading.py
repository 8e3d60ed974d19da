"""Reading, validating and writing scenario and priority files.

Every error is a ``ScenarioError`` whose one-line message names the file, the field and, where
the parser gives it, the line.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from gcs.frames import Origin
from gcs.scenario.errors import ScenarioError
from gcs.scenario.law import scaled_law
from gcs.scenario.model import (
    ARENA_XY_M,
    ARENA_Z_M,
    CRUISE_MPS,
    MAX_FLIGHT_S,
    MAX_RANK,
    MAX_ROUTE_POINTS,
    SCENARIO_FILE,
    SEPARATION_M,
    Geofence,
    Scenario,
    VehicleSpec,
)

_STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


def _file_name(value: str | None) -> str | None:
    """A file named in the scenario: the OS cannot open a name with a NUL character in it."""
    if value is not None and "\x00" in value:
        raise ValueError("file name must not contain a NUL character")
    return value


def _check_points(points: list[list[float]]) -> list[list[float]]:
    """Every point within the arena (field validator: the error names the field)."""
    lo_z, hi_z = ARENA_Z_M
    for k, (x, y, z) in enumerate(points):
        where = f"point {k} " if len(points) > 1 else ""
        if abs(x) > ARENA_XY_M or abs(y) > ARENA_XY_M:
            raise ValueError(
                f"{where}[{x:g}, {y:g}, {z:g}] lies beyond the arena (|x|, |y| <= {ARENA_XY_M:g} m)"
            )
        if not lo_z <= z <= hi_z:
            raise ValueError(
                f"{where}[{x:g}, {y:g}, {z:g}]: height must be within {lo_z:g}..{hi_z:g} m"
            )
    return points


class _OriginModel(BaseModel):
    model_config = _STRICT
    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)]
    alt_m: Annotated[float, Field(ge=-500.0, le=10_000.0)]  # AMSL: Dead Sea ... high plateau


class _SeparationModel(BaseModel):
    model_config = _STRICT
    collision_distance_m: Annotated[float, Field(ge=SEPARATION_M[0], le=SEPARATION_M[1])]
    safe_distance_m: Annotated[float, Field(ge=SEPARATION_M[0], le=SEPARATION_M[1])]

    @model_validator(mode="after")
    def _safe_beyond_collision(self) -> _SeparationModel:
        if self.safe_distance_m <= self.collision_distance_m:
            raise ValueError("safe_distance_m must be greater than collision_distance_m")
        return self


class _GeofenceModel(BaseModel):
    """Either a box (min, max) or a .plan geoFence with altitude bounds (min_z, max_z)."""

    model_config = _STRICT
    min: Vec3 | None = None
    max: Vec3 | None = None
    plan: Annotated[str, Field(min_length=1)] | None = None
    min_z: float | None = None
    max_z: float | None = None

    _plan_name = field_validator("plan")(classmethod(lambda cls, v: _file_name(v)))

    @model_validator(mode="after")
    def _one_form(self) -> _GeofenceModel:
        box = self.min is not None or self.max is not None
        if box == (self.plan is not None):
            raise ValueError("give either min and max, or plan with min_z and max_z")
        if box:
            if (
                self.min is None
                or self.max is None
                or self.min_z is not None
                or self.max_z is not None
            ):
                raise ValueError("a box geofence needs exactly min = [x, y, z] and max = [x, y, z]")
            if any(lo >= hi for lo, hi in zip(self.min, self.max, strict=True)):
                raise ValueError("min must be below max on every axis")
        else:
            if self.min_z is None or self.max_z is None:
                raise ValueError("a plan geofence needs min_z and max_z")
            if self.min_z >= self.max_z:
                raise ValueError("min_z must be below max_z")
        return self


class _VehicleModel(BaseModel):
    model_config = _STRICT
    sysid: Annotated[int, Field(ge=1, le=255)]
    mission: Annotated[str, Field(min_length=1)]
    battery_pct: Annotated[float, Field(ge=0.0, le=100.0)]
    start: Vec3
    target: Vec3 | None = None
    route: Annotated[list[Vec3], Field(min_length=1, max_length=MAX_ROUTE_POINTS)] | None = None
    route_file: Annotated[str, Field(min_length=1)] | None = None
    cruise_speed_mps: Annotated[float, Field(ge=CRUISE_MPS[0], le=CRUISE_MPS[1])]

    _route_file_name = field_validator("route_file")(classmethod(lambda cls, v: _file_name(v)))

    @field_validator("start", "target")
    @classmethod
    def _in_arena(cls, value: list[float] | None) -> list[float] | None:
        return None if value is None else _check_points([value])[0]

    @field_validator("route")
    @classmethod
    def _route_in_arena(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        return None if value is None else _check_points(value)

    @model_validator(mode="after")
    def _one_route(self) -> _VehicleModel:
        given = [k for k in ("target", "route", "route_file") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of target, route or route_file")
        return self


class _ScenarioModel(BaseModel):
    model_config = _STRICT
    name: Annotated[str, Field(min_length=1)] | None = None
    priorities: Annotated[str, Field(min_length=1)] | None = None
    ranks: dict[str, Annotated[int, Field(ge=1, le=MAX_RANK)]] | None = None
    origin: _OriginModel
    separation: _SeparationModel
    geofence: _GeofenceModel | None = None
    law: dict[str, Any] | None = None
    vehicles: Annotated[list[_VehicleModel], Field(min_length=1)]

    _priorities_name = field_validator("priorities")(classmethod(lambda cls, v: _file_name(v)))

    @model_validator(mode="after")
    def _one_priority_source(self) -> _ScenarioModel:
        if (self.priorities is None) == (self.ranks is None):
            raise ValueError("give exactly one of priorities = FILE or an inline [ranks] table")
        return self


class _PrioritiesModel(BaseModel):
    model_config = _STRICT
    ranks: Annotated[
        dict[Annotated[str, Field(min_length=1)], Annotated[int, Field(ge=1, le=MAX_RANK)]],
        Field(min_length=1),
    ]


def _field_path(loc: tuple[int | str, ...]) -> str:
    """('vehicles', 2, 'start') -> 'vehicles[2].start'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")


def _find_line(text: str, loc: tuple[int | str, ...]) -> int | None:
    """Best-effort 1-based line of the TOML key at ``loc`` (or of its table header)."""
    lines = text.splitlines()
    sections: list[tuple[str, int, int]] = []  # (table name, index within array, header line)
    counts: dict[str, int] = {}
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m:
            name = m.group(2).strip()
            idx = counts.get(name, 0)
            counts[name] = idx + 1
            sections.append((name, idx if m.group(1) == "[[" else -1, i))

    def key_line(start: int, end: int, key: str) -> int | None:
        pattern = re.compile(rf"^\s*\"?{re.escape(key)}\"?\s*=")
        for j in range(start, end):
            if pattern.match(lines[j]):
                return j + 1
        return None

    def section_span(name: str, index: int) -> tuple[int, int] | None:
        for k, (n, idx, header) in enumerate(sections):
            if n == name and idx == index:
                end = sections[k + 1][2] if k + 1 < len(sections) else len(lines)
                return header, end
        return None

    first_header = sections[0][2] if sections else len(lines)
    if not loc:
        return None
    head = str(loc[0])
    if len(loc) >= 2 and isinstance(loc[1], int):
        span = section_span(head, loc[1])
        if span:
            key = loc[2] if len(loc) >= 3 and isinstance(loc[2], str) else None
            found = key_line(span[0] + 1, span[1], key) if key else None
            return found or span[0] + 1
    span = section_span(head, -1)
    if span:
        key = loc[1] if len(loc) >= 2 and isinstance(loc[1], str) else None
        found = key_line(span[0] + 1, span[1], key) if key else None
        return found or span[0] + 1
    return key_line(0, first_header, head)


def _error(path: Path, text: str | None, loc: tuple[int | str, ...], message: str) -> ScenarioError:
    line = _find_line(text, loc) if text is not None else None
    where = f"{path}: line {line}" if line else f"{path}"
    field_name = _field_path(loc)
    return ScenarioError(
        f"{where}: {field_name}: {message}" if field_name else f"{where}: {message}"
    )


def _describe(err: dict[str, Any]) -> str:
    """One pydantic error -> a short human message."""
    kind = err.get("type", "")
    if kind == "missing":
        return "missing"
    if kind == "extra_forbidden":
        return "unknown field"
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
    if "input" in err and kind not in ("model_type",) and not isinstance(err["input"], dict):
        shown = repr(err["input"])
        msg += f" (got {shown[:40]})"
    return msg


def _read_toml(path: Path, what: str) -> tuple[str, dict[str, Any]]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read {what} ({exc})") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if m:
            msg = msg[: m.start()].strip()
            raise ScenarioError(
                f"{path}: line {m.group(1)}: TOML syntax error: {msg} (column {m.group(2)})"
            ) from None
        raise ScenarioError(f"{path}: TOML syntax error: {msg}") from None


def _validate(model: type[BaseModel], data: dict[str, Any], path: Path, text: str) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        # A misspelt key also shows up as the real key missing: report the misspelling first.
        errors = sorted(exc.errors(), key=lambda e: e.get("type") != "extra_forbidden")
        first = errors[0]
        loc = tuple(first.get("loc", ()))
        message = _describe(first)
        if len(errors) > 1:
            message += f" (and {len(errors) - 1} more)"
        raise _error(path, text, loc, message) from None


def load_priorities(path: str | Path) -> dict[str, int]:
    """Mission type -> rank (1 = most urgent) from a priority TOML file with a [ranks] table."""
    path = Path(path)
    text, data = _read_toml(path, "priority file")
    model = _validate(_PrioritiesModel, data, path, text)
    return dict(model.ranks)


def _check_law(
    law: dict[str, Any], file: Path, text: str, safe_distance_m: float, cruise: list[float]
) -> None:
    """Each [law] entry must be a known constant of the right type (typos are errors); the
    whole set, applied on top of the scenario's scaled defaults, must make a valid law."""
    from gcs.control.config import LawConfig

    base = LawConfig()
    for key, value in law.items():
        bad = isinstance(value, float) and not math.isfinite(value)
        if bad or not isinstance(value, int | float | bool | str):
            raise _error(file, text, ("law", key), "must be a finite number, bool or string")
        try:
            base.with_overrides({key: value}, check=False)
        except (ValueError, TypeError) as exc:
            raise _error(file, text, ("law", key), str(exc)) from None
    try:
        scaled_law(safe_distance_m, cruise, None, law)
    except (ValueError, TypeError) as exc:
        # point at the one overridden key the broken rule names, else at the table
        named = [k for k in law if re.search(rf"\b{re.escape(k)}\b", str(exc))]
        loc: tuple[str, ...] = ("law", named[0]) if len(named) == 1 else ("law",)
        raise _error(file, text, loc, str(exc)) from None


def _resolve_scenario_path(path: Path) -> Path:
    if path.is_dir():
        candidate = path / SCENARIO_FILE
        if not candidate.is_file():
            raise ScenarioError(f"{path}: directory has no {SCENARIO_FILE}")
        return candidate
    if not path.exists():
        raise ScenarioError(f"{path}: scenario not found")
    return path


def _load_ranks(model: _ScenarioModel, file: Path, text: str) -> tuple[dict[str, int], Path | None]:
    """Mission ranks from the named priority file, else from the scenario's own [ranks]."""
    if model.priorities is not None:
        priorities_path = (file.parent / model.priorities).resolve()
        return load_priorities(priorities_path), priorities_path
    ranks = dict(model.ranks or {})
    if not ranks:
        raise _error(file, text, ("ranks",), "empty")
    return ranks, None


def _load_geofence(model: _ScenarioModel, base: Path, origin: Origin) -> Geofence | None:
    """The [geofence] box, given directly or as the bounds of a .plan file's fence."""
    from gcs.scenario.mission_files import load_mission
    from gcs.scenario.routes import fence_bounds_enu

    g = model.geofence
    if g is None:
        return None
    if g.plan is None:
        return Geofence(np.array(g.min, dtype=float), np.array(g.max, dtype=float))
    fence_plan = load_mission(base / g.plan)
    lo_xy, hi_xy = fence_bounds_enu(fence_plan, origin, where=str(base / g.plan))
    return Geofence(
        np.array([lo_xy[0], lo_xy[1], g.min_z], dtype=float),
        np.array([hi_xy[0], hi_xy[1], g.max_z], dtype=float),
    )


@dataclass(frozen=True)
class _Context:
    """What checking one vehicle needs to know about its file."""

    file: Path
    text: str
    base: Path
    origin: Origin
    ranks: dict[str, int]
    geofence: Geofence | None

    def error(self, loc: tuple[int | str, ...], message: str) -> ScenarioError:
        return _error(self.file, self.text, loc, message)


def _route(
    v: _VehicleModel, i: int, start: NDArray[np.float64], ctx: _Context
) -> NDArray[np.float64]:
    """A vehicle's waypoints after its start: its route file, route or single target."""
    from gcs.scenario.mission_files import load_mission
    from gcs.scenario.routes import mission_route_enu

    if v.route_file is None:
        return np.array(v.route if v.route is not None else [v.target], dtype=float)
    mission_path = ctx.base / v.route_file
    route = mission_route_enu(load_mission(mission_path), ctx.origin, start, str(mission_path))
    try:
        if len(route) > MAX_ROUTE_POINTS:
            raise ValueError(f"{len(route)} route points, at most {MAX_ROUTE_POINTS}")
        if not np.isfinite(route).all():
            raise ValueError("route has a non-finite point")
        _check_points(route.tolist())
    except ValueError as exc:
        raise ctx.error(("vehicles", i, "route_file"), f"{mission_path}: {exc}") from None
    return route


def _vehicle(v: _VehicleModel, i: int, seen: dict[int, int], ctx: _Context) -> VehicleSpec:
    """One validated ``VehicleSpec``: unique sysid, known mission, a route that has length,
    fits a battery and lies inside the geofence."""
    if v.sysid in seen:
        raise ctx.error(
            ("vehicles", i, "sysid"), f"duplicate sysid {v.sysid} (also vehicles[{seen[v.sysid]}])"
        )
    seen[v.sysid] = i
    if v.mission not in ctx.ranks:
        known = ", ".join(sorted(ctx.ranks))
        raise ctx.error(
            ("vehicles", i, "mission"),
            f"unknown mission type {v.mission!r} (priority file has: {known})",
        )
    start = np.array(v.start, dtype=float)
    route = _route(v, i, start, ctx)
    spec = VehicleSpec(v.sysid, v.mission, float(v.battery_pct), start, route, v.cruise_speed_mps)
    if spec.real_distance_m <= 0.0:
        key = (
            "target" if v.target is not None else ("route" if v.route is not None else "route_file")
        )
        raise ctx.error(("vehicles", i, key), "route has zero length (target equals start)")
    if spec.real_time_s > MAX_FLIGHT_S:
        raise ctx.error(
            ("vehicles", i, "cruise_speed_mps"),
            f"the planned flight ({spec.real_distance_m:.6g} m at {spec.cruise_speed_mps:g}"
            f" m/s) takes {spec.real_time_s:.6g} s, more than the {MAX_FLIGHT_S:g} s a"
            " multicopter battery lasts",
        )
    fence = ctx.geofence
    if fence is not None:
        pts = spec.waypoints
        outside = np.any((pts < fence.min_xyz) | (pts > fence.max_xyz), axis=1)
        if outside.any():
            k = int(np.argmax(outside))
            what = "start" if k == 0 else f"route point {k - 1}"
            raise ctx.error(
                ("vehicles", i), f"{what} {pts[k].round(3).tolist()} lies outside the geofence"
            )
    return spec


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario directory (holding scenario.toml) or a scenario .toml file."""
    file = _resolve_scenario_path(Path(path))
    text, data = _read_toml(file, "scenario file")
    model: _ScenarioModel = _validate(_ScenarioModel, data, file, text)
    base = file.parent
    origin = Origin(model.origin.lat_deg, model.origin.lon_deg, model.origin.alt_m)
    ranks, priorities_path = _load_ranks(model, file, text)
    geofence = _load_geofence(model, base, origin)
    if model.law is not None:
        cruise = [v.cruise_speed_mps for v in model.vehicles]
        _check_law(model.law, file, text, model.separation.safe_distance_m, cruise)
    ctx = _Context(file, text, base, origin, ranks, geofence)
    seen: dict[int, int] = {}
    vehicles = [_vehicle(v, i, seen, ctx) for i, v in enumerate(model.vehicles)]

    extra: dict[str, Any] = {}
    if model.law is not None:
        extra["law"] = dict(model.law)
    if priorities_path is not None:
        extra["priorities_path"] = priorities_path  # re-read on an in-flight reload (SIGHUP)
    name = model.name or (file.parent.name if file.name == SCENARIO_FILE else file.stem)
    return Scenario(
        name=name,
        path=file,
        origin=origin,
        collision_distance_m=model.separation.collision_distance_m,
        safe_distance_m=model.separation.safe_distance_m,
        vehicles=vehicles,
        ranks=ranks,
        geofence=geofence,
        extra=extra,
    )

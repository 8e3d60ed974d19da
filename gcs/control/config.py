"""Every constant of the classic and the priority flocking law, named, with its default.

The paper reuses alpha/beta/gamma for two different things (density sensitivity of the dynamic
gains and the shape of the adjustment function fa); here each constant has its own name.
Defaults are tuned for the paper's scale (a 3 m x 4 m arena, ~0.25 m/s cruise, 0.5 m safe
distance); a scenario overrides any of them with ``LawConfig.with_overrides``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

#: The arena the defaults are tuned for (the paper's): its safe distance and fastest cruise.
REFERENCE_SAFE_DISTANCE_M = 0.5
REFERENCE_CRUISE_MPS = 0.318371
#: Shares of the airframe's acceleration the law may use: the autopilot's velocity loop
#: lags the setpoint, so the law plans with headroom (braking with the most).
ACCEL_SHARE = 0.8
BRAKE_SHARE = 0.5


@dataclass(frozen=True)
class VehicleLimits:
    """What a multicopter's autopilot lets a velocity setpoint do (SI units).

    Defaults are a stock quad's: ArduCopter's WPNAV_ACCEL 250 cm/s^2, WPNAV_SPEED_UP 250 and
    WPNAV_SPEED_DN 150 cm/s, LAND_SPEED 50 cm/s (PX4's MPC_ACC_HOR 3 m/s^2, MPC_Z_VEL_MAX_DN
    1.5 m/s are no tighter). ``gcs.link`` reads the real ones from each vehicle at bring-up.
    """

    accel_mps2: float = 2.5
    speed_up_mps: float = 2.5
    speed_down_mps: float = 1.5
    land_speed_mps: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"VehicleLimits.{f.name} must be finite and > 0, got {val}")

    def tightest(self, other: VehicleLimits) -> VehicleLimits:
        """The limits both airframes meet (a swarm flies one law)."""
        return VehicleLimits(
            *(min(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))
        )


@dataclass(frozen=True)
class LawConfig:
    """Constants of both laws (SI units). Frozen: a controller never mutates its config."""

    # --- flocking gains (paper eq. 1; the base gains of eqs. 2-3) ---
    k1: float = 0.1
    """Alignment gain [1/s]: pull of a drone's velocity toward the flock's mean velocity."""
    k2: float = 0.01
    """Cohesion gain [1/s^2]: pull toward the flock's centre of mass."""
    k3_classic: float = 0.8
    """Classic separation gain [m/s^2] for the unit-vector form sum (p_i-p_j)/|p_i-p_j|."""
    k3: float = 0.05
    """Priority separation gain [m^3/s^2] for the inverse-square form sum (p_i-p_j)/|p_i-p_j|^3."""
    # --- dynamic gains (paper eq. "parameter adaptation"): k1' k2' k3' ---
    a1: float = 0.5
    """Alignment damping per close neighbour: k1' = k1 / (1 + a1 N_close)."""
    a2: float = 0.5
    """Cohesion damping per close neighbour: k2' = k2 / (1 + a2 N_close)."""
    a3: float = 0.1
    """Separation reduction per far neighbour: k3' = k3 max(0, 1 - a3 N_far)."""
    r_close: float = 0.6
    """Radius [m] that counts a neighbour as close (N_close)."""
    r_far: float = 1.2
    """Outer radius [m]: N_far counts neighbours in [r_close, r_far); density rho all < r_far."""
    r_avoid: float = 1.0
    """Separation radius [m]: only neighbours closer than this enter the separation sum."""
    classic_fade: float = 0.3
    """Classic law: the unit-vector push fades in over this outer band [m] of r_avoid."""
    r_hold: float = 0.4
    """Inside this radius [m] a drone keeps yielding even while the gap is already opening."""
    yield_only_closing: bool = True
    """Priority law: between r_hold and r_avoid yield only to neighbours that are getting closer
    and whose straight-line closest approach would come within r_miss. (The classic law, the
    paper's unmodified baseline, always avoids every neighbour inside r_avoid.)"""
    r_miss: float = 0.6
    """Predicted miss distance [m] below which a closing neighbour must be avoided."""
    flock_scope: str = "global"
    """'global': v_avg, p_cm over every flying drone (the paper); 'local': over drones < r_far."""
    # --- adjustment function fa (time damping x distance sigmoid x density log) ---
    fa_lambda: float = 0.5
    """Time damping lambda [1/s]: factor exp(-lambda dt)."""
    fa_amp: float = 1.0
    """Sigmoid amplitude A: far from the target fa grows up to (1 + A)."""
    fa_steep: float = 4.0
    """Sigmoid steepness B [1/m]."""
    fa_mid: float = 0.5
    """Sigmoid midpoint D [m]: distance to target where half of A applies."""
    fa_density: float = 0.5
    """Density weight G: factor (1 + G log(1 + rho))."""
    # --- route following (both laws) ---
    cross_track_gain: float = 1.0
    """Gain [1/s] of the velocity that pulls a drone back onto its route line."""
    arrival_radius: float = 0.1
    """A drone has arrived once within this distance [m] of its target (of the point
    ``target_clearance`` above a target on the ground, where the law holds it)."""
    waypoint_radius: float = 0.15
    """An intermediate waypoint counts as reached within this distance [m]."""
    brake_accel: float = 0.5
    """Deceleration [m/s^2] used to slow down before the target: v <= sqrt(2 a d)."""
    terminal_radius: float = 0.5
    """Within this distance [m] of the target alignment and cohesion fade out linearly."""
    landing_speed: float = 0.3
    """Descent speed [m/s] commanded after arrival (targets are on the ground)."""
    return_tau: float = 1.0
    """Time constant [s] with which the avoidance velocity decays: return to the route."""
    # --- avoidance geometry rules (beyond the paper) ---
    keep_right: float = 1.0
    """Sidestep to the right per unit of separation push that opposes the route (head-on rule)."""
    head_on_deg: float = 60.0
    """The keep-right sidestep fades in as the push comes within this angle of straight back."""
    vertical_ratio: float = 1.0
    """Priority law: vertical escape per unit of horizontal separation (same-altitude rule)."""
    level_eps: float = 0.15
    """Two drones within this height difference [m] count as level: the yielder climbs."""
    climb_margin: float = 0.5
    """A yielder within this distance [m] of alt_max descends instead of climbing."""
    # --- safety (both laws) ---
    r_hard: float = 0.3
    """Hard bubble [m]: inside it every drone separates from every other, priority or not."""
    hard_gain: float = 0.6
    """Repulsive speed [m/s] at zero distance inside the hard bubble (linear to 0 at r_hard)."""
    v_max: float = 1.0
    """Horizontal speed limit [m/s] of any command."""
    vz_max: float = 0.6
    """Vertical speed limit [m/s] (up and down) of any command."""
    a_max: float = 2.0
    """Limit [m/s^2] on the change of the commanded velocity between ticks."""
    alt_min: float = 0.2
    """Lowest altitude [m] avoidance may take a drone (the route itself may go lower to land)."""
    route_dip: float = 0.05
    """Where the route runs below alt_min, avoidance may go at most this far [m] below it."""
    target_clearance: float = 0.08
    """Until arrival a drone stays this high [m] above a target that lies below alt_min (on
    the ground), so the route's end does not skim the ground (land detectors would disarm)."""
    parked_dome: float = 0.4
    """A drone passing a parked one (landed, or landing on its own target) stays above a dome
    of this radius [m] over it: it crosses a field of landed drones over them, not through
    gaps narrower than the filter lets it, and descends only where the dome ends. Less than
    the safe distance between targets, so no dome covers another drone's target (one that
    would, closer than this to a drone's target, raises none for that drone)."""
    alt_max: float = 120.0
    """Highest altitude [m] any drone is commanded to."""
    alt_gain: float = 2.0
    """Gain [1/s] of the velocity pushing a drone back inside [alt_min, alt_max]."""
    # --- separation filter (both laws, last stage; gcs.control.separation_filter) ---
    filter: bool = True
    """Run the separation filter on every command. Safety is not traded for speed: on in both
    methods unless a scenario turns it off on purpose."""
    filter_distance: float = 0.15
    """Distance [m] the filter keeps every pair from (a scenario's collision distance)."""
    filter_margin: float = 0.1
    """Extra distance [m] on top of ``filter_distance`` (sensing noise, model error)."""
    filter_horizon_s: float = 0.5
    """Look-ahead [s]: pairs that could close in this time at the speed limit are searched
    (farther ones when speeds ask for it); a pair found too close must open within it."""
    tracking_tau_s: float = 0.25
    """Time constant [s] with which the autopilot's velocity follows a setpoint (first-order
    lag; the emulator's 0.25 s; ArduCopter GUIDED is near 0.4 s, PX4 slower). A property of
    the airframe, so ``scaled`` leaves it alone."""
    filter_accel_share: float = 0.5
    """Share of ``a_max`` the filter plans to brake with (the rest is headroom for more than
    one neighbour and for the sidestep)."""
    filter_urgent_share: float = 0.0
    """Priority law: share of a pair's avoidance the more urgent drone takes (0: keeps its
    route unless the other one cannot make it alone)."""
    filter_side_gain: float = 0.5
    """Sidestep to the right per unit of filter correction: breaks symmetric deadlocks."""
    filter_iterations: int = 60
    """Sweeps of the filter's projection per tick (it stops early once every pair is met)."""
    battery_bucket: float = 1.0
    """Battery % is compared in buckets of this width, so 0.01 % drain does not reorder."""
    # --- neighbour search ---
    kdtree_threshold: int = 48
    """Above this many vehicles neighbours come from a cKDTree Verlet list, below from dense."""
    verlet_skin: float = 0.3
    """Extra radius [m] of the cached pair list; rebuilt once anyone moved skin/2."""

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, float) and not math.isfinite(val):
                raise ValueError(f"LawConfig.{f.name} must be finite, got {val}")
        for name in _POSITIVE:
            if not getattr(self, name) > 0:
                raise ValueError(f"LawConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0:
                raise ValueError(f"LawConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.r_hard <= self.r_avoid:
            raise ValueError("LawConfig: need 0 < r_hard <= r_avoid")
        if not 0 < self.r_close <= self.r_far:
            raise ValueError("LawConfig: need 0 < r_close <= r_far")
        if self.flock_scope not in ("global", "local"):
            raise ValueError("LawConfig.flock_scope must be 'global' or 'local'")
        if self.alt_min >= self.alt_max:
            raise ValueError("LawConfig: need alt_min < alt_max")
        if not 0 < self.filter_accel_share <= 1 or not 0 <= self.filter_urgent_share <= 0.5:
            raise ValueError(
                "LawConfig: need 0 < filter_accel_share <= 1, filter_urgent_share in [0, 0.5]"
            )
        if self.filter_iterations < 1:
            raise ValueError("LawConfig.filter_iterations must be >= 1")
        if self.arrival_radius <= 0 or self.return_tau <= 0:
            raise ValueError("LawConfig: arrival_radius and return_tau must be > 0")

    def scaled(self, length: float, speed: float) -> LawConfig:
        """The same law for an arena ``length`` times larger flown ``speed`` times faster.

        Every constant keeps its meaning: distances scale with ``length``, speeds with
        ``speed``, rates with ``speed / length``, accelerations with ``speed**2 / length``;
        ratios and angles stay. ``scaled(1, 1)`` returns an equal config.
        """
        if not (length > 0 and speed > 0 and math.isfinite(length) and math.isfinite(speed)):
            raise ValueError("scale factors must be finite and > 0")
        if length == 1.0 and speed == 1.0:
            return self
        rate = speed / length
        factor = {
            **dict.fromkeys(_LENGTHS, length),
            **dict.fromkeys(_SPEEDS, speed),
            **dict.fromkeys(_ACCELS, speed * rate),
            **dict.fromkeys(_RATES, rate),
            "k2": rate * rate,
            "return_tau": 1.0 / rate,
            "filter_horizon_s": 1.0 / rate,
            "fa_steep": 1.0 / length,
            "k3": length * speed * speed,
        }
        return replace(self, **{k: getattr(self, k) * f for k, f in factor.items()})

    def within(self, limits: VehicleLimits) -> LawConfig:
        """Never ask more of the airframe than it gives: commanded acceleration, braking and
        vertical speeds capped to (a share of) what the autopilot's own limits allow."""
        return replace(
            self,
            a_max=min(self.a_max, ACCEL_SHARE * limits.accel_mps2),
            brake_accel=min(self.brake_accel, BRAKE_SHARE * limits.accel_mps2),
            vz_max=min(self.vz_max, limits.speed_up_mps, limits.speed_down_mps),
            landing_speed=min(self.landing_speed, limits.land_speed_mps),
        )

    @property
    def cutoff(self) -> float:
        """Largest interaction radius: the neighbour search must find every pair below it."""
        return max(self.r_far, self.r_avoid, self.r_hard)

    def with_overrides(self, overrides: dict[str, Any] | None, check: bool = True) -> LawConfig:
        """A copy with the given fields replaced (e.g. a scenario's ``[law]`` table).

        Unknown names or wrong types raise ``ValueError`` naming the field, so a typo is never
        ignored. ``check=False`` checks names and types only, not the constraints between
        constants (those hold for a whole set, not for one key on top of other defaults).
        """
        if not overrides:
            return self
        known = {f.name: f for f in fields(self)}
        clean: dict[str, Any] = {}
        for name, value in overrides.items():
            if name not in known:
                raise ValueError(f"unknown law constant '{name}'")
            default = getattr(self, name)
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"law constant '{name}' must be true or false, got {value!r}")
                clean[name] = value
                continue
            if not isinstance(default, int | float):
                if not isinstance(value, type(default)):
                    raise ValueError(f"law constant '{name}' must be a {type(default).__name__}")
                clean[name] = value
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"law constant '{name}' must be a number, got {value!r}")
            clean[name] = type(default)(value)
        return replace(self, **clean) if check else self


_LENGTHS = (
    "r_close",
    "r_far",
    "r_avoid",
    "classic_fade",
    "r_hold",
    "r_miss",
    "fa_mid",
    "arrival_radius",
    "waypoint_radius",
    "terminal_radius",
    "level_eps",
    "climb_margin",
    "r_hard",
    "alt_min",
    "route_dip",
    "target_clearance",
    "parked_dome",
    "verlet_skin",
    "filter_distance",
    "filter_margin",
)
_SPEEDS = ("v_max", "vz_max", "hard_gain", "landing_speed")
_ACCELS = ("a_max", "brake_accel", "k3_classic")
_RATES = ("k1", "cross_track_gain", "alt_gain", "fa_lambda")
_POSITIVE = (
    "v_max",
    "vz_max",
    "a_max",
    "brake_accel",
    "landing_speed",
    "hard_gain",
    "r_avoid",
    "r_far",
    "r_close",
    "waypoint_radius",
    "terminal_radius",
    "verlet_skin",
    "filter_distance",
    "filter_horizon_s",
)
_NON_NEGATIVE = (
    "k1",
    "k2",
    "k3",
    "k3_classic",
    "a1",
    "a2",
    "a3",
    "classic_fade",
    "r_hold",
    "r_miss",
    "fa_lambda",
    "fa_amp",
    "fa_steep",
    "fa_mid",
    "fa_density",
    "cross_track_gain",
    "keep_right",
    "vertical_ratio",
    "level_eps",
    "climb_margin",
    "alt_min",
    "route_dip",
    "target_clearance",
    "parked_dome",
    "alt_gain",
    "battery_bucket",
    "head_on_deg",
    "filter_margin",
    "tracking_tau_s",
    "filter_side_gain",
)

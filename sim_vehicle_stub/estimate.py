"""What the autopilot *thinks*: state-estimate errors layered on the emulator's ground truth.

A real EKF never reports a vehicle at rest as exactly still: on ArduCopter 4.7 SITL (measured
with tests/support/ardupilot_script.py, speedup 1 and 5 alike) a copter on the ground or in a steady
hover reads a horizontal velocity of 1.2-3.5 cm/s (mean 2.4 cm/s, never below 1 cm/s), its
position wanders by about 2 cm within 6 s, and the altitude it reports AMSL (GLOBAL_POSITION_INT
``alt``, HOME_POSITION) sits 0.10 m above the configured home altitude while ``relative_alt``
reads about -0.01 m (LOCAL_POSITION_NED z +0.011 m). A ground station that builds its frame
from the AMSL altitude therefore sees a landed copter 0.08-0.10 m above the ground.

PX4 1.15 SITL (SIH, measured with tests/support/px4_script.py) reports a resting vehicle's
``relative_alt`` 0.13-0.16 m below its home, and its local frame (LOCAL_POSITION_NED) starts at
the EKF's origin, not at home: HOME_POSITION's x/y/z put home at (-0.36, -0.19, +1.6) m NED
from that origin, so a landed vehicle reads LOCAL_POSITION_NED z = +1.75 m. A ground station
that takes the local frame for home-relative flies it 1.6 m off.

``EstimateNoise`` produces those errors for N vehicles at once, stepped with the physics so a
given seed always gives the same sequence (first-order Gauss-Markov processes; the horizontal
velocity error keeps a floor magnitude and a slowly turning direction). Telemetry adds them to
the truth; guidance, landing detection and the mission executor keep using the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EstimateModel:
    """Sizes of the estimate errors (metres, m/s, seconds); all zero = exact telemetry."""

    alt_bias_m: float = 0.0  # AMSL altitude of home and vehicle above the truth
    alt_bias_spread_m: float = 0.0  # per-vehicle uniform spread of that bias
    rel_alt_bias_m: float = 0.0  # vehicle altitude relative to the reported home
    hvel_mean_mps: float = 0.0  # typical horizontal velocity error magnitude
    hvel_spread_mps: float = 0.0  # its standard deviation
    hvel_floor_mps: float = 0.0  # it never reads below this
    hvel_turn_rad_per_sqrt_s: float = 0.0  # random walk of its direction
    vz_sigma_mps: float = 0.0
    pos_sigma_xy_m: float = 0.0
    pos_sigma_z_m: float = 0.0
    tau_s: float = 1.0  # correlation time of the Gauss-Markov processes
    #: where the local frame's origin (the EKF's) lies from home, ENU metres, and the
    #: per-vehicle uniform spread around it on each axis
    local_origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    local_origin_spread_m: float = 0.0

    @property
    def exact(self) -> bool:
        return self == EstimateModel()


# Measured on ArduCopter 4.7-dev SITL (see the module docstring).
ARDUPILOT_ESTIMATE = EstimateModel(
    alt_bias_m=0.11,
    alt_bias_spread_m=0.01,
    rel_alt_bias_m=-0.01,
    hvel_mean_mps=0.024,
    hvel_spread_mps=0.006,
    hvel_floor_mps=0.012,
    hvel_turn_rad_per_sqrt_s=0.8,
    vz_sigma_mps=0.006,
    pos_sigma_xy_m=0.005,
    pos_sigma_z_m=0.008,
    tau_s=1.5,
)
# Measured on PX4 1.15 SITL (SIH); see the module docstring. Its velocity and position noise
# is not modelled (SIH's EKF reads steadier than ArduCopter's at rest).
PX4_ESTIMATE = EstimateModel(
    rel_alt_bias_m=-0.155,
    local_origin_enu_m=(0.19, 0.36, 1.6),
    local_origin_spread_m=0.3,
)
EXACT_ESTIMATE = EstimateModel()


class EstimateNoise:
    """Estimate errors of N vehicles: ENU position and velocity offsets, home altitude bias."""

    def __init__(self, n: int, model: EstimateModel, seed: int = 0) -> None:
        self.model = model
        self.n = n
        self._enabled = not model.exact  # asked per message: a dataclass comparison each time
        # only constant offsets (PX4's): nothing to step
        self._varies = any(
            (model.hvel_mean_mps, model.hvel_spread_mps, model.hvel_floor_mps,
             model.vz_sigma_mps, model.pos_sigma_xy_m, model.pos_sigma_z_m)
        )  # fmt: skip
        self._rng = np.random.default_rng(seed)
        m = model
        self.home_alt_offset = m.alt_bias_m + m.alt_bias_spread_m * self._rng.uniform(-1, 1, n)
        self.p_offset = np.zeros((n, 3))
        self.v_offset = np.zeros((n, 3))
        self._hvel_dev = self._rng.standard_normal(n)  # unit-variance GM state of the magnitude
        self._heading = self._rng.uniform(0.0, 2 * math.pi, n)
        self._vz = self._rng.standard_normal(n)
        self._pos = self._rng.standard_normal((n, 3))
        #: each vehicle's local-frame origin from its home (ENU m)
        self.local_origin = np.tile(np.asarray(m.local_origin_enu_m, dtype=float), (n, 1))
        if m.local_origin_spread_m:  # drawn only then: other models keep their noise sequence
            self.local_origin += m.local_origin_spread_m * self._rng.uniform(-1, 1, (n, 3))
        self._update_offsets()
        #: a constant error in height only: positions need no second projection
        self.only_height = not self._varies and not np.any(self.p_offset[:, :2])

    @property
    def enabled(self) -> bool:
        return self._enabled

    def step(self, dt: float) -> None:
        """Advance every error process by ``dt`` simulated seconds."""
        if not self._varies:
            return
        m = self.model
        a = math.exp(-dt / max(m.tau_s, 1e-6))
        b = math.sqrt(max(0.0, 1.0 - a * a))
        draw = self._rng.standard_normal((self.n, 6))
        self._hvel_dev = a * self._hvel_dev + b * draw[:, 0]
        self._vz = a * self._vz + b * draw[:, 1]
        self._pos = a * self._pos + b * draw[:, 2:5]
        self._heading += m.hvel_turn_rad_per_sqrt_s * math.sqrt(dt) * draw[:, 5]
        self._update_offsets()

    def _update_offsets(self) -> None:
        m = self.model
        mag = np.clip(
            m.hvel_mean_mps + m.hvel_spread_mps * self._hvel_dev,
            m.hvel_floor_mps,
            m.hvel_mean_mps + 3.0 * m.hvel_spread_mps,
        )
        self.v_offset[:, 0] = mag * np.sin(self._heading)  # east
        self.v_offset[:, 1] = mag * np.cos(self._heading)  # north
        self.v_offset[:, 2] = m.vz_sigma_mps * self._vz
        self.p_offset[:, :2] = m.pos_sigma_xy_m * self._pos[:, :2]
        self.p_offset[:, 2] = m.pos_sigma_z_m * self._pos[:, 2] + m.alt_bias_m + m.rel_alt_bias_m
        # the vehicle's altitude bias follows its home's, so relative_alt keeps rel_alt_bias_m
        self.p_offset[:, 2] += self.home_alt_offset - m.alt_bias_m

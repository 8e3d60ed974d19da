"""Each vehicle's horizontal velocity bias: what it reports against what its positions show.

An autopilot's velocity loop tracks its own velocity *estimate*. Where that estimate is biased
while the position stays anchored to GPS (PX4 SIH reads up to 0.2 m/s East on the ground and
keeps an offset in flight), the vehicle moves at the commanded velocity minus the bias, and a
swarm flown by velocity setpoints arrives early or late against the plan. The bias shows in the
vehicle's own telemetry: the reported velocity integrated over a few seconds differs from the
change in reported position. ``VelocityTrim`` estimates it per vehicle, pure numpy, no I/O:

    bias = sum(decay * (v_mean * dt - dp)) / sum(decay * dt)   (exponential window ``tau_s``)

The sums telescope, so position noise enters as about ``sigma_p / tau_s``, not ``sigma_p / dt``.
The flight subtracts the bias from the velocity the law sees and adds it to the setpoint it
sends, so the vehicle's *true* velocity is what the law asked for. A bias is only used after
``settle_s`` of samples and is capped at ``max_mps``; a position jump (an estimator reset)
restarts the window.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

TAU_S = 3.0  # the averaging window: long against position noise, short against drift
SETTLE_S = 2.0  # samples needed before a vehicle's bias is used
MAX_BIAS_MPS = 0.5  # larger is not an estimate error this trim should hide
MAX_GAP_S = 1.0  # a longer gap between samples restarts the window (link loss, reboot)
#: one interval whose velocity and position disagree by more than this is a position reset
#: of the estimator (PX4 SIH jumps metres at once), not a bias: the window restarts
RESET_MPS = 2.0


class VelocityTrim:
    """Running horizontal velocity-bias estimate for ``n`` vehicles (ENU, m/s)."""

    def __init__(
        self,
        n: int,
        tau_s: float = TAU_S,
        settle_s: float = SETTLE_S,
        max_mps: float = MAX_BIAS_MPS,
    ) -> None:
        self.tau_s, self.settle_s, self.max_mps = tau_s, settle_s, max_mps
        self._t = np.full(n, np.nan)  # vehicle time of the last sample taken
        self._p = np.full((n, 2), np.nan)
        self._v = np.full((n, 2), np.nan)
        self._num = np.zeros((n, 2))  # decayed sum of (v_mean * dt - dp)
        self._den = np.zeros(n)  # decayed sum of dt
        self._span = np.zeros(n)  # seconds of samples since the window (re)started

    def update(self, t: Array, p: Array, v: Array) -> None:
        """Take each vehicle's latest sample: vehicle time ``t`` (N,) in s, position ``p`` and
        velocity ``v`` (N, 3) in the shared ENU frame. Samples already seen, or with NaNs, are
        skipped."""
        t = np.asarray(t, float)
        p2, v2 = np.asarray(p, float)[:, :2], np.asarray(v, float)[:, :2]
        ok = np.isfinite(t) & np.isfinite(p2).all(axis=1) & np.isfinite(v2).all(axis=1)
        dt = t - self._t
        step = ok & np.isfinite(dt) & (dt > 0.0) & (dt <= MAX_GAP_S)
        restart = ok & ~step & ~(np.isfinite(dt) & (dt == 0.0))
        if step.any():
            k = np.flatnonzero(step)
            d = dt[k]
            err = 0.5 * (self._v[k] + v2[k]) * d[:, None] - (p2[k] - self._p[k])
            jump = np.hypot(err[:, 0], err[:, 1]) > RESET_MPS * d
            restart |= np.isin(np.arange(t.size), k[jump])
            k, d, err = k[~jump], d[~jump], err[~jump]
            decay = np.exp(-d / self.tau_s)
            self._num[k] = self._num[k] * decay[:, None] + err
            self._den[k] = self._den[k] * decay + d
            self._span[k] += d
        if restart.any():
            k = np.flatnonzero(restart)
            self._num[k] = 0.0
            self._den[k] = 0.0
            self._span[k] = 0.0
        take = step | restart
        self._t[take] = t[take]
        self._p[take] = p2[take]
        self._v[take] = v2[take]

    @property
    def raw(self) -> Array:
        """(N, 2) the estimate as it stands (NaN before any interval), uncapped."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self._den[:, None] > 0.0, self._num / self._den[:, None], np.nan)

    @property
    def bias(self) -> Array:
        """(N, 3) the bias to use: 0 until settled, capped in magnitude, no vertical part."""
        b = np.nan_to_num(self.raw)
        b[self._span < self.settle_s] = 0.0
        mag = np.hypot(b[:, 0], b[:, 1])
        scale = np.where(mag > self.max_mps, self.max_mps / np.maximum(mag, 1e-12), 1.0)
        out = np.zeros((b.shape[0], 3))
        out[:, :2] = b * scale[:, None]
        return out

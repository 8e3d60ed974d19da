"""Pure state fusion: each vehicle's position in the shared frame from what it reports.

GLOBAL_POSITION_INT is quantised to ~1.1 cm (and 1 cm/s), which at the paper's scale (0.25 m/s,
1.25 cm per tick) adds jitter to the law and length to every sampled path. Each vehicle's
float LOCAL_POSITION_NED is relative to its own home, so it is placed in the shared frame
through that vehicle's HOME_POSITION (converted from lat/lon once; its quantisation is a
constant offset). Where local data is stale, the home unknown, or the two disagree by
``LOCAL_AGREE_M`` or more, GLOBAL_POSITION_INT is used.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs.frames import ned_to_enu
from gcs.link.session.registry import Snapshot
from gcs.swarm.options import LOCAL_AGREE_M, LOCAL_FRESH_S


def fuse_positions(
    now: float,
    snap: Snapshot,
    rows: NDArray[np.intp],
    p_global: NDArray[np.float64],
    v_global: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Positions and velocities (N, 3) of the vehicles at registry ``rows``, and per vehicle
    the gap (m) between local + home and global (NaN where local data was not usable)."""
    home_enu = snap.home_enu[rows]
    local_t = snap.local_time[rows]
    ok = np.isfinite(home_enu).all(axis=1) & (now - local_t < LOCAL_FRESH_S)
    gap = np.full(len(rows), np.nan)
    if not ok.any():
        return p_global, v_global, gap
    p_local = home_enu + ned_to_enu(snap.local_p[rows] - snap.home_local[rows])
    gap = np.where(ok, np.linalg.norm(p_local - p_global, axis=1), np.nan)
    agree = np.where(np.isfinite(gap), gap < LOCAL_AGREE_M, True)
    use = ok & agree
    v_local = ned_to_enu(snap.local_v[rows])
    # telemetry is up to one report old: carry it forward to the tick time
    age = np.clip(now - local_t, 0.0, LOCAL_FRESH_S)[:, None]
    p = np.where(use[:, None], p_local + v_local * age, p_global)
    v = np.where(use[:, None], v_local, v_global)
    return p, v, gap

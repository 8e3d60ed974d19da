"""Local ENU metres <-> latitude/longitude, azimuthal equidistant projection on a sphere.

The emulator keeps every vehicle in one ENU frame anchored at a reference point and reports
GLOBAL_POSITION_INT through this projection. The sphere radius (6 371 000 m) and the
projection match PX4's local map projection, which is also what the ground station uses, so
positions round-trip between the two without either importing the other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

SPHERE_RADIUS_M = 6_371_000.0


def enu_to_geodetic(
    ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float, enu: ArrayLike
) -> tuple[NDArray, NDArray, NDArray]:
    """ENU offsets (..., 3) from the reference point -> (lat_deg, lon_deg, alt_m)."""
    e = np.asarray(enu, dtype=float)
    x = e[..., 0] / SPHERE_RADIUS_M
    y = e[..., 1] / SPHERE_RADIUS_M
    phi0 = np.radians(ref_lat_deg)
    lam0 = np.radians(ref_lon_deg)
    rho = np.hypot(x, y)
    near = rho < 1e-12
    rho_safe = np.where(near, 1.0, rho)
    sin_r, cos_r = np.sin(rho), np.cos(rho)
    arg = cos_r * np.sin(phi0) + y * sin_r * np.cos(phi0) / rho_safe
    phi = np.where(near, phi0, np.arcsin(np.clip(arg, -1.0, 1.0)))
    dlam = np.arctan2(x * sin_r, rho_safe * np.cos(phi0) * cos_r - y * np.sin(phi0) * sin_r)
    lam = lam0 + np.where(near, 0.0, dlam)
    return np.degrees(phi), np.degrees(lam), e[..., 2] + ref_alt_m


def geodetic_to_enu(
    ref_lat_deg: float,
    ref_lon_deg: float,
    ref_alt_m: float,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
) -> NDArray:
    """(lat_deg, lon_deg, alt_m) -> ENU offsets (..., 3) from the reference point."""
    phi = np.radians(np.asarray(lat_deg, dtype=float))
    dlam = np.radians(np.asarray(lon_deg, dtype=float)) - np.radians(ref_lon_deg)
    phi0 = np.radians(ref_lat_deg)
    cos_rho = np.sin(phi0) * np.sin(phi) + np.cos(phi0) * np.cos(phi) * np.cos(dlam)
    rho = np.arccos(np.clip(cos_rho, -1.0, 1.0))
    scale = np.where(rho > 1e-12, rho / np.maximum(np.sin(rho), 1e-300), 1.0)
    north = scale * (np.cos(phi0) * np.sin(phi) - np.sin(phi0) * np.cos(phi) * np.cos(dlam))
    east = scale * np.cos(phi) * np.sin(dlam)
    up = np.asarray(alt_m, dtype=float) - ref_alt_m
    return np.stack(
        np.broadcast_arrays(east * SPHERE_RADIUS_M, north * SPHERE_RADIUS_M, up), axis=-1
    )

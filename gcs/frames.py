"""WGS84 <-> one shared local ENU frame for the whole swarm.

Every vehicle reports LOCAL_POSITION_NED relative to its own home, so the swarm frame is
built from GLOBAL_POSITION_INT instead: latitude/longitude are projected onto the tangent
plane at the scenario origin with the azimuthal equidistant projection on a sphere of
radius 6 371 000 m (the projection PX4 uses for its local frame). Altitude is metres above
the origin altitude, up positive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the shared frame: degrees, degrees, metres AMSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def to_enu(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> NDArray:
        """Geodetic position(s) -> ENU metres, shape (..., 3)."""
        lat = np.radians(np.asarray(lat_deg, dtype=float))
        lon = np.radians(np.asarray(lon_deg, dtype=float))
        lat0, lon0 = np.radians(self.lat_deg), np.radians(self.lon_deg)
        dlon = lon - lon0
        cos_c = np.sin(lat0) * np.sin(lat) + np.cos(lat0) * np.cos(lat) * np.cos(dlon)
        cos_c = np.clip(cos_c, -1.0, 1.0)
        c = np.arccos(cos_c)
        k = np.where(c > 1e-12, c / np.maximum(np.sin(c), 1e-300), 1.0)
        north = k * (np.cos(lat0) * np.sin(lat) - np.sin(lat0) * np.cos(lat) * np.cos(dlon))
        east = k * np.cos(lat) * np.sin(dlon)
        up = np.asarray(alt_m, dtype=float) - self.alt_m
        return np.stack(np.broadcast_arrays(east * EARTH_RADIUS_M, north * EARTH_RADIUS_M, up), -1)

    def to_geodetic(self, enu: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """ENU metres, shape (..., 3) -> (lat_deg, lon_deg, alt_m)."""
        p = np.asarray(enu, dtype=float)
        x = p[..., 0] / EARTH_RADIUS_M
        y = p[..., 1] / EARTH_RADIUS_M
        lat0, lon0 = np.radians(self.lat_deg), np.radians(self.lon_deg)
        c = np.hypot(x, y)
        sin_c, cos_c = np.sin(c), np.cos(c)
        safe_c = np.where(c > 1e-12, c, 1.0)
        lat = np.where(
            c > 1e-12,
            np.arcsin(np.clip(cos_c * np.sin(lat0) + y * sin_c * np.cos(lat0) / safe_c, -1, 1)),
            lat0,
        )
        lon = lon0 + np.where(
            c > 1e-12,
            np.arctan2(x * sin_c, c * np.cos(lat0) * cos_c - y * np.sin(lat0) * sin_c),
            0.0,
        )
        return np.degrees(lat), np.degrees(lon), p[..., 2] + self.alt_m


def enu_to_ned(v: ArrayLike) -> NDArray:
    """ENU vector(s) -> NED (north, east, down)."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], -1)


def ned_to_enu(v: ArrayLike) -> NDArray:
    """NED vector(s) -> ENU (east, north, up)."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], -1)

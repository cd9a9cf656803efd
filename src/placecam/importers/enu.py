"""Geodetic (WGS84 latitude, longitude, ellipsoidal height) to local tangent-plane coordinates.

ECEF is exact for the WGS84 ellipsoid; ENU/NED are the rotation of the ECEF offset from the
origin into the tangent plane at the origin (no map projection, no pyproj). Angles in degrees,
lengths in metres; arrays broadcast, so ``lat``, ``lon``, ``h`` may be scalars or [N].
"""

from __future__ import annotations

import numpy as np

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(lat_deg, lon_deg, h_m) -> np.ndarray:
    """ECEF coordinates [..., 3] of geodetic points."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(h_m, dtype=np.float64)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * np.sin(lat)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_enu_rotation(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """The 3x3 rotation taking ECEF offsets to (east, north, up) at the origin."""
    lat0, lon0 = np.radians(lat0_deg), np.radians(lon0_deg)
    sl, cl = np.sin(lat0), np.cos(lat0)
    so, co = np.sin(lon0), np.cos(lon0)
    return np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )


def geodetic_to_enu(lat_deg, lon_deg, h_m, lat0_deg: float, lon0_deg: float, h0_m: float = 0.0):
    """(east, north, up) [..., 3] in metres of geodetic points, relative to the origin."""
    d = geodetic_to_ecef(lat_deg, lon_deg, h_m) - geodetic_to_ecef(lat0_deg, lon0_deg, h0_m)
    return d @ ecef_to_enu_rotation(lat0_deg, lon0_deg).T


def enu_to_ned(enu: np.ndarray) -> np.ndarray:
    """(east, north, up) -> (north, east, down)."""
    enu = np.asarray(enu, dtype=np.float64)
    return np.stack([enu[..., 1], enu[..., 0], -enu[..., 2]], axis=-1)


def geodetic_to_ned(lat_deg, lon_deg, h_m, lat0_deg: float, lon0_deg: float, h0_m: float = 0.0):
    """(north, east, down) [..., 3] in metres of geodetic points, relative to the origin."""
    return enu_to_ned(geodetic_to_enu(lat_deg, lon_deg, h_m, lat0_deg, lon0_deg, h0_m))


def enu_to_geodetic(enu: np.ndarray, lat0_deg: float, lon0_deg: float, h0_m: float = 0.0):
    """Inverse of :func:`geodetic_to_enu` (iterative, sub-millimetre): returns lat, lon, h."""
    enu = np.asarray(enu, dtype=np.float64)
    ecef = enu @ ecef_to_enu_rotation(lat0_deg, lon0_deg) + geodetic_to_ecef(lat0_deg, lon0_deg, h0_m)
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    h = np.zeros_like(p)
    for _ in range(10):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    return np.degrees(lat), np.degrees(lon), h

"""Lighting, season, weather and sensor settings of each traverse (what does not persist).

Mapping and training are driven in August, the query in October (lower sun from another
direction, autumn foliage, longer exposure), the time-gap query years later in rain
(overcast light, fog, wet road, low contrast, long exposure). Foliage moves in the wind:
``sway`` is the amplitude of a smooth world-anchored warp of leaf textures (in texture
units, about 5 m each: 0.01-0.018 is 5-9 cm), ``sway_phase`` its phase at the first frame;
the phase advances by ``SWAY_PHASE_PER_FRAME`` per frame, so leaves never line up exactly
between frames or traverses (SIFT on trees is unstable, as on real foliage). Values are
linear factors on the rendered colour (0-1); noise sigmas are in the same unit (1/255 = one
grey level). ``fog_density`` is the atmosphere's extinction per metre (visibility about
3 / density: ~3.7 km in August, ~2.3 km on the October day, ~500 m in the rain).
"""

from __future__ import annotations

import numpy as np


def _sun(azimuth_deg: float, elevation_deg: float) -> tuple[float, float, float]:
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return (float(np.cos(e) * np.sin(a)), float(np.cos(e) * np.cos(a)), float(np.sin(e)))


# azimuth measured from north (y) towards east (x)
CONDITIONS: dict[str, dict] = {
    "mapping": dict(
        date="2017-08-04",
        sun=_sun(140, 52),
        sun_strength=0.75,
        ambient=0.42,
        season=0.0,
        sway=0.01,
        sway_phase=0.0,
        fog_density=0.0008,
        haze=(0.72, 0.78, 0.86),
        wet=0.0,
        exposure=1.05,
        contrast=1.0,
        read_noise=0.008,
        shot_noise=0.025,
        vignette=0.25,
        exposure_s=0.002,
        sky_zenith=(0.35, 0.55, 0.85),
        sky_horizon=(0.75, 0.82, 0.92),
    ),
    "training": dict(
        date="2017-08-04",
        sun=_sun(215, 46),
        sun_strength=0.72,
        ambient=0.44,
        season=0.0,
        sway=0.012,
        sway_phase=2.0,
        fog_density=0.001,
        haze=(0.74, 0.79, 0.86),
        wet=0.0,
        exposure=1.0,
        contrast=1.0,
        read_noise=0.008,
        shot_noise=0.025,
        vignette=0.25,
        exposure_s=0.002,
        sky_zenith=(0.36, 0.56, 0.86),
        sky_horizon=(0.76, 0.83, 0.92),
    ),
    "query": dict(
        date="2017-10-26",
        sun=_sun(200, 27),
        sun_strength=0.62,
        ambient=0.40,
        season=0.8,
        sway=0.018,
        sway_phase=4.0,
        fog_density=0.0013,
        haze=(0.70, 0.72, 0.76),
        wet=0.0,
        exposure=1.12,
        contrast=0.92,
        read_noise=0.011,
        shot_noise=0.03,
        vignette=0.28,
        exposure_s=0.004,
        sky_zenith=(0.42, 0.55, 0.75),
        sky_horizon=(0.78, 0.78, 0.80),
    ),
    "query_timegap": dict(
        date="2022-05-03",
        sun=_sun(120, 40),
        sun_strength=0.12,
        ambient=0.72,
        season=0.15,
        sway=0.015,
        sway_phase=5.5,
        fog_density=0.006,
        haze=(0.58, 0.60, 0.63),
        wet=1.0,
        exposure=1.0,
        contrast=0.7,
        read_noise=0.016,
        shot_noise=0.04,
        vignette=0.3,
        exposure_s=0.008,
        sky_zenith=(0.55, 0.57, 0.60),
        sky_horizon=(0.66, 0.67, 0.69),
    ),
}

AUTO_EXPOSURE_SIGMA = 0.07  # frame-to-frame auto-exposure wander (log gain, AR(1))
CAMERA_GAIN_SIGMA = 0.04  # per-camera gain offset (log)
JPEG_QUALITY = 88
SWAY_PHASE_PER_FRAME = 0.6  # radians per frame (about 1 m): gusts at a few Hz


def exposure_series(rng: np.random.Generator, n: int, corr: float = 0.95) -> np.ndarray:
    """Auto-exposure gain per frame: log-AR(1) with stationary sigma AUTO_EXPOSURE_SIGMA."""
    e = np.empty(n)
    x = rng.normal(0, AUTO_EXPOSURE_SIGMA)
    for i in range(n):
        x = corr * x + np.sqrt(1 - corr**2) * rng.normal(0, AUTO_EXPOSURE_SIGMA)
        e[i] = x
    return np.exp(e)

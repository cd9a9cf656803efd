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

# The fleet's traverses (the ``fleet`` scenarios): one route driven again and again over five
# years, each drive on its own date, in its season and weather. Each is a weather template
# below with its own sun (azimuth, elevation from north towards east), wind phase and date;
# the world each one sees is the world at its date (``World.mesh(date)``: every change event
# up to it, ``synth/changes.py``).
FLEET_TEMPLATES: dict[str, dict] = {
    "summer": CONDITIONS["training"],
    "autumn": CONDITIONS["query"],
    "rain": CONDITIONS["query_timegap"],
    "overcast": dict(
        CONDITIONS["training"], sun_strength=0.25, ambient=0.62, season=0.1, fog_density=0.003,
        haze=(0.66, 0.68, 0.72), contrast=0.82, read_noise=0.012, shot_noise=0.032,
        exposure_s=0.005, sky_zenith=(0.6, 0.62, 0.66), sky_horizon=(0.7, 0.71, 0.73)),
    "winter": dict(
        CONDITIONS["query"], sun_strength=0.55, ambient=0.46, season=1.0, fog_density=0.002,
        haze=(0.74, 0.76, 0.8), contrast=0.88, exposure=1.08, exposure_s=0.004,
        sky_zenith=(0.46, 0.58, 0.78), sky_horizon=(0.8, 0.82, 0.86)),
}
# name, date, weather, sun azimuth and elevation (deg), hour of the first frame (local)
FLEET_SCHEDULE: tuple[tuple[str, str, str, float, float, float], ...] = (
    ("fleet00", "2017-08-11", "summer", 215, 46, 14.0),
    ("fleet01", "2017-10-26", "autumn", 200, 27, 13.5),
    ("fleet02", "2018-03-14", "overcast", 150, 35, 10.5),
    ("fleet03", "2018-07-20", "summer", 170, 58, 12.5),
    ("fleet04", "2019-01-17", "winter", 190, 16, 12.0),
    ("fleet05", "2019-09-05", "rain", 120, 40, 9.0),
    ("fleet06", "2020-05-28", "summer", 250, 38, 16.5),
    ("fleet07", "2020-11-12", "overcast", 205, 20, 13.0),
    ("fleet08", "2021-08-19", "summer", 265, 24, 18.0),
    ("fleet09", "2022-05-03", "rain", 120, 40, 9.5),
)
FLEET_TRAVERSES = tuple(row[0] for row in FLEET_SCHEDULE)


def _fleet_conditions() -> dict[str, dict]:
    """The conditions of each fleet traverse, from its template, date, sun and wind phase."""
    out = {}
    for k, (name, date, weather, az, el, hour) in enumerate(FLEET_SCHEDULE):
        out[name] = dict(FLEET_TEMPLATES[weather], date=date, weather=weather, hour=hour,
                         sun=_sun(az, el), sway_phase=round(1.3 * k + 0.7, 3))
    return out


CONDITIONS.update(_fleet_conditions())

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

"""The synthetic multi-camera driving world: placecam's embedded default dataset.

A procedural route through five environment types (highway, airport, urban, university,
suburban) is driven four times by a car with four cameras (FL, FR, SL, SR); every image is
rendered (moderngl, headless EGL) and each traverse is written as a kapture dataset.

    from placecam.synth import generate

    if __name__ == "__main__":  # generate() starts renderer processes (one per core)
        paths = generate("out", scenario="tiny", seed=0)   # {"mapping": Path, ...}

Modules: ``textures`` (procedural texture layers), ``environments`` (the five types),
``route`` (centreline), ``scene`` (layout and geometry), ``mesh`` (triangles), ``rig``
(cameras and calibration), ``conditions`` (lighting, season, weather, sensor), ``traverses``
(trajectories, GNSS, traffic), ``render`` (the rasterizer), ``writer`` (``generate``),
``render_frames`` (frames to JPEG files, in renderer processes), ``scenarios`` (tiny, demo,
paper), ``contact`` (contact sheet).

The world's difficulty calibration (localizability, measured through the pipeline's own
features, mapping and localization stages) is :mod:`placecam.calibration`, outside this
package: synth imports nothing from the rest of placecam but ``placecam.data``,
``placecam.utils`` and ``placecam.errors``.
"""

from .scenarios import ALL_TRAVERSES, SCENARIOS, Scenario
from .writer import build, generate

__all__ = ["ALL_TRAVERSES", "SCENARIOS", "Scenario", "build", "generate"]

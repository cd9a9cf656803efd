"""The route: a gently curving centreline, and the road-frame <-> world mapping.

A point of the world is addressed in the road frame by ``s`` (metres along the centreline)
and ``d`` (metres to the left of it). The world frame is local metric: x east, y north,
z up, metres; the route starts at the origin heading east.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Route:
    """Centreline sampled every ``step`` metres from ``s0`` to ``s1``."""

    s: np.ndarray  # [N]
    xy: np.ndarray  # [N x 2]
    heading: np.ndarray  # [N] radians, 0 = east, counter-clockwise

    @classmethod
    def generate(
        cls, rng: np.random.Generator, s0: float, s1: float, curvature_of_s, step: float = 0.5
    ) -> Route:
        """Integrate a smooth random curvature; ``curvature_of_s(s)`` gives the max |kappa|."""
        s = np.arange(s0, s1 + step, step)
        ctrl_s = np.arange(s0 - 100.0, s1 + 200.0, 60.0)
        ctrl_k = rng.uniform(-1.0, 1.0, len(ctrl_s))
        k = np.interp(s, ctrl_s, ctrl_k)
        # smooth with a 60 m window so the road has no kinks
        w = int(60 / step) | 1
        k = np.convolve(np.pad(k, w // 2, mode="edge"), np.ones(w) / w, mode="valid")
        k = k * curvature_of_s(s)
        heading = np.concatenate([[0.0], np.cumsum(k[:-1] * step)])
        i0 = int(np.argmin(np.abs(s)))
        heading -= heading[i0]
        xy = np.zeros((len(s), 2))
        dxy = np.stack([np.cos(heading), np.sin(heading)], 1) * step
        xy[1:] = np.cumsum(dxy[:-1], 0)
        xy -= xy[i0]
        return cls(s=s, xy=xy, heading=heading)

    def frame(self, s):
        """Centre point [.. x 2], tangent [.. x 2], left normal [.. x 2], heading at ``s``."""
        s = np.asarray(s, dtype=np.float64)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        c = np.stack([x, y], -1)
        t = np.stack([np.cos(h), np.sin(h)], -1)
        n = np.stack([-np.sin(h), np.cos(h)], -1)
        return c, t, n, h

    def to_world(self, s, d) -> np.ndarray:
        """Road frame (s, d) -> world xy."""
        c, _, n, _ = self.frame(s)
        return c + np.asarray(d, dtype=np.float64)[..., None] * n

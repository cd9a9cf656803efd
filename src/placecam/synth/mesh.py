"""Triangle soup of textured quads, grouped in chunks along the route for culling.

Vertex layout (14 float32): position xyz, normal xyz, uv, texture layer, tint rgb,
material flags (1 = foliage: recoloured by season; 2 = alpha-tested), grime amplitude.
"""

from __future__ import annotations

import numpy as np

from .textures import LAYER_INDEX, LAYERS

VERTEX_FLOATS = 14
MAT_COL, GRIME_COL = 12, 13  # the columns of the material flags and the grime amplitude
FOLIAGE = 1.0
ALPHA = 2.0
UP = np.array([0.0, 0.0, 1.0])


def is_foliage(mat: np.ndarray) -> np.ndarray:
    """Whether material values (flags + autumn shade / 1000) carry the foliage flag."""
    return np.floor(np.asarray(mat) + 1e-4) % 2 > 0.5


GROUND_CHUNK = 10**9  # chunk id of the ground plane under everything: always drawn


class MeshBuilder:
    """Collects quads per chunk index; ``build`` returns one vertex array sorted by chunk.

    ``chunks``: build only these chunks (the ground plane's always); a quad of another one is
    dropped before any of its geometry is computed. A kept chunk holds exactly the quads, in
    the same order, that it holds without ``chunks``.
    """

    def __init__(self, chunk_m: float, s_min: float, chunks: frozenset[int] | None = None):
        self.chunk_m = chunk_m
        self.s_min = s_min
        self.chunks = chunks
        self.parts: dict[int, list[np.ndarray]] = {}
        self.alpha_parts: dict[int, list[np.ndarray]] = {}  # alpha-tested (drawn after the opaque)

    def chunk_of(self, s: float) -> int:
        return int((s - self.s_min) // self.chunk_m)

    def keeps(self, s: float) -> bool:
        """Whether quads at route position ``s`` are built (see ``chunks``)."""
        return self.chunks is None or self.chunk_of(s) in self.chunks

    def quad(
        self,
        s: float,
        corners,
        uvs,
        layer: str,
        tint=(1, 1, 1),
        mat: float = 0.0,
        grime: float = 0.0,
        normal=None,
    ) -> None:
        """Corners [4 x 3] counter-clockwise seen from the front: bl, br, tr, tl."""
        if not self.keeps(s):
            return
        c = np.asarray(corners, np.float64)
        if normal is None:
            normal = np.cross(c[1] - c[0], c[3] - c[0])
            nn = np.linalg.norm(normal)
            normal = normal / nn if nn > 0 else UP
        uv = np.asarray(uvs, np.float64)
        idx = [0, 1, 2, 0, 2, 3]
        v = np.empty((6, VERTEX_FLOATS), np.float32)
        v[:, 0:3] = c[idx]
        v[:, 3:6] = normal
        v[:, 6:8] = uv[idx]
        v[:, 8] = LAYER_INDEX[layer]
        v[:, 9:12] = tint
        v[:, MAT_COL] = mat
        v[:, GRIME_COL] = grime
        target = self.alpha_parts if mat >= ALPHA else self.parts
        target.setdefault(self.chunk_of(s), []).append(v)

    def wall(
        self,
        s,
        a,
        b,
        z0,
        z1,
        layer,
        u_off=0.0,
        v_off=0.0,
        tint=(1, 1, 1),
        mat=0.0,
        grime=0.0,
        out=0.0,
    ):
        """Vertical rectangle from a to b (xy), seen from its front: a on the viewer's left.

        The outward normal is cross(b - a, up); u runs along a->b, v up, in layer repeats.
        """
        if not self.keeps(s):
            return
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        su, sv = LAYERS[layer]
        length, n2 = _span(a, b)
        if length < 1e-6:
            return
        a = a + out * n2
        b = b + out * n2
        corners = [[a[0], a[1], z0], [b[0], b[1], z0], [b[0], b[1], z1], [a[0], a[1], z1]]
        u0, u1 = u_off, u_off + length / su
        v0, v1 = v_off + z0 / sv, v_off + z1 / sv
        self.quad(
            s,
            corners,
            [[u0, v0], [u1, v0], [u1, v1], [u0, v1]],
            layer,
            tint,
            mat,
            grime,
            normal=np.array([n2[0], n2[1], 0.0]),
        )

    def board(
        self,
        s,
        a,
        b,
        z0,
        z1,
        layer,
        thickness,
        u_off=0.0,
        tint=(1, 1, 1),
        grime=0.0,
        back_tint=(0.5, 0.5, 0.5),
    ):
        """A flat board (a sign, a billboard) from a to b (xy), ``thickness`` m deep: ``layer``
        on the front, seen with a on the viewer's left; plain paint on the back and the four
        edges, so no two faces share a plane."""
        if not self.keeps(s):
            return
        a = np.asarray(a, np.float64)
        b = np.asarray(b, np.float64)
        length, n2 = _span(a, b)  # n2: the front's outward normal
        if length < 1e-6:
            return
        h = thickness / 2
        self.wall(s, a, b, z0, z1, layer, u_off=u_off, tint=tint, grime=grime, out=h)
        self.wall(s, b, a, z0, z1, "paint", tint=back_tint, out=h)
        fa, fb, ba, bb = a + h * n2, b + h * n2, a - h * n2, b - h * n2
        self.wall(s, fb, bb, z0, z1, "paint", tint=back_tint)  # the end at b
        self.wall(s, ba, fa, z0, z1, "paint", tint=back_tint)  # the end at a
        rim = [fa, fb, bb, ba]
        uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
        self.quad(s, [[*p, z1] for p in rim], uv, "paint", back_tint, normal=UP)
        self.quad(s, [[*p, z0] for p in rim], uv, "paint", back_tint, normal=-UP)

    def ground(self, s, pts, layer, z=0.0, tint=(1, 1, 1), grime=0.0, uv_scale=None, mat=0.0):
        """Horizontal quad from 4 xy points (counter-clockwise from above), UV = world xy."""
        if not self.keeps(s):
            return
        su, sv = uv_scale or LAYERS[layer]
        p = np.asarray(pts, np.float64)
        corners = np.c_[p, np.full(4, z)]
        self.quad(s, corners, p / [su, sv], layer, tint, mat, grime, normal=UP)

    def box(
        self,
        s,
        centre_xy,
        heading,
        length,
        width,
        z0,
        z1,
        layer,
        tint=(1, 1, 1),
        u_off=0.0,
        v_off=0.0,
        grime=0.0,
        roof_layer=None,
        side_layer=None,
        mat=0.0,
    ):
        """An oriented box: footprint centred at centre_xy, long axis along ``heading``."""
        if not self.keeps(s):
            return
        t = np.array([np.cos(heading), np.sin(heading)])
        n = np.array([-np.sin(heading), np.cos(heading)])
        c = np.asarray(centre_xy, np.float64)
        hl, hw = length / 2, width / 2
        p = [c - hl * t - hw * n, c + hl * t - hw * n, c + hl * t + hw * n, c - hl * t + hw * n]
        for i in range(4):
            lay = layer if (i % 2 == 0 or side_layer is None) else side_layer
            self.wall(
                s,
                p[i],
                p[(i + 1) % 4],
                z0,
                z1,
                lay,
                u_off + 0.37 * i,
                v_off,
                tint,
                grime=grime,
                mat=mat,
            )
        self.ground(s, p, roof_layer or layer, z=z1, tint=tint, mat=mat)

    def build(self, alpha: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices [V x 14] float32, chunk ids [C], first vertex of each chunk [C + 1]).

        ``alpha``: the alpha-tested quads instead of the opaque ones.
        """
        parts = self.alpha_parts if alpha else self.parts
        keys = sorted(parts)
        arrays, starts, n = [], [0], 0
        for k in keys:
            a = np.concatenate(parts[k])
            arrays.append(a)
            n += len(a)
            starts.append(n)
        verts = np.concatenate(arrays) if arrays else np.zeros((0, VERTEX_FLOATS), np.float32)
        return verts, np.asarray(keys, np.int64), np.asarray(starts, np.int64)


def _span(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Length of a -> b (xy) and the outward normal of a wall along it, cross(b - a, up)."""
    r = b - a
    length = float(np.hypot(*r))
    if length < 1e-6:
        return length, np.zeros(2)
    return length, np.array([r[1], -r[0]]) / length

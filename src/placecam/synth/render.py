"""Rasterizer of the synthetic world: moderngl with a standalone (headless) EGL context.

Two passes per image. The scene pass draws textured, sun-lit, fogged triangles into a colour
and a depth texture, and then the sky where nothing was drawn. The sensor pass turns that
into what a camera records: motion blur from the depth and the camera's own motion during
the exposure, exposure gain, contrast (rain), vignetting, and shot plus read noise from a
per-image seeded hash.

For speed on a software rasterizer (Mesa's llvmpipe), which runs both sides of a shader's
branches, each kind of surface has its own program (with or without the stain lookups, the
foliage colouring, ``discard``), the surfaces go near to far (the ground plane last) so that
early depth rejection spares their shading, and the sky is shaded only where the depth test
leaves it room (docs/synth.md has the measurements). The projection
is the pinhole model of the camera itself, with COLMAP's pixel convention (the centre of
the top-left pixel is at (0.5, 0.5)), so the images agree with the intrinsics to the pixel.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import PlacecamError
from .mesh import GRIME_COL, GROUND_CHUNK, MAT_COL, is_foliage
from .textures import LAYER_INDEX

_SCENE_VS = """
#version 330
uniform mat3 R; uniform vec3 t; uniform vec4 K; uniform vec2 size;
uniform float near; uniform float far;
in vec3 in_pos; in vec3 in_nrm; in vec2 in_uv; in float in_layer; in vec3 in_tint;
in float in_mat; in float in_grime;
out vec3 v_world; out vec3 v_nrm; out vec2 v_uv; flat out float v_layer; out vec3 v_tint;
flat out float v_mat; out float v_grime; out float v_dist;
void main() {
    vec3 pc = R * in_pos + t;
    float x = (2.0 * K.x / size.x) * pc.x + (2.0 * K.z / size.x - 1.0) * pc.z;
    float y = -((2.0 * K.y / size.y) * pc.y + (2.0 * K.w / size.y - 1.0) * pc.z);
    float z = (far + near) / (far - near) * pc.z - 2.0 * far * near / (far - near);
    gl_Position = vec4(x, y, z, pc.z);
    v_world = in_pos; v_nrm = in_nrm; v_uv = in_uv; v_layer = in_layer; v_tint = in_tint;
    v_mat = in_mat; v_grime = in_grime; v_dist = length(pc);
}
"""

_SCENE_FS = """
uniform sampler2DArray tex;
uniform vec3 sun; uniform float sun_strength; uniform float ambient;
uniform float season; uniform float sway; uniform float sway_phase; uniform float noise_layer;
uniform vec3 haze; uniform float fog_density; uniform float wet;
in vec3 v_world; in vec3 v_nrm; in vec2 v_uv; flat in float v_layer; in vec3 v_tint;
flat in float v_mat; in float v_grime; in float v_dist;
out vec4 f_color;
void main() {
    vec2 uv = v_uv;
#ifdef FOLIAGE
    float autumn = fract(v_mat + 1e-4) * 1000.0;
    if (sway > 0.0) {
        // leaves in the wind: a smooth world-anchored warp of the foliage texture whose phase
        // changes from frame to frame and traverse to traverse (foliage never matches exactly)
        uv += sway * vec2(sin(dot(v_world, vec3(2.3, 1.7, 2.9)) + sway_phase),
                          sin(dot(v_world, vec3(-1.9, 2.6, 2.1)) + 1.37 * sway_phase));
    }
#endif
    vec4 c = texture(tex, vec3(uv, v_layer));
#ifdef ALPHA_TEST
    if (c.a < 0.5) discard;
#endif
    vec3 col = c.rgb * v_tint;
#ifdef FOLIAGE
    float lum = dot(col, vec3(0.3, 0.59, 0.11));
    vec3 fall = lum * vec3(1.9, 1.05, 0.35);
    col = mix(col, fall, clamp(season * autumn, 0.0, 1.0));
#endif
    vec3 n = normalize(v_nrm);
#ifdef STAINS
    // world-anchored stains: two scales of the grey noise layer, 4.8 m and 58 m periods
    // (not commensurate), so the pattern does not repeat along a street
    vec2 w = abs(n.z) > 0.5 ? v_world.xy : vec2(v_world.x + v_world.y, v_world.z);
    float g = texture(tex, vec3(w * 0.21, noise_layer)).r
            + 0.8 * (texture(tex, vec3(w * 0.0173 + 0.31, noise_layer)).r - 0.5);
    col *= 1.0 + v_grime * 0.9 * (g - 0.5);
#endif
    float ndl = dot(n, sun);
#ifdef FOLIAGE
    ndl = abs(ndl) * 0.6 + 0.2;
#endif
    float light = ambient + sun_strength * max(ndl, 0.0);
    col *= light;
    if (wet > 0.0 && n.z > 0.9) col *= (1.0 - 0.35 * wet);
    float f = exp(-fog_density * v_dist);
    col = mix(haze, col, f);
    f_color = vec4(col, 1.0);
}
"""


def _scene_fs(kind: SurfaceKind) -> str:
    """The scene fragment shader compiled for one kind of surface (no run-time branches)."""
    defines = [
        name
        for name, on in (
            ("ALPHA_TEST", kind.alpha),
            ("STAINS", kind.stained),
            ("FOLIAGE", kind.foliage),
        )
        if on
    ]
    return "#version 330\n" + "".join(f"#define {d}\n" for d in defines) + _SCENE_FS


_SKY_VS = """
#version 330
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 1.0, 1.0); }  // at the far plane: only where empty
"""

_SKY_FS = """
#version 330
uniform mat3 Rt; uniform vec4 K; uniform vec2 size;
uniform vec3 sun; uniform vec3 sky_zenith; uniform vec3 sky_horizon;
out vec4 f_color;
void main() {
    vec2 img = vec2(gl_FragCoord.x, size.y - gl_FragCoord.y);  // image coords, y down
    vec3 w = normalize(Rt * vec3((img.x - K.z) / K.x, (img.y - K.w) / K.y, 1.0));
    float el = clamp(w.z, 0.0, 1.0);
    vec3 col = mix(sky_horizon, sky_zenith, pow(el, 0.6));
    col += vec3(1.0, 0.95, 0.8) * 0.5 * pow(max(dot(w, sun), 0.0), 64.0);
    f_color = vec4(col, 1.0);
}
"""

_POST_VS = """
#version 330
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 0.0, 1.0); }
"""

_POST_FS = """
#version 330
uniform sampler2D color; uniform sampler2D depth;
uniform vec4 K; uniform vec2 size; uniform float near; uniform float far;
uniform vec3 blur; uniform float exposure; uniform float contrast;
uniform float read_noise; uniform float shot_noise; uniform ivec2 noise_offset;
uniform sampler2D noise; uniform float vignette;
out vec4 f_color;
vec2 to_tex(vec2 img) { return vec2(img.x / size.x, 1.0 - img.y / size.y); }
vec2 project(vec3 p) { return vec2(K.x * p.x / p.z + K.z, K.y * p.y / p.z + K.w); }
void main() {
    vec2 img = vec2(gl_FragCoord.x, size.y - gl_FragCoord.y);  // image coords, y down
    ivec2 pix = ivec2(gl_FragCoord.xy);
    float d = texelFetch(depth, pix, 0).r;
    vec3 col;
    if (d >= 1.0) {
        col = texelFetch(color, pix, 0).rgb;  // sky, drawn by the scene pass
    } else {
        vec3 ray = vec3((img.x - K.z) / K.x, (img.y - K.w) / K.y, 1.0);
        float zn = 2.0 * d - 1.0;
        float z = 2.0 * near * far / (far + near - zn * (far - near));
        vec3 p = ray * z;
        vec2 a = project(p - 0.5 * blur);
        vec2 b = project(p + 0.5 * blur);
        if (length(b - a) > 40.0) b = a + normalize(b - a) * 40.0;
        col = vec3(0.0);
        // bilinear taps along the streak, about 2 px apart and at most 4: a streak of up to
        // 1 px gets one tap (no blur), one of 1-3 px two, 3-5 px three, longer ones four
        // (world version 5; version 4 left streaks under 2 px unblurred)
        int N = clamp(int(ceil(0.5 * length(b - a) + 0.5)), 1, 4);
        for (int i = 0; i < N; i++) {
            vec2 q = mix(a, b, (float(i) + 0.5) / float(N));
            col += texture(color, to_tex(q)).rgb;
        }
        col /= float(N);
    }
    col *= exposure;
    vec2 r = (img - K.zw) / size;
    col *= 1.0 - vignette * dot(r, r) * 2.0;
    col = mix(vec3(0.42), col, contrast);
    // per-image noise: a fixed Gaussian noise texture read at a seeded random offset
    ivec2 ip = (ivec2(gl_FragCoord.xy) + noise_offset) % 1024;
    vec3 g = (texelFetch(noise, ip, 0).rgb - 0.5) * (255.0 / 40.0);
    vec3 sigma = sqrt(read_noise * read_noise + shot_noise * shot_noise * max(col, 0.0));
    col += sigma * mix(vec3(g.x), g, 0.3);  // mostly luminance noise, some chroma
    f_color = vec4(clamp(col, 0.0, 1.0), 1.0);
}
"""


class RendererUnavailable(PlacecamError):
    """No headless OpenGL (EGL) context could be created on this machine."""


def create_context():
    """A standalone EGL context, or a clear error saying what is missing."""
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover
        raise RendererUnavailable(f"moderngl is not installed ({exc})") from exc
    os.environ.setdefault("LIBGL_ALWAYS_SOFTWARE", "0")
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:
        raise RendererUnavailable(
            "could not create a headless OpenGL 3.3 context through EGL "
            f"({exc}). The synthetic world needs EGL and an OpenGL driver, e.g. Mesa's "
            "llvmpipe (Debian/Ubuntu packages libegl1 and libgl1-mesa-dri)."
        ) from exc


class _Program:
    """A compiled shader program and its active uniforms (looked up once)."""

    def __init__(self, ctx, vertex_shader: str, fragment_shader: str):
        import moderngl

        self.prog = ctx.program(vertex_shader=vertex_shader, fragment_shader=fragment_shader)
        members = {name: self.prog[name] for name in self.prog}
        self.uniforms = {n: m for n, m in members.items() if isinstance(m, moderngl.Uniform)}
        self.attributes = {n for n, m in members.items() if isinstance(m, moderngl.Attribute)}

    def set(self, values: dict) -> None:
        """Write every uniform the program uses (the compiler drops the ones it does not)
        from ``values``, which must hold them all; bytes are written raw (matrices)."""
        missing = self.uniforms.keys() - values.keys()
        if missing:
            raise RuntimeError(f"no value for the shader uniforms {sorted(missing)}")
        for name, u in self.uniforms.items():
            v = values[name]
            if isinstance(v, bytes):
                u.write(v)
            else:
                u.value = v


# the route drawn around a camera: the chunks from this far behind it to this far ahead
S_BEHIND_M = 120.0
S_AHEAD_M = 450.0
_ATTRIBUTES = ("in_pos", "in_nrm", "in_uv", "in_layer", "in_tint", "in_mat", "in_grime")


class Renderer:
    """Renders the world through one pinhole camera model at a time."""

    def __init__(
        self, width: int, height: int, textures: np.ndarray, near: float = 0.5, far: float = 700.0
    ):
        import moderngl

        self.ctx = create_context()
        self.width, self.height = int(width), int(height)
        self.near, self.far = near, far
        ctx = self.ctx
        L, S = textures.shape[0], textures.shape[1]
        data = np.ascontiguousarray(textures[:, ::-1])  # GL's t = 0 is the bottom row
        self.tex = ctx.texture_array((S, S, L), 4, data.tobytes())
        self.tex.build_mipmaps()
        # bilinear within the nearest mip level: trilinear (LINEAR_MIPMAP_LINEAR) cost 12 % of
        # the image time on llvmpipe, and its level blending is lost in sensor noise and blur
        self.tex.filter = (moderngl.LINEAR_MIPMAP_NEAREST, moderngl.LINEAR)
        self.tex.anisotropy = 1.0
        self.noise_layer = LAYER_INDEX["noise"]
        # one scene program per kind of surface, compiled when first needed: llvmpipe runs
        # both sides of a branch, so each program holds only what its surfaces use (the two
        # stain lookups, the foliage colouring and sway, ``discard``, which would stop early
        # depth rejection)
        self.progs: dict[SurfaceKind, _Program] = {}
        tri = np.array([-1, -1, 3, -1, -1, 3], np.float32)
        tri_vbo = ctx.buffer(tri.tobytes())
        self.sky = _Program(ctx, _SKY_VS, _SKY_FS)
        self.sky_vao = ctx.vertex_array(self.sky.prog, [(tri_vbo, "2f", "in_pos")])
        self.post = _Program(ctx, _POST_VS, _POST_FS)
        self.post_vao = ctx.vertex_array(self.post.prog, [(tri_vbo, "2f", "in_pos")])
        self.color = ctx.texture((self.width, self.height), 4)
        self.color.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.color.repeat_x = self.color.repeat_y = False
        self.depth = ctx.depth_texture((self.width, self.height))
        self.depth.repeat_x = self.depth.repeat_y = False
        self.depth.compare_func = ""  # sample depth values, not comparisons
        self.fbo = ctx.framebuffer([self.color], self.depth)
        self.out = ctx.simple_framebuffer((self.width, self.height), components=4)
        g = np.random.default_rng(12345).normal(128, 40, (1024, 1024, 4))
        self.noise_tex = ctx.texture((1024, 1024), 4, np.clip(g, 0, 255).astype(np.uint8).tobytes())
        self.noise_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.dyn_vbo = ctx.buffer(reserve=14 * 4 * 6 * 512, dynamic=True)
        self.dyn_vao = self._vao(self.dyn_vbo, self._program(SurfaceKind(False, False, False)))
        self.n_dyn = 0
        self.scene: list[_Batch] = []

    def _vao(self, vbo, prog: _Program):
        """The vertex layout of ``World.mesh``; the attributes ``prog`` has no use for (the
        material flags and the grime of a program without foliage or stains) are skipped."""
        fmt, names = [], []
        for f, name in zip(("3f", "3f", "2f", "1f", "3f", "1f", "1f"), _ATTRIBUTES):
            if name in prog.attributes:
                fmt.append(f)
                names.append(name)
            elif name in ("in_mat", "in_grime"):
                fmt.append(f"{4 * int(f[0])}x")
            else:
                raise RuntimeError(f"the scene program has no attribute {name}")
        return self.ctx.vertex_array(prog.prog, [(vbo, " ".join(fmt), *names)])

    def _program(self, kind: SurfaceKind) -> _Program:
        if kind not in self.progs:
            self.progs[kind] = _Program(self.ctx, _SCENE_VS, _scene_fs(kind))
        return self.progs[kind]

    def set_scene(self, opaque, alpha, chunk_m: float, s_min: float) -> None:
        """``opaque``, ``alpha``: (vertices, chunk ids, chunk starts) from ``World.mesh``.

        Each is split by kind of surface (stained or not, foliage or not), and each kind is
        drawn by its own program.
        """
        for b in self.scene:
            b.vao.release()
            b.vbo.release()
        self.scene = []
        for is_alpha, mesh in ((False, opaque), (True, alpha)):
            for kind, verts, ids, starts in split_by_kind(*mesh, alpha=is_alpha):
                vbo = self.ctx.buffer(np.ascontiguousarray(verts, np.float32).tobytes())
                vao = self._vao(vbo, self._program(kind))
                self.scene.append(_Batch(vao, vbo, ids, starts, kind))
        self.chunk_m, self.s_min = chunk_m, s_min

    def set_dynamic(self, vertices: np.ndarray | None) -> None:
        """Moving objects of the current frame (drawn after the opaque chunks, before the
        ground plane)."""
        if vertices is None or len(vertices) == 0:
            self.n_dyn = 0
            return
        if np.any(vertices[:, GRIME_COL] > 0.0):
            raise ValueError("moving objects are drawn without stains: give them grime 0")
        data = np.ascontiguousarray(vertices, np.float32).tobytes()
        if len(data) > self.dyn_vbo.size:
            self.dyn_vbo.orphan(len(data))
        self.dyn_vbo.write(data)
        self.n_dyn = len(vertices)

    def render(
        self,
        R: np.ndarray,
        t: np.ndarray,
        K: np.ndarray,
        s_along: float,
        cond: dict,
        blur_cam: np.ndarray,
        seed: int,
        s_behind: float = S_BEHIND_M,
        s_ahead: float = S_AHEAD_M,
    ) -> np.ndarray:
        """One image [H x W x 3] uint8 seen by the camera ``cam_from_world = (R, t)``.

        ``K`` = (fx, fy, cx, cy); ``s_along``: where the camera is along the route (for
        chunk culling); ``cond``: lighting and sensor parameters (see ``conditions``);
        ``blur_cam``: how far a static point moves in camera coordinates during the exposure.
        """
        K = tuple(float(v) for v in K)
        scene_values = self._scene_uniforms(R, t, K, cond)
        for p in self.progs.values():
            p.set(scene_values)
        self._draw_scene(s_along, s_behind, s_ahead)
        self._draw_sky(R, K, scene_values["sun"], cond)
        return self._sensor_pass(K, cond, blur_cam, seed)

    def _size(self) -> tuple[float, float]:
        """The image size (width, height) as the shaders take it."""
        return (float(self.width), float(self.height))

    def _scene_uniforms(self, R: np.ndarray, t: np.ndarray, K: tuple, cond: dict) -> dict:
        """The uniforms of every scene program for the camera (R, t, K) and ``cond``."""
        scene_values = {
            "t": tuple(float(v) for v in t),
            "K": K,
            "size": self._size(),
            "near": self.near,
            "far": self.far,
            "sun": tuple(float(v) for v in cond["sun"]),
            "haze": tuple(float(v) for v in cond["haze"]),
            "tex": 0,
            "noise_layer": float(self.noise_layer),
            **{
                n: float(cond[n])
                for n in ("sun_strength", "ambient", "season", "fog_density", "wet")
            },
            # no wind unless the conditions say so
            **{n: float(cond.get(n, 0.0)) for n in ("sway", "sway_phase")},
        }
        scene_values["R"] = np.asarray(R, np.float32).T.tobytes()  # GLSL is column-major
        return scene_values

    def _draw_scene(self, s_along: float, s_behind: float, s_ahead: float) -> None:
        """The scene pass's surfaces, into the colour and depth textures: the chunks from
        ``s_behind`` behind the camera to ``s_ahead`` ahead, the moving objects, the ground."""
        import moderngl

        ctx = self.ctx
        self.fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        ctx.depth_func = "<"
        self.fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self.tex.use(0)
        k0, k1 = drawn_chunks(s_along, self.chunk_m, self.s_min, s_behind, s_ahead)
        # near to far as far as it goes, so that early depth rejection spares the shading:
        # the opaque chunks, the moving vehicles, the ground plane under everything, then
        # the alpha-tested (foliage, fences)
        for b in self.scene:
            if not b.kind.alpha:
                b.draw_chunks(k0, k1)
        if self.n_dyn:
            self.dyn_vao.render(moderngl.TRIANGLES, vertices=self.n_dyn)
        for b in self.scene:
            if not b.kind.alpha:
                b.draw_ground()
        for b in self.scene:
            if b.kind.alpha:
                b.draw_chunks(k0, k1)
                b.draw_ground()

    def _draw_sky(self, R: np.ndarray, K: tuple, sun: tuple, cond: dict) -> None:
        """The sky, at the far plane: shaded only where no surface was drawn."""
        import moderngl

        self.sky.set(
            {
                "Rt": np.asarray(R, np.float32).tobytes(),  # column-major of R^T is R's rows
                "K": K,
                "size": self._size(),
                "sun": sun,
                "sky_zenith": tuple(float(v) for v in cond["sky_zenith"]),
                "sky_horizon": tuple(float(v) for v in cond["sky_horizon"]),
            },
        )
        self.ctx.depth_func = "<="
        self.sky_vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.depth_func = "<"

    def _sensor_pass(self, K: tuple, cond: dict, blur_cam: np.ndarray, seed: int) -> np.ndarray:
        """What the camera records of the scene pass (motion blur, exposure, contrast,
        vignetting, noise at a ``seed``-drawn offset), read back as [H x W x 3] uint8."""
        import moderngl

        self.out.use()
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.color.use(1)
        self.depth.use(2)
        self.noise_tex.use(3)
        off = np.random.default_rng(int(seed) & 0xFFFFFFFF).integers(0, 1024, 2)
        self.post.set(
            {
                "color": 1,
                "depth": 2,
                "noise": 3,
                "K": K,
                "size": self._size(),
                "near": self.near,
                "far": self.far,
                "blur": tuple(float(v) for v in blur_cam),
                "noise_offset": (int(off[0]), int(off[1])),
                **{
                    n: float(cond[n])
                    for n in ("exposure", "contrast", "read_noise", "shot_noise", "vignette")
                },
            },
        )
        self.post_vao.render(moderngl.TRIANGLES, vertices=3)
        raw = self.out.read(components=3, alignment=1)
        img = np.frombuffer(raw, np.uint8).reshape(self.height, self.width, 3)
        return img[::-1]

    def release(self) -> None:
        self.ctx.release()


@dataclass(frozen=True)
class SurfaceKind:
    """What a surface's shading needs: alpha test, stain lookups, foliage colour and sway."""

    alpha: bool
    stained: bool
    foliage: bool


# the drawing order within the opaque and the alpha-tested surfaces
SURFACE_KINDS = [
    SurfaceKind(a, st, fo) for a in (False, True) for st in (False, True) for fo in (False, True)
]


def drawn_chunks(s_along: float, chunk_m: float, s_min: float, s_behind: float = S_BEHIND_M,
                 s_ahead: float = S_AHEAD_M) -> tuple[int, int]:
    """The first and last route chunk drawn for a camera at ``s_along`` (the chunks from
    ``s_behind`` behind it to ``s_ahead`` ahead)."""
    k0 = int(np.floor((s_along - s_behind - s_min) / chunk_m))
    k1 = int(np.floor((s_along + s_ahead - s_min) / chunk_m))
    return k0, k1


@dataclass
class _Batch:
    """Triangles of one surface kind, in chunks along the route, and the program's VAO."""

    vao: object
    vbo: object
    ids: np.ndarray  # chunk ids, ascending; the ground plane's is >= GROUND_CHUNK
    starts: np.ndarray  # first vertex of each chunk, and the end
    kind: SurfaceKind

    def draw_chunks(self, k0: int, k1: int) -> None:
        """The chunks k0..k1 of the route."""
        import moderngl

        i0 = int(np.searchsorted(self.ids, k0))
        i1 = int(np.searchsorted(self.ids, min(k1, GROUND_CHUNK - 1), side="right"))
        first, end = int(self.starts[i0]), int(self.starts[i1])
        if end > first:
            self.vao.render(moderngl.TRIANGLES, vertices=end - first, first=first)

    def draw_ground(self) -> None:
        """The ground plane (the last chunk, always drawn), where this batch has it."""
        import moderngl

        first, end = int(self.starts[-2]), int(self.starts[-1])
        if self.ids[-1] >= GROUND_CHUNK and end > first:
            self.vao.render(moderngl.TRIANGLES, vertices=end - first, first=first)


def split_by_kind(verts: np.ndarray, ids: np.ndarray, starts: np.ndarray, alpha: bool):
    """A chunked mesh (``World.mesh``'s vertices, chunk ids, chunk starts) split by kind of
    surface: [(SurfaceKind, vertices, chunk ids, chunk starts)], in drawing order, each with
    the same chunk ids (a chunk may be empty in one kind) and kinds without a triangle left out.
    A triangle's kind is that of its first vertex (a quad's vertices share their material).
    """
    if len(verts) == 0:
        return []
    tri = verts[0::3]
    stained = tri[:, GRIME_COL] > 0.0
    foliage = is_foliage(tri[:, MAT_COL])
    out = []
    for kind in SURFACE_KINDS:
        if kind.alpha != alpha:
            continue
        keep = np.repeat((stained == kind.stained) & (foliage == kind.foliage), 3)
        if keep.any():
            kept_before = np.concatenate([[0], np.cumsum(keep)]).astype(np.int64)
            out.append((kind, verts[keep], ids, kept_before[starts]))
    return out

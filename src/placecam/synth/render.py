"""Rasterizer of the synthetic world: moderngl with a standalone (headless) EGL context.

Two passes per image. The scene pass draws textured, sun-lit, fogged triangles into a colour
and a depth texture. The sensor pass turns that into what a camera records: sky, motion blur
from the depth and the camera's own motion during the exposure, exposure gain, contrast
(rain), vignetting, and shot plus read noise from a per-image seeded hash. The projection
is the pinhole model of the camera itself, with COLMAP's pixel convention (the centre of
the top-left pixel is at (0.5, 0.5)), so the images agree with the intrinsics to the pixel.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import PlacecamError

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
#version 330
uniform sampler2DArray tex;
uniform vec3 sun; uniform float sun_strength; uniform float ambient;
uniform float season; uniform float sway; uniform float sway_phase; uniform float noise_layer; uniform vec3 haze; uniform float fog_density; uniform float wet;
in vec3 v_world; in vec3 v_nrm; in vec2 v_uv; flat in float v_layer; in vec3 v_tint;
flat in float v_mat; in float v_grime; in float v_dist;
out vec4 f_color;
void main() {
    float flags = floor(v_mat + 1e-4);
    float autumn = fract(v_mat + 1e-4) * 1000.0;
    bool foliage = mod(flags, 2.0) > 0.5;
    bool alpha = mod(floor(flags / 2.0), 2.0) > 0.5;
    vec2 uv = v_uv;
    if (foliage && sway > 0.0) {
        // leaves in the wind: a smooth world-anchored warp of the foliage texture whose phase
        // changes from frame to frame and traverse to traverse (foliage never matches exactly)
        uv += sway * vec2(sin(dot(v_world, vec3(2.3, 1.7, 2.9)) + sway_phase),
                          sin(dot(v_world, vec3(-1.9, 2.6, 2.1)) + 1.37 * sway_phase));
    }
    vec4 c = texture(tex, vec3(uv, v_layer));
    if (alpha && c.a < 0.5) discard;
    vec3 col = c.rgb * v_tint;
    if (foliage) {
        float lum = dot(col, vec3(0.3, 0.59, 0.11));
        vec3 fall = lum * vec3(1.9, 1.05, 0.35);
        col = mix(col, fall, clamp(season * autumn, 0.0, 1.0));
    }
    vec3 n = normalize(v_nrm);
    if (v_grime > 0.0) {
        // world-anchored stains: two scales of the grey noise layer, 4.8 m and 58 m periods
        // (not commensurate), so the pattern does not repeat along a street
        vec2 w = abs(n.z) > 0.5 ? v_world.xy : vec2(v_world.x + v_world.y, v_world.z);
        float g = texture(tex, vec3(w * 0.21, noise_layer)).r
                + 0.8 * (texture(tex, vec3(w * 0.0173 + 0.31, noise_layer)).r - 0.5);
        col *= 1.0 + v_grime * 0.9 * (g - 0.5);
    }
    float ndl = dot(n, sun);
    if (foliage) ndl = abs(ndl) * 0.6 + 0.2;
    float light = ambient + sun_strength * max(ndl, 0.0);
    col *= light;
    if (wet > 0.0 && n.z > 0.9) col *= (1.0 - 0.35 * wet);
    float f = exp(-fog_density * v_dist);
    col = mix(haze, col, f);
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
uniform mat3 Rt; uniform vec4 K; uniform vec2 size; uniform float near; uniform float far;
uniform vec3 blur; uniform float exposure; uniform float contrast;
uniform float read_noise; uniform float shot_noise; uniform ivec2 noise_offset;
uniform sampler2D noise;
uniform vec3 sun; uniform vec3 sky_zenith; uniform vec3 sky_horizon; uniform float vignette;
out vec4 f_color;
vec2 to_tex(vec2 img) { return vec2(img.x / size.x, 1.0 - img.y / size.y); }
vec2 project(vec3 p) { return vec2(K.x * p.x / p.z + K.z, K.y * p.y / p.z + K.w); }
void main() {
    vec2 img = vec2(gl_FragCoord.x, size.y - gl_FragCoord.y);  // image coords, y down
    vec2 uv = to_tex(img);
    float d = texture(depth, uv).r;
    vec3 ray = vec3((img.x - K.z) / K.x, (img.y - K.w) / K.y, 1.0);
    vec3 col;
    if (d >= 1.0) {
        vec3 w = normalize(Rt * ray);
        float el = clamp(w.z, 0.0, 1.0);
        col = mix(sky_horizon, sky_zenith, pow(el, 0.6));
        col += vec3(1.0, 0.95, 0.8) * 0.5 * pow(max(dot(w, sun), 0.0), 64.0);
    } else {
        float zn = 2.0 * d - 1.0;
        float z = 2.0 * near * far / (far + near - zn * (far - near));
        vec3 p = ray * z;
        vec2 a = project(p - 0.5 * blur);
        vec2 b = project(p + 0.5 * blur);
        if (length(b - a) > 40.0) b = a + normalize(b - a) * 40.0;
        col = vec3(0.0);
        // a bilinear tap per 2 pixels of the blur streak, at most 4: a streak under 2 px
        // gets one tap (no blur), a longer one is sampled every 2 px (world version 4)
        int N = clamp(int(ceil(0.5 * length(b - a))), 1, 4);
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
        from .textures import LAYER_INDEX

        self.noise_layer = LAYER_INDEX["noise"]
        # two variants: without ``discard`` (keeps early depth rejection) and with it
        self.prog = ctx.program(
            vertex_shader=_SCENE_VS,
            fragment_shader=_SCENE_FS.replace("if (alpha && c.a < 0.5) discard;", ""),
        )
        self.prog_alpha = ctx.program(vertex_shader=_SCENE_VS, fragment_shader=_SCENE_FS)
        self.post = ctx.program(vertex_shader=_POST_VS, fragment_shader=_POST_FS)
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
        tri = np.array([-1, -1, 3, -1, -1, 3], np.float32)
        self.post_vao = ctx.vertex_array(self.post, [(ctx.buffer(tri.tobytes()), "2f", "in_pos")])
        self.vao = None
        self.dyn_vbo = ctx.buffer(reserve=14 * 4 * 6 * 512, dynamic=True)
        self.dyn_vao = self._vao(self.dyn_vbo)
        self.n_dyn = 0
        self.scene = []

    def _vao(self, vbo, prog=None):
        return self.ctx.vertex_array(
            prog or self.prog,
            [
                (
                    vbo,
                    "3f 3f 2f 1f 3f 1f 1f",
                    "in_pos",
                    "in_nrm",
                    "in_uv",
                    "in_layer",
                    "in_tint",
                    "in_mat",
                    "in_grime",
                )
            ],
        )

    def set_scene(self, opaque, alpha, chunk_m: float, s_min: float) -> None:
        """``opaque``, ``alpha``: (vertices, chunk ids, chunk starts) from ``World.mesh``."""
        for vao, vbo, _, _, _ in self.scene:
            vao.release()
            vbo.release()
        self.scene = []
        for (verts, ids, starts), prog in ((opaque, self.prog), (alpha, self.prog_alpha)):
            if len(verts) == 0:
                continue
            vbo = self.ctx.buffer(np.ascontiguousarray(verts, np.float32).tobytes())
            self.scene.append((self._vao(vbo, prog), vbo, ids, starts, prog))
        self.chunk_m, self.s_min = chunk_m, s_min

    def set_dynamic(self, vertices: np.ndarray | None) -> None:
        """Moving objects of the current frame (drawn after the static scene)."""
        if vertices is None or len(vertices) == 0:
            self.n_dyn = 0
            return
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
        s_behind: float = 120.0,
        s_ahead: float = 450.0,
    ) -> np.ndarray:
        """One image [H x W x 3] uint8 seen by the camera ``cam_from_world = (R, t)``.

        ``K`` = (fx, fy, cx, cy); ``s_along``: where the camera is along the route (for
        chunk culling); ``cond``: lighting and sensor parameters (see ``conditions``);
        ``blur_cam``: how far a static point moves in camera coordinates during the exposure.
        """
        import moderngl

        ctx = self.ctx
        for p in (self.prog, self.prog_alpha):
            p["R"].write(np.asarray(R, np.float32).T.tobytes())  # GLSL is column-major
            p["t"].value = tuple(float(v) for v in t)
            p["K"].value = tuple(float(v) for v in K)
            p["size"].value = (float(self.width), float(self.height))
            p["near"].value = self.near
            p["far"].value = self.far
            for name in ("sun_strength", "ambient", "season", "fog_density", "wet"):
                p[name].value = float(cond[name])
            for name in ("sway", "sway_phase"):  # no wind unless the conditions say so
                p[name].value = float(cond.get(name, 0.0))
            p["sun"].value = tuple(float(v) for v in cond["sun"])
            p["haze"].value = tuple(float(v) for v in cond["haze"])
            p["tex"].value = 0
            p["noise_layer"].value = float(self.noise_layer)
        self.fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        self.fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self.tex.use(0)
        k0 = int(np.floor((s_along - s_behind - self.s_min) / self.chunk_m))
        k1 = int(np.floor((s_along + s_ahead - self.s_min) / self.chunk_m))
        for i_vao, (vao, _, ids, starts, _) in enumerate(self.scene):
            if i_vao == 1 and self.n_dyn:  # moving vehicles are opaque: before alpha
                self.dyn_vao.render(moderngl.TRIANGLES, vertices=self.n_dyn)
            i0 = int(np.searchsorted(ids, k0))
            i1 = int(np.searchsorted(ids, k1, side="right"))
            if i1 > i0:
                first = int(starts[i0])
                vao.render(moderngl.TRIANGLES, vertices=int(starts[i1]) - first, first=first)
            if ids[-1] >= 10**9:  # the ground plane (last chunk) is always drawn
                vao.render(
                    moderngl.TRIANGLES, vertices=int(starts[-1] - starts[-2]), first=int(starts[-2])
                )
        if self.n_dyn and len(self.scene) < 2:
            self.dyn_vao.render(moderngl.TRIANGLES, vertices=self.n_dyn)
        # sensor pass
        self.out.use()
        ctx.disable(moderngl.DEPTH_TEST)
        q = self.post
        self.color.use(1)
        self.depth.use(2)
        q["color"].value = 1
        q["depth"].value = 2
        q["Rt"].write(np.asarray(R, np.float32).tobytes())  # column-major of R^T is R's rows
        q["K"].value = tuple(float(v) for v in K)
        q["size"].value = (float(self.width), float(self.height))
        q["near"].value = self.near
        q["far"].value = self.far
        q["blur"].value = tuple(float(v) for v in blur_cam)
        for name in ("exposure", "contrast", "read_noise", "shot_noise", "vignette"):
            q[name].value = float(cond[name])
        off = np.random.default_rng(int(seed) & 0xFFFFFFFF).integers(0, 1024, 2)
        q["noise_offset"].value = (int(off[0]), int(off[1]))
        self.noise_tex.use(3)
        q["noise"].value = 3
        q["sun"].value = tuple(float(v) for v in cond["sun"])
        q["sky_zenith"].value = tuple(float(v) for v in cond["sky_zenith"])
        q["sky_horizon"].value = tuple(float(v) for v in cond["sky_horizon"])
        self.post_vao.render(moderngl.TRIANGLES, vertices=3)
        raw = self.out.read(components=3, alignment=1)
        img = np.frombuffer(raw, np.uint8).reshape(self.height, self.width, 3)
        return img[::-1]

    def release(self) -> None:
        self.ctx.release()

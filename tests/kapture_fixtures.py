"""Small hand-made kapture datasets with real images, for the mapping/localization tests.

A "street canyon" of textured planes (two walls, the ground, an end wall) is rendered by exact
ray casting in numpy: for every pixel centre (COLMAP convention, (0.5, 0.5) is the centre of
the first pixel) the camera model unprojects a ray (so distortion models render exactly),
the nearest plane hit is found and its multi-octave value-noise texture is sampled. SIFT
finds plenty of stable blobs on it. A traverse drives along +x at y = lateral, z = 1.5 m.

Rig frame: x forward, y left, z up. Camera frame: x right, y down, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.ndimage import map_coordinates, zoom

from placecam.data.dataset import Camera, Frame, Traverse
from placecam.data.kapture_io import write_traverse
from placecam.utils.geometry import Pose, rotation_about_z

TEXEL_M = 0.04  # metres per texel


@dataclass
class Plane:
    origin: np.ndarray  # a point of the plane (texture origin)
    u: np.ndarray  # unit texture axis 1
    v: np.ndarray  # unit texture axis 2
    texture: np.ndarray  # [H x W] float32 in [0, 255], indexed [v, u] in texels

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.u, self.v)


def _value_noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    out = np.zeros((h, w), np.float32)
    for cell, amp in ((32, 1.0), (12, 0.8), (5, 0.6), (2, 0.35)):
        gh, gw = max(2, h // cell + 2), max(2, w // cell + 2)
        g = rng.standard_normal((gh, gw)).astype(np.float32)
        z = zoom(g, (h / gh * 1.05, w / gw * 1.05), order=3)[:h, :w]
        out += amp * z
    out -= out.min()
    out *= 255.0 / max(out.max(), 1e-6)
    return out


def make_world(length_m: float = 60.0, half_width_m: float = 6.0, seed: int = 0) -> list[Plane]:
    """Two walls (y = +-half_width), the ground (z = 0) and an end wall (x = length + 15)."""
    rng = np.random.default_rng(seed)
    L = length_m + 30.0
    x0 = -10.0
    nw, nh = int(L / TEXEL_M), int(8.0 / TEXEL_M)
    ng = int(2 * half_width_m / TEXEL_M)
    ex, ey, ez = np.eye(3)
    return [
        Plane(np.array([x0, half_width_m, 0.0]), ex, ez, _value_noise(rng, nh, nw)),
        Plane(np.array([x0, -half_width_m, 0.0]), ex, ez, _value_noise(rng, nh, nw)),
        Plane(np.array([x0, -half_width_m, 0.0]), ex, ey, _value_noise(rng, ng, nw)),
        Plane(np.array([length_m + 15.0, -half_width_m, 0.0]), ey, ez, _value_noise(rng, nh, ng)),
    ]


def render(world: list[Plane], camera: Camera, cam_from_world: Pose) -> np.ndarray:
    """Render a grayscale uint8 image [H x W] of the world through ``camera``."""
    pc = camera.to_pycolmap()
    W, H = camera.width, camera.height
    xs, ys = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    uv = pc.cam_from_img(np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64))
    rays_c = np.concatenate([uv, np.ones((len(uv), 1))], 1)
    R = cam_from_world.R
    rays_w = rays_c @ R  # R^T applied to each row
    c = cam_from_world.center
    best_t = np.full(len(rays_w), np.inf)
    value = np.full(len(rays_w), 128.0, np.float32)
    for p in world:
        n = p.normal
        denom = rays_w @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p.origin - c) @ n) / denom
        hit = np.isfinite(t) & (t > 0.05) & (t < best_t)
        if not hit.any():
            continue
        X = c + rays_w[hit] * t[hit, None]
        tu = (X - p.origin) @ p.u / TEXEL_M
        tv = (X - p.origin) @ p.v / TEXEL_M
        th, tw = p.texture.shape
        inside = (tu >= 0) & (tu < tw - 1) & (tv >= 0) & (tv < th - 1)
        idx = np.flatnonzero(hit)[inside]
        best_t[idx] = t[idx]
        value[idx] = map_coordinates(p.texture, [tv[inside], tu[inside]], order=1)
    return np.clip(value, 0, 255).astype(np.uint8).reshape(H, W)


def cam_from_rig_yaw(yaw_deg: float, offset=(0.0, 0.0, 0.0)) -> Pose:
    """A camera looking at ``yaw_deg`` left of the rig's forward axis, at ``offset`` in the rig."""
    a = np.radians(yaw_deg)
    z_c = np.array([np.cos(a), np.sin(a), 0.0])
    x_c = np.array([np.sin(a), -np.cos(a), 0.0])
    y_c = np.array([0.0, 0.0, -1.0])
    R_rig_from_cam = np.stack([x_c, y_c, z_c], 1)
    rig_from_cam = Pose.from_Rt(R_rig_from_cam, np.asarray(offset, float))
    return rig_from_cam.inverse()


RIG_YAWS = {"FL": 20.0, "FR": -20.0, "SL": 90.0, "SR": -90.0}
RIG_OFFSETS = {"FL": (1.0, 0.4, 0.0), "FR": (1.0, -0.4, 0.0), "SL": (0.0, 0.8, 0.0),
               "SR": (0.0, -0.8, 0.0)}


def default_cameras(width: int = 320, height: int = 240, models: dict | None = None) -> dict[str, Camera]:
    """FL/FR/SL/SR cameras; ``models`` maps camera name to PINHOLE/SIMPLE_RADIAL/OPENCV."""
    models = models or {}
    f = 0.8 * width
    cx, cy = width / 2, height / 2
    out = {}
    for name in RIG_YAWS:
        m = models.get(name, "PINHOLE")
        if m == "PINHOLE":
            params = [f, f, cx, cy]
        elif m == "SIMPLE_RADIAL":
            params = [f, cx, cy, -0.05]
        elif m == "OPENCV":
            params = [f, f * 1.01, cx, cy, -0.04, 0.01, 0.0005, -0.0003]
        else:
            raise ValueError(m)
        out[name] = Camera(name, m, width, height, params)
    return out


def make_traverse(
    root: str | Path,
    world: list[Plane],
    positions_x: np.ndarray,
    lateral: float = 0.0,
    yaw_jitter_deg: float = 0.0,
    cameras: dict[str, Camera] | None = None,
    rig: bool = True,
    gnss_sigma: float | None = 1.0,
    missing: dict[int, list[str]] | None = None,
    truncated: list[tuple[int, str]] | None = None,
    absent: list[tuple[int, str]] | None = None,
    seed: int = 0,
    t0: int = 0,
) -> Traverse:
    """Render and write a kapture traverse at ``root``.

    ``missing``: frame index -> cameras without a record in that frame (camera absent).
    ``absent``: (frame index, camera) whose record exists but whose image file is not written.
    ``truncated``: (frame index, camera) whose PNG is cut to half its bytes.
    ``rig``: write rigs.txt + rig trajectories; else per-camera trajectories and no rigs.txt.
    """
    rng = np.random.default_rng(seed)
    root = Path(root)
    cameras = cameras or default_cameras()
    cam_from_rig = {c: cam_from_rig_yaw(RIG_YAWS[c], RIG_OFFSETS[c]) for c in cameras}
    img_dir = root / "sensors" / "records_data"
    missing = missing or {}
    absent_set = set(absent or [])
    trunc_set = set(truncated or [])
    frames = []
    for i, x in enumerate(positions_x):
        yaw = np.radians(rng.normal(0.0, yaw_jitter_deg)) if yaw_jitter_deg else 0.0
        world_from_rig = Pose.from_Rt(rotation_about_z(yaw), np.array([x, lateral, 1.5]))
        rig_from_world = world_from_rig.inverse()
        ts = t0 + i
        images = {}
        cfw = {}
        for c in cameras:
            if c in missing.get(i, []):
                continue
            name = f"{c}/{ts:06d}.png"
            images[c] = name
            pose = cam_from_rig[c] * rig_from_world
            cfw[c] = pose
            if (i, c) in absent_set:
                continue
            img = render(world, cameras[c], pose)
            path = img_dir / name
            path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(img).save(path)
            if (i, c) in trunc_set:
                data = path.read_bytes()
                path.write_bytes(data[: len(data) // 2])
        gnss = None
        if gnss_sigma is not None:
            gnss = world_from_rig.tvec + np.array([*rng.normal(0, gnss_sigma, 2), 0.0])
        frames.append(Frame(ts, images, cfw, rig_from_world if rig else None, gnss))
    tr = Traverse(root.name, root, cameras, frames, cam_from_rig if rig else {}, "rig" if rig else None)
    write_traverse(tr, root)
    return tr


def make_dataset(
    root: str | Path,
    n_map: int = 16,
    n_query: int = 6,
    spacing: float = 1.0,
    cameras: dict[str, Camera] | None = None,
    rig: bool = True,
    query_kwargs: dict | None = None,
    seed: int = 0,
) -> tuple[Path, Path]:
    """A mapping traverse (lateral 0) and a query traverse (lateral 0.4 m, shifted by half a
    step, yaw jitter 1 deg) over the same world. Returns (mapping_dir, query_dir)."""
    root = Path(root)
    world = make_world(length_m=n_map * spacing, seed=seed)
    xs = np.arange(n_map) * spacing
    mapping = root / "mapping"
    query = root / "query"
    make_traverse(mapping, world, xs, cameras=cameras, rig=rig, gnss_sigma=None, seed=seed + 1)
    qx = np.linspace(2.0, n_map * spacing - 4.0, n_query) + 0.5
    make_traverse(query, world, qx, lateral=0.4, yaw_jitter_deg=1.0, cameras=cameras, rig=rig,
                  gnss_sigma=1.0, seed=seed + 2, t0=1000, **(query_kwargs or {}))
    return mapping, query


# --------------------------------------------------------------------------------------------
# Built once per test session and shared by the test modules.

_CASES: dict[str, dict] = {}

RIG_MODELS = {"FL": "PINHOLE", "FR": "SIMPLE_RADIAL", "SL": "OPENCV", "SR": "PINHOLE"}


def case(tmp_path_factory, kind: str = "rig") -> dict:
    """A mapped dataset: ``rig`` (4-camera rig, three camera models, a camera absent from one
    query frame, a missing and a truncated query image) or ``percam`` (per-camera
    trajectories, no rigs.txt, 2 cameras at 256x192). Features of mapping and query and the
    per-camera maps are built once per session.

    Returns paths: root, mapping, query, map_h5, query_h5, maps; and the query ``bad`` images.
    """
    if kind in _CASES:
        return _CASES[kind]
    from placecam import features, mapping

    root = tmp_path_factory.mktemp(f"case_{kind}")
    if kind == "rig":
        cams = default_cameras(320, 240, RIG_MODELS)
        qk = {"missing": {1: ["SR"]}, "absent": [(2, "FR")], "truncated": [(3, "SL")]}
        m, q = make_dataset(root, n_map=14, n_query=5, cameras=cams, rig=True, query_kwargs=qk)
        bad = {"absent": "FR/001002.png", "truncated": "SL/001003.png"}
    elif kind == "percam":
        cams = {k: v for k, v in default_cameras(256, 192).items() if k in ("FL", "SL")}
        m, q = make_dataset(root, n_map=12, n_query=4, cameras=cams, rig=False, seed=5)
        bad = {}
    else:
        raise ValueError(kind)
    map_h5 = features.extract_traverse(m, root / "features" / "mapping.h5", progress=False)
    query_h5 = features.extract_traverse(q, root / "features" / "query.h5", progress=False)
    mapping.build_maps(m, map_h5, root / "maps")
    out = {"root": root, "mapping": m, "query": q, "map_h5": map_h5, "query_h5": query_h5,
           "maps": root / "maps", "bad": bad, "cameras": cams}
    _CASES[kind] = out
    return out


def count_localized_frames(monkeypatch, die_after: int | None = None) -> list[int]:
    """Record the timestamp of every frame the localizer localizes (the returned list); with
    ``die_after``, a KeyboardInterrupt (a kill) comes after that many frames."""
    from placecam.localization.frame import FrameLocalizer

    orig = getattr(FrameLocalizer.localize, "unpatched", FrameLocalizer.localize)
    calls: list[int] = []

    def counting(self, job):
        if die_after is not None and len(calls) == die_after:
            raise KeyboardInterrupt
        calls.append(job.timestamp)
        return orig(self, job)

    counting.unpatched = orig
    monkeypatch.setattr(FrameLocalizer, "localize", counting)
    return calls


def assert_same_features(a_h5: Path, b_h5: Path) -> None:
    """Two features files hold the same images with the same keypoints and descriptors."""
    import h5py

    from placecam import features

    with h5py.File(a_h5, "r") as fa, h5py.File(b_h5, "r") as fb:
        names = features.list_images(fa)
        assert names and names == features.list_images(fb)
        for n in names:
            x, y = features.read_features(fa, n), features.read_features(fb, n)
            assert np.array_equal(x["keypoints"], y["keypoints"])
            assert np.array_equal(x["descriptors"], y["descriptors"])

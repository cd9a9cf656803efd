"""Calibration sensitivity: the rig calibration of rigs.txt perturbed by known amounts.

Images are taken with the rig's true mounting; the calibration written to ``rigs.txt`` is what
mapping (camera poses of the map images = ``cam_from_rig * rig_from_world``) and localization
(GPnP's camera offsets, a camera's estimate turned into a rig pose) use. A level (rotation
error in degrees per axis, translation error in cm per axis) therefore needs no rendering and
no feature extraction: :func:`write_perturbed_dataset` writes a copy of each traverse whose
``rigs.txt`` carries the perturbed calibration and whose images are symbolic links to the
original files (same size and modification time through the link, so the features file's
per-image ``source`` and the runner's content identity both see the same images), and the
maps and the localization are re-run on it with the original features.

The perturbation (:func:`perturbation_draws`, :func:`perturb_rig`): per camera, in sorted
order, one draw ``a, b ~ N(0, 1)^3`` from ``numpy.random.default_rng([seed, 16])``, the same
for every level; at level (r deg, t cm) the camera's ``cam_from_rig = (R, tvec)`` becomes
``(dR R, dR tvec + dt)`` with ``dR = exp(radians(r a))`` (a rotation vector, in the camera
frame) and ``dt = t b / 100`` m: r and t are the standard deviation per axis, the convention
of :data:`placecam.synth.rig.CALIB_ROT_SIGMA_DEG` (the world's own rigs.txt error, 0.15 deg
and 1 cm). The reference (level 0) is the true mounting for the synthetic world (its
``scene.json``), the dataset's own rigs.txt otherwise.
"""

from __future__ import annotations

import itertools
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..utils.geometry import Pose

DRAW_STREAM = 16  # the issue that asked for the study: its generator's second seed word


@dataclass(frozen=True)
class CalibrationLevel:
    """A calibration error: standard deviation per axis of the rotation (deg) and of the
    translation (cm) added to every camera's ``cam_from_rig``."""

    rotation_deg: float
    translation_cm: float

    @property
    def name(self) -> str:
        """A folder- and store-safe name, e.g. ``rot0.15deg_trans1cm``."""
        return f"rot{self.rotation_deg:g}deg_trans{self.translation_cm:g}cm"


def study_levels(rotation_deg: list[float], translation_cm: list[float], mode: str = "grid",
                 today: tuple[float, float] = (0.15, 1.0)) -> list[CalibrationLevel]:
    """The levels of a study: ``grid`` every rotation with every translation; ``axes`` every
    rotation at the translation nearest ``today``'s and every translation at the rotation
    nearest ``today``'s (the two sweeps through today's calibration)."""
    if mode == "grid":
        return [CalibrationLevel(float(r), float(t))
                for r, t in itertools.product(rotation_deg, translation_cm)]
    if mode != "axes":
        raise InputError(f"must be 'grid' or 'axes', got {mode!r}", "ablation.calibration.levels")
    r0 = min(rotation_deg, key=lambda r: abs(r - today[0]))
    t0 = min(translation_cm, key=lambda t: abs(t - today[1]))
    out = [CalibrationLevel(float(r), float(t0)) for r in rotation_deg]
    out += [CalibrationLevel(float(r0), float(t)) for t in translation_cm]
    return list(dict.fromkeys(out))


def perturbation_draws(cameras: list[str], seed: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per camera (sorted), the unit draws (rotation, translation), each ``N(0, 1)^3``."""
    rng = np.random.default_rng([int(seed), DRAW_STREAM])
    return {c: (rng.standard_normal(3), rng.standard_normal(3)) for c in sorted(cameras)}


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions: the rotation ``a`` after ``b`` (exactly
    ``b`` for the identity ``a``)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def perturb_rig(reference: dict[str, Pose], level: CalibrationLevel,
                draws: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, Pose]:
    """``reference`` (camera -> cam_from_rig) with the level's error: ``(dR R, dR t + dt)``,
    composed on the quaternions (level 0 gives the reference's numbers bit for bit)."""
    from scipy.spatial.transform import Rotation

    out = {}
    for c, p in reference.items():
        if c not in draws:
            raise InputError(f"no perturbation drawn for camera {c!r}", "rigs.txt")
        a, b = draws[c]
        x, y, z, w = Rotation.from_rotvec(np.radians(level.rotation_deg * a)).as_quat()
        dq = np.array([w, x, y, z]) if level.rotation_deg else np.array([1.0, 0.0, 0.0, 0.0])
        dR = Pose(dq, np.zeros(3)).R
        out[c] = Pose(_quat_mul(dq, p.qvec), dR @ p.tvec + level.translation_cm * b / 100.0)
    return out


def calibration_error(reference: dict[str, Pose], perturbed: dict[str, Pose]) -> pd.DataFrame:
    """Per camera, the error of ``perturbed`` against ``reference`` measured back: the
    rotation vector of ``R' R^T`` (deg per axis, and its angle) and ``t' - dR t`` (cm)."""
    from scipy.spatial.transform import Rotation

    rows = []
    for c in sorted(reference):
        p, q = reference[c], perturbed[c]
        dR = q.R @ p.R.T
        rv = np.degrees(Rotation.from_matrix(dR).as_rotvec())
        dt = (q.tvec - dR @ p.tvec) * 100.0
        rows.append({"camera": c, "rot_x_deg": rv[0], "rot_y_deg": rv[1], "rot_z_deg": rv[2],
                     "angle_deg": float(np.linalg.norm(rv)), "trans_x_cm": dt[0],
                     "trans_y_cm": dt[1], "trans_z_cm": dt[2],
                     "offset_cm": float(np.linalg.norm(dt))})
    return pd.DataFrame(rows)


def _pose_of_json(d: dict) -> Pose:
    return Pose(np.asarray(d["qw_qx_qy_qz"], np.float64), np.asarray(d["t"], np.float64))


def reference_rig(dataset: Path, scene_json: Path | None = None
                  ) -> tuple[dict[str, Pose], str | None, str]:
    """(camera -> cam_from_rig, rig id, what it is): the true mounting from a synthetic
    world's ``scene.json`` when given and present, else the dataset's rigs.txt."""
    from ..data.kapture_io import read_traverse

    tr = read_traverse(dataset)
    if not tr.cam_from_rig:
        raise InputError("the dataset has no rig calibration (sensors/rigs.txt) to perturb",
                         dataset)
    if scene_json is not None and Path(scene_json).exists():
        from ..utils.fileio import read_json

        true = read_json(scene_json).get("rig", {}).get("true_cam_from_rig", {})
        if set(true) >= set(tr.cam_from_rig):
            return ({c: _pose_of_json(true[c]) for c in tr.cam_from_rig}, tr.rig_id,
                    "the true mounting (scene.json)")
    return dict(tr.cam_from_rig), tr.rig_id, "rigs.txt"


def write_perturbed_dataset(src: Path, dst: Path, cam_from_rig: dict[str, Pose],
                            rig_id: str | None) -> Path:
    """A copy of the kapture dataset ``src`` at ``dst`` whose rigs.txt holds ``cam_from_rig``:
    the text files of ``sensors/`` copied, every other file (the images) a symbolic link to
    the original. Written into a temporary folder first, then renamed, so a killed write
    leaves no half dataset."""
    from kapture.io.csv import rigs_to_file

    from ..data.kapture_io import kapture_rig

    src, dst = Path(src).resolve(), Path(dst)
    if not (src / "sensors" / "sensors.txt").exists():
        raise InputError("not a kapture dataset (sensors/sensors.txt is missing)", src)
    tmp = dst.with_name(dst.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    data = src / "sensors" / "records_data"
    for d, _, files in os.walk(src):
        d = Path(d)
        rel = d.relative_to(src)
        (tmp / rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            if d == src / "sensors" and not (d / f).is_relative_to(data):
                shutil.copy2(d / f, tmp / rel / f)
            else:
                os.symlink(d / f, tmp / rel / f)
    rigs_to_file(str(tmp / "sensors" / "rigs.txt"), kapture_rig(cam_from_rig, rig_id))
    shutil.rmtree(dst, ignore_errors=True)
    tmp.rename(dst)
    return dst


def prepare_level(sources: dict[str, Path], level_dir: Path, level: CalibrationLevel,
                  seed: int, scene_json: Path | None = None) -> dict[str, Path]:
    """The perturbed copies of every traverse in ``sources`` (name -> kapture folder) under
    ``level_dir/data/``, and ``level_dir/calibration.csv``: the error measured back from the
    written rigs.txt against the reference. Returns name -> perturbed folder."""
    from ..data.kapture_io import read_traverse
    from ..utils.fileio import write_table

    ref, rig_id, what = reference_rig(sources["mapping"], scene_json)
    draws = perturbation_draws(list(ref), seed)
    pert = perturb_rig(ref, level, draws)
    out = {t: write_perturbed_dataset(p, level_dir / "data" / t, pert, rig_id)
           for t, p in sources.items()}
    err = calibration_error(ref, read_traverse(out["mapping"]).cam_from_rig)
    err.insert(0, "reference", what)
    write_table(err, level_dir / "calibration.csv")
    return out


def level_table(ev, results: pd.DataFrame, level: CalibrationLevel | dict) -> pd.DataFrame:
    """One row per policy of the evaluation ``ev`` and one per localized camera or arm of
    ``results`` (``policy = "camera:<name>"``: that camera alone, or a GPnP row kind, on every
    frame): recall per tolerance and failed slices per tolerance, over the frames on the
    route (a missing or failed row is a miss). ``level``: a calibration level, or the
    leading columns as a dict (``{"level": ..., ...}``)."""
    from ..evaluate import recall_and_failures, recall_flags

    pf = ev.per_frame[ev.per_frame["on_route"]]
    rows = []
    for policy, x in pf.groupby("policy", sort=False):
        flags = x[[f"recalled_{j}" for j in range(len(ev.conf.thresholds))]].to_numpy(bool)
        rows.append({"policy": policy, "kind": "policy",
                     "cameras_per_frame": float(x["n_localized"].mean()),
                     **recall_and_failures(flags, x["slice_id"].to_numpy(), ev.conf)})
    frames = pf.drop_duplicates("timestamp")[["timestamp", "slice_id"]]
    for cam, r in results.groupby("camera", sort=True):
        r = frames.merge(r.drop_duplicates("timestamp"), on="timestamp", how="left")
        ok = r["success"].fillna(False).to_numpy(bool)
        t = np.where(ok, r["t_err_m"].to_numpy(np.float64), np.inf)
        a = np.where(ok, r["r_err_deg"].to_numpy(np.float64), np.inf)
        flags = recall_flags(t, a, ev.conf.thresholds)
        rows.append({"policy": f"camera:{cam}", "kind": "camera", "cameras_per_frame": np.nan,
                     **recall_and_failures(flags, r["slice_id"].to_numpy(), ev.conf)})
    df = pd.DataFrame(rows)
    lead = level if isinstance(level, dict) else {
        "level": level.name, "rotation_deg": level.rotation_deg,
        "translation_cm": level.translation_cm}
    for k, (col, v) in enumerate(lead.items()):
        df.insert(k, col, v)
    return df


def read_study(paths: list[Path]) -> pd.DataFrame:
    """The study table: every level's table (``level_table``) in level order."""
    from ..utils.fileio import read_table

    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise InputError(f"levels without a table: {missing}", "ablation.calibration")
    return pd.concat([read_table(p) for p in paths], ignore_index=True)

"""Content fingerprints: of a stage's inputs, and of what an experiment produced.

``identity(path)`` is what the experiment runner keys a stage by: the bytes of every text file
(kapture's sensors, records, trajectories, rigs) and the size and modification time of every
other file (images, HDF5, models) under ``path``, so a changed dataset, a dataset at another
path with the same image names, or a restored image gives another key. Linked folders are
followed (kapture's ``root_link`` import makes ``sensors/records_data`` a link): their images
count as the tree's own, and the link's target is part of the key, so a retargeted link or a
changed image behind it gives another key too.

``output_fingerprint(exp_dir)`` hashes every artefact whose values a change of code must not
alter: the datasets, the features, the maps, the results tables (apart from the measured
``runtime_s`` and the evaluation's ``seconds``), the selection and the evaluation tables. Its
digests are bit-exact, so they hold on one machine: another CPU's SIMD paths (numpy's
transcendental functions, BLAS kernels) change the last bits of a pose, and every digest after
it. Compare two runs on one machine with it (``benchmarks/fingerprint.py``).

``output_summary(exp_dir)`` is what holds across machines: counts (images, frames, keypoints,
3D points, localized images, chosen cameras) and the measured values (median errors, recall,
failed slices) an experiment produced; :func:`summary_mismatches` compares two within
:data:`SUMMARY_TOLERANCES`, wide enough for another CPU's last bits and narrow enough for any
change of behaviour. The tests store summaries.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pandas as pd

# Columns that hold measured wall-clock time, not results.
TIMING_COLUMNS = ("runtime_s", "seconds", "seconds_per_frame")


TEXT_SUFFIXES = (".txt", ".csv", ".json", ".toml")
MAX_TEXT_BYTES = 64 << 20  # larger text files are identified by size and time like any other


def identity(path: str | Path) -> str:
    """Content identity of a file or folder (see the module docstring); ``absent`` if none."""
    path = Path(path)
    if not path.exists():
        return "absent"
    h = hashlib.sha256()
    files = [path] if path.is_file() else _tree_files(path, h)
    for p in files:
        h.update(str(p.relative_to(path) if p != path else p.name).encode())
        try:
            st = p.stat()
        except OSError as exc:  # a broken link: its absence is part of the identity
            h.update(f"unreadable: {exc.strerror}".encode())
            continue
        if p.suffix in TEXT_SUFFIXES and st.st_size <= MAX_TEXT_BYTES:
            h.update(p.read_bytes())
        else:
            h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def _tree_files(root: Path, h) -> list[Path]:
    """Every file under ``root`` in name order, linked folders followed (kapture's
    ``root_link`` makes ``sensors/records_data`` one): each linked folder's name and real
    target go into ``h``, so a retargeted link changes the identity; a folder already walked
    (a link cycle, or a second link to it) is not walked again. A tree without linked folders
    adds nothing to ``h`` here."""
    seen = {os.path.realpath(root)}
    files: list[Path] = []
    for d, dirs, fs in os.walk(root, followlinks=True):
        dirs.sort()  # the same folders skipped as seen on every walk
        keep = []
        for sub in dirs:
            full = os.path.join(d, sub)
            real = os.path.realpath(full)
            if os.path.islink(full):
                h.update(f"link {Path(full).relative_to(root)} -> {real}\n".encode())
            if real not in seen:
                seen.add(real)
                keep.append(sub)
        dirs[:] = keep
        files += [Path(d) / f for f in fs]
    return sorted(files)


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def table_digest(df: pd.DataFrame) -> str:
    """Digest of a table's values (timing columns dropped), independent of the file format."""
    df = df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns])
    return _sha(df.to_csv(index=False, float_format="%.17g").encode())


def _read(path: Path) -> pd.DataFrame:
    return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)


def files_digest(root: Path, pattern: str = "**/*") -> str:
    """Digest of the names and bytes of every file under ``root`` matching ``pattern``."""
    h = hashlib.sha256()
    for p in sorted(q for q in root.glob(pattern) if q.is_file()):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def features_digest(path: Path) -> str:
    """Digest of every image's keypoints and descriptors (or stored failure) in an HDF5 file."""
    import h5py

    from ..features import list_images

    h = hashlib.sha256()
    with h5py.File(path, "r") as f:
        for name, err in sorted(list_images(f).items()):
            h.update(name.encode())
            if err is not None:
                h.update(err.encode())
                continue
            for k in ("keypoints", "descriptors"):
                h.update(f[name][k][()].tobytes())
    return h.hexdigest()[:16]


def output_fingerprint(exp_dir: str | Path) -> dict[str, str]:
    """Digest per artefact of an experiment folder (see the module docstring)."""
    exp = Path(exp_dir)
    out: dict[str, str] = {}
    data = exp / "data"
    for d in sorted(p for p in data.iterdir() if p.is_dir()) if data.is_dir() else []:
        out[f"data/{d.name}"] = files_digest(d)
    for p in sorted((exp / "features").glob("*.h5")):
        out[f"features/{p.name}"] = features_digest(p)
    for m in sorted(p for p in (exp / "maps").glob("*") if p.is_dir()):
        out[f"maps/{m.name}"] = files_digest(m, "*.bin")
    for p in sorted((exp / "results").glob("*.parquet")):
        out[f"results/{p.name}"] = table_digest(_read(p))
    for name in ("selection.json",):
        if (exp / name).exists():
            out[name] = _sha((exp / name).read_bytes())
    if (exp / "selection.parquet").exists():
        out["selection.parquet"] = table_digest(_read(exp / "selection.parquet"))
    for p in sorted((exp / "eval").glob("*/*")):
        if p.suffix in (".csv", ".parquet") and p.stem != "compute":
            out[f"eval/{p.parent.name}/{p.name}"] = table_digest(_read(p))
    return out


# Tolerances of a summary value by the last part of its key: (absolute, relative); a value
# matches when |got - want| <= absolute + relative * |want|.
SUMMARY_TOLERANCES = {
    "images": (0, 0.0), "frames": (0, 0.0), "places": (0, 0.0),
    "keypoints": (0, 0.002), "points3D": (0, 0.02), "registered": (0, 0.0),
    "rows": (0, 0.0), "success": (2, 0.01), "median_t_err_m": (0.001, 0.1),
    "recall": (2.0, 0.0), "chosen": (2, 0.02), "failed_slices": (1, 0.0),
}


def output_summary(exp_dir: str | Path) -> dict[str, float]:
    """The values of an experiment folder that hold across machines (see the module
    docstring), keyed ``<artefact>/<what>``."""
    exp = Path(exp_dir)
    out: dict[str, float] = {}
    data = exp / "data"
    for d in sorted(p for p in data.iterdir() if p.is_dir()) if data.is_dir() else []:
        rec = d / "sensors" / "records_camera.txt"
        if rec.is_file():
            rows = [ln.split(",")[0] for ln in rec.read_text().splitlines()
                    if ln.strip() and not ln.startswith("#")]
            out[f"data/{d.name}/images"], out[f"data/{d.name}/frames"] = len(rows), len(set(rows))
    for p in sorted((exp / "features").glob("*.h5")):
        out.update(_features_summary(p, f"features/{p.name}"))
    stats = exp / "maps" / "stats.json"
    if stats.is_file():
        import json

        for cam, m in sorted(json.loads(stats.read_text()).get("maps", {}).items()):
            out[f"maps/{cam}/registered"] = m.get("num_images", 0)
            out[f"maps/{cam}/points3D"] = m.get("num_points3D", 0)
    for p in sorted((exp / "results").glob("*.parquet")):
        if not p.stem.endswith("_prior"):
            out.update(_results_summary(_read(p), f"results/{p.stem}"))
    if (exp / "selection.parquet").exists():
        sel = _read(exp / "selection.parquet")
        out["selection/places"] = len(sel)
        for cam, n in sorted(sel["chosen_camera"].astype(str).value_counts().items()):
            out[f"selection/{cam}/chosen"] = int(n)
    for d in sorted(p for p in (exp / "eval").glob("*") if p.is_dir()):
        out.update(_eval_summary(d, f"eval/{d.name}"))
    return out


def _features_summary(path: Path, key: str) -> dict[str, float]:
    import h5py

    from ..features import list_images

    with h5py.File(path, "r") as f:
        ok = [n for n, err in list_images(f).items() if err is None]
        kp = sum(int(f[n]["keypoints"].shape[0]) for n in ok)
    return {f"{key}/images": len(ok), f"{key}/keypoints": kp}


def _results_summary(df: pd.DataFrame, key: str) -> dict[str, float]:
    import numpy as np

    from ..data.results import RECALL_THRESHOLDS

    out: dict[str, float] = {}
    for cam, g in df.groupby(df["camera"].astype(str), sort=True):
        ok = g["success"].fillna(False).astype(bool).to_numpy()
        t, r = g["t_err_m"].to_numpy(float), g["r_err_deg"].to_numpy(float)
        out[f"{key}/{cam}/rows"] = len(g)
        out[f"{key}/{cam}/success"] = int(ok.sum())
        if np.isfinite(t[ok]).any():
            out[f"{key}/{cam}/median_t_err_m"] = float(np.nanmedian(t[ok]))
        for tt, rr in RECALL_THRESHOLDS:
            hit = ok & (t <= tt) & (r <= rr)
            out[f"{key}/{cam}/{tt:g}m_{rr:g}deg/recall"] = 100.0 * float(hit.mean())
    return out


def _eval_summary(d: Path, key: str) -> dict[str, float]:
    out: dict[str, float] = {}
    if (d / "summary.csv").is_file():
        s = pd.read_csv(d / "summary.csv")
        for r in s[s["log"] == "All"].dropna(subset=["recall_percent"]).itertuples():
            out[f"{key}/{r.policy}/{r.threshold}/recall"] = float(r.recall_percent)
    if (d / "failures.csv").is_file():
        for r in pd.read_csv(d / "failures.csv").itertuples():
            out[f"{key}/{r.policy}/{r.tolerance_m:g}m/failed_slices"] = int(r.failed_slices)
    return out


def summary_mismatches(got: dict[str, float], want: dict[str, float]) -> dict[str, tuple]:
    """The keys whose values differ beyond :data:`SUMMARY_TOLERANCES` (or are in one summary
    only): key -> (got, want)."""
    out = {}
    for k in sorted(set(got) | set(want)):
        g, w = got.get(k), want.get(k)
        if g is None or w is None:
            out[k] = (g, w)
            continue
        a, r = SUMMARY_TOLERANCES[k.rsplit("/", 1)[1]]
        if abs(g - w) > a + r * abs(w) + 1e-12:
            out[k] = (g, w)
    return out

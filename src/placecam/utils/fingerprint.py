"""Content fingerprints: of a stage's inputs, and of what an experiment produced.

``identity(path)`` is what the experiment runner keys a stage by: the bytes of every text file
(kapture's sensors, records, trajectories, rigs) and the size and modification time of every
other file (images, HDF5, models) under ``path``, so a changed dataset, a dataset at another
path with the same image names, or a restored image gives another key.

``output_fingerprint(exp_dir)`` hashes every artefact whose values a change of code must not
alter: the datasets, the features, the maps, the results tables (apart from the measured
``runtime_s`` and the evaluation's ``seconds``), the selection and the evaluation tables. A test
compares it against a stored one, so a refactoring that changes a number is caught.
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
    files = [path] if path.is_file() else sorted(
        Path(d) / f for d, _, fs in os.walk(path) for f in fs)
    for p in files:
        st = p.stat()
        h.update(str(p.relative_to(path) if p != path else p.name).encode())
        if p.suffix in TEXT_SUFFIXES and st.st_size <= MAX_TEXT_BYTES:
            h.update(p.read_bytes())
        else:
            h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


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

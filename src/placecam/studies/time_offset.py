"""Time-offset ablation: the rig's cameras captured one after another, not together.

At an offset of d ms camera k of (FL, FR, SL, SR) captures at t + k d after the frame's
trigger t (:func:`placecam.synth.rig.capture_offsets_us`). The synthetic query drive is
rendered again so (:func:`render_offset_query`): each camera at the rig pose of its own
capture time, its own timestamp in records_camera.txt, the rig's pose at every such timestamp
in trajectories.txt. It is then localized two ways:

- **interpolated** (the offsets known): the images within ``3 d`` of a trigger grouped into
  one frame (``localize.time_tolerance_us``, :mod:`placecam.data.time_groups`), GPnP moving
  each camera to the trigger's time with the rig's motion. Where ``3 d`` exceeds the time
  between two frames (1 m at up to ~33 m/s on the highway: 30 ms), grouping by time alone
  would join an image to the next frame; the query is therefore split into ``k`` interleaved
  datasets (every k-th frame, :func:`phase_datasets`) whose frames lie more than ``3 d``
  apart, each localized on its own, and their results joined.
- **simultaneous** (the offsets unknown): the same images recorded at the trigger's timestamp
  (the synchronized dataset's text files, :func:`simultaneous_dataset`), GPnP combining them
  as if taken together.

A single camera needs no synchronization: its row measures the rig at its own capture time
and is judged against the rig's pose then, so both variants use the interpolated run's
single-camera rows (by construction those of the synchronized images' features, matched the
same way) and differ only in their GPnP rows.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError

VARIANTS = ("interpolated", "simultaneous")
GPNP_PREFIX = "gpnp"


def capture_spread_us(offset_ms: float, cameras: int = 4) -> int:
    """The time from a frame's first camera to its last (``(cameras - 1) d``), microseconds."""
    return int(round((cameras - 1) * float(offset_ms) * 1000.0))


def phases_needed(trigger_times_us: np.ndarray, spread_us: int) -> int:
    """The fewest interleaved datasets whose frames lie more than ``spread_us`` apart."""
    t = np.sort(np.asarray(trigger_times_us, np.int64))
    if spread_us <= 0 or len(t) < 2:
        return 1
    k = 1
    while k < len(t) and np.min(t[k:] - t[:-k]) <= spread_us:
        k += 1
    return k


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    """A kapture CSV file's comment lines and rows (fields stripped)."""
    head, rows = [], []
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            head.append(line)
        else:
            rows.append([f.strip() for f in line.split(",")])
    return head, rows


def _write_rows(path: Path, head: list[str], rows: list[list[str]]) -> None:
    path.write_text("\n".join([*head, *(", ".join(r) for r in rows)]) + "\n")


_RECORDS = ("records_camera.txt", "trajectories.txt", "records_gnss.txt")


def _dataset_without_records(src: Path, dst: Path) -> None:
    """A kapture folder ``dst`` with ``src``'s sensor files but its records (cameras,
    trajectories, GNSS), which the caller writes; the images linked."""
    (dst / "sensors").mkdir(parents=True)
    for f in (src / "sensors").iterdir():
        if f.is_file() and f.name not in _RECORDS:
            shutil.copy2(f, dst / "sensors" / f.name)
    _link_tree(src / "sensors" / "records_data", dst / "sensors" / "records_data")


def _link_tree(src: Path, dst: Path) -> None:
    """Every file under ``src`` as a symbolic link under ``dst`` (same relative path)."""
    for d, _, files in os.walk(src):
        rel = Path(d).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            os.symlink(Path(d).resolve() / f, dst / rel / f)


def _trigger_of(src: Path, synced: Path) -> dict[int, int]:
    """Each record timestamp of ``src`` -> its frame's trigger timestamp, by image name (the
    synchronized dataset ``synced`` records every image at its trigger)."""
    trig = {r[2]: int(r[0]) for r in _rows(synced / "sensors" / "records_camera.txt")[1]}
    out = {}
    for r in _rows(src / "sensors" / "records_camera.txt")[1]:
        if r[2] not in trig:
            raise InputError(f"image {r[2]} is not in the synchronized query", synced)
        out[int(r[0])] = trig[r[2]]
    return out


def phase_datasets(src: Path, synced: Path, k: int, dst_root: Path) -> list[Path]:
    """``src`` (one kapture record per camera and capture time) split into ``k`` datasets:
    the records of the ``j``-th frame (by trigger time; an image's frame is its frame in the
    synchronized ``synced``) go to dataset ``j mod k``. Text files filtered, images linked."""
    src, synced = Path(src), Path(synced)
    of = _trigger_of(src, synced)
    order = {t: j for j, t in enumerate(sorted(set(of.values())))}
    out = []
    for p in range(k):
        dst = dst_root / f"phase{p}"
        shutil.rmtree(dst, ignore_errors=True)
        _dataset_without_records(src, dst)
        for name in _RECORDS:
            if (src / "sensors" / name).exists():
                head, rows = _rows(src / "sensors" / name)
                keep = [r for r in rows if int(r[0]) in of and order[of[int(r[0])]] % k == p]
                _write_rows(dst / "sensors" / name, head, keep)
        out.append(dst)
    return out


def simultaneous_dataset(synced: Path, offset_query: Path, dst: Path) -> Path:
    """The offset-rendered images recorded as if taken together: the synchronized query's
    text files (every camera at the trigger's timestamp, the rig's pose then), images linked
    to ``offset_query``'s."""
    synced, dst = Path(synced), Path(dst)
    shutil.rmtree(dst, ignore_errors=True)
    (dst / "sensors").mkdir(parents=True)
    for f in (synced / "sensors").iterdir():
        if f.is_file():
            shutil.copy2(f, dst / "sensors" / f.name)
    _link_tree(Path(offset_query) / "sensors" / "records_data", dst / "sensors" / "records_data")
    return dst


def frame_subset(synced: Path, step: int, dst: Path) -> Path:
    """Every ``step``-th frame (by trigger time) of the synchronized query ``synced``, as a
    dataset of its own at ``dst`` (the whole query for 1)."""
    if step == 1:
        return Path(synced)
    tmp = phase_datasets(synced, synced, step, dst.parent / (dst.name + ".phases"))
    shutil.rmtree(dst, ignore_errors=True)
    tmp[0].rename(dst)
    shutil.rmtree(dst.parent / (dst.name + ".phases"))
    return dst


def frame_indices(dataset: Path) -> list[int]:
    """The synthetic frame index of every image of a dataset (``FL/004512.jpg`` -> 4512)."""
    rows = _rows(Path(dataset) / "sensors" / "records_camera.txt")[1]
    return sorted({int(Path(r[2]).stem) for r in rows})


def render_offset_query(out_dir: Path, offset_ms: float, data_conf, workers: int,
                        synced: Path) -> Path:
    """The query drive of the experiment's synthetic data rendered with ``offset_ms``, the
    frames of the synchronized ``synced`` only (``out_dir/query``, a dataset of those frames
    at ``out_dir/query_frames``); a synthetic experiment only."""
    from ..synth import generate

    if data_conf.source != "synth":
        raise InputError("the time-offset ablation re-renders the query: synthetic data only "
                         "(data.source = 'synth')", "ablation.time_offset")
    res = generate(out_dir, scenario=data_conf.scenario, seed=data_conf.seed,
                   length_m=data_conf.length_m,
                   size=tuple(data_conf.size) if data_conf.size else None, traverses=["query"],
                   gnss_sigma_m=data_conf.gnss_sigma_m, workers=workers, progress=False,
                   capture_offset_ms=offset_ms, frames={"query": frame_indices(synced)},
                   stretches=data_conf.stretches)
    sub = out_dir / "query_frames"
    shutil.rmtree(sub, ignore_errors=True)
    trig = {r[2]: int(r[0]) for r in _rows(synced / "sensors" / "records_camera.txt")[1]}
    keep = set(trig)
    src = res["query"]
    _dataset_without_records(src, sub)
    stamps = {r[0] for r in _rows(src / "sensors" / "records_camera.txt")[1] if r[2] in keep}
    for name in _RECORDS:
        if (src / "sensors" / name).exists():
            head, rows = _rows(src / "sensors" / name)
            _write_rows(sub / "sensors" / name, head, [r for r in rows if r[0] in stamps])
    return sub


def combine(interpolated: pd.DataFrame, simultaneous: pd.DataFrame | None) -> dict[str, pd.DataFrame]:
    """The results table of each variant: the interpolated run's, and its single-camera rows
    with the simultaneous run's GPnP rows."""
    out = {"interpolated": interpolated.sort_values(["timestamp", "camera"], ignore_index=True)}
    if simultaneous is not None:
        single = interpolated[~interpolated["camera"].str.startswith(GPNP_PREFIX)]
        gp = simultaneous[simultaneous["camera"].str.startswith(GPNP_PREFIX)]
        out["simultaneous"] = pd.concat([single, gp]).sort_values(
            ["timestamp", "camera"], ignore_index=True)
    return out


def localize_variants(*, query: Path, synced: Path, offset_ms: float, work: Path, conf: dict,
                      maps_dir: Path, mapping_dir: Path, mapping_features: Path,
                      query_features: Path, workers: int, error_frame: str = "rig"
                      ) -> dict[str, Path]:
    """Localize the offset-rendered ``query`` both ways (module docstring); returns variant ->
    results table (``work/results/<variant>.parquet``). ``synced``: the synchronized query
    (its text files give the trigger times and the simultaneous records)."""
    from ..data.kapture_io import read_traverse
    from ..localize import localize_traverse
    from ..utils.fileio import write_table

    spread = capture_spread_us(offset_ms)
    trig = np.array([f.timestamp for f in read_traverse(synced).frames], np.int64)
    k = phases_needed(trig, spread)
    run = dict(maps_dir=maps_dir, mapping_dir=mapping_dir, mapping_features=mapping_features,
               query_features=query_features, workers=workers, error_frame=error_frame,
               progress=False, write_kapture=False)
    parts = []
    sources = phase_datasets(query, synced, k, work / "phases") if spread else [query]
    for p, src in enumerate(sources):
        parts.append(localize_traverse(query_dir=src, out=work / "phases" / f"phase{p}.parquet",
                                       conf={**conf, "time_tolerance_us": spread}, **run))
    out = {"interpolated": work / "results" / "interpolated.parquet"}
    sim = None
    if spread:
        simultaneous_dataset(synced, query, work / "simultaneous")
        sim = localize_traverse(query_dir=work / "simultaneous", conf=conf,
                                out=work / "phases" / "simultaneous.parquet", **run)
        out["simultaneous"] = work / "results" / "simultaneous.parquet"
    tables = combine(pd.concat(parts, ignore_index=True), sim)
    for v, path in out.items():
        write_table(tables[v], path)
    return out

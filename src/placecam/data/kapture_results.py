"""Localization results as kapture datasets, for kapture-localization's tools."""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from .kapture_io import kapture_rig, kapture_sensors
from .results import GPNP


def write_kapture_results(df: pd.DataFrame, query, out_dir: Path) -> Path:
    """Successful estimates as kapture datasets, one per camera (``out_dir/<camera>/``) and
    ``out_dir/gpnp/`` (rig poses + rigs.txt), each with sensors and records of its images and
    ``image_list.txt``, so that kapture-localization scores exactly the rows of the table::

        kapture_evaluate.py -i OUT/FL -gt QUERY_DIR -l OUT/FL/image_list.txt
    """
    import shutil

    import kapture
    from kapture.io.csv import kapture_to_dir

    tmp = out_dir.with_name(out_dir.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    fr_by_ts = query.frame_by_timestamp()
    for cam, g in df.groupby("camera"):
        records = kapture.RecordsCamera()
        traj = kapture.Trajectories()
        rigs = None
        if cam == GPNP:
            rigs = kapture_rig(query.cam_from_rig, query.rig_id)
            used = sorted(query.cam_from_rig)
        else:
            used = [cam]
        sensors = kapture_sensors(query.cameras, used)
        for r in g.itertuples(index=False):
            fr = fr_by_ts[int(r.timestamp)]
            for c in used:
                if c in fr.images:
                    records[int(r.timestamp), c] = fr.images[c]
            if r.success:
                dev = (query.rig_id or "rig") if cam == GPNP else cam
                traj[int(r.timestamp), dev] = kapture.PoseTransform(
                    r=[r.qw, r.qx, r.qy, r.qz], t=[r.tx, r.ty, r.tz])
        kd = kapture.Kapture(sensors=sensors, rigs=rigs, records_camera=records,
                             trajectories=traj)
        kapture_to_dir(str(tmp / str(cam)), kd)
        # the images this camera's rows cover, for kapture_evaluate.py --image-list
        names = sorted(n for _, _, n in kapture.flatten(records))
        (tmp / str(cam) / "image_list.txt").write_text("".join(n + "\n" for n in names))
    if out_dir.exists():
        shutil.rmtree(out_dir)
    if tmp.exists():
        os.replace(tmp, out_dir)
    return out_dir

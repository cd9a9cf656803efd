"""The coarse prior of each query frame: where to look in the map.

GNSS records (``records_gnss.txt``; a frame without a fix takes the fix interpolated in time
when ``bridge_gnss_gaps``), or the ground-truth positions of the trajectories (an oracle
prior, which no vehicle has: chosen by ``auto`` only when there is no GNSS, with a warning).
"""

from __future__ import annotations

import logging

import numpy as np

from ..data.dataset import Traverse
from ..errors import InputError

log = logging.getLogger(__name__)

PRIOR_MODES = ("auto", "gnss", "pose")


def frame_priors(query: Traverse, conf: dict) -> tuple[np.ndarray, str]:
    """Prior positions [F x 3] of the query's frames (NaN where none) and the prior's kind."""
    gnss = query.gnss_positions()
    gt = query.frame_positions()
    mode = conf["prior"]
    has_gnss = np.isfinite(gnss).all(1).any()
    has_gt = np.isfinite(gt).all(1).any()
    if mode == "auto":
        mode = "gnss" if has_gnss else "pose"
        if mode == "pose":
            if not has_gt:
                raise InputError("the query has no prior: no GNSS records (records_gnss.txt) "
                                 "and no poses (trajectories.txt)", query.root)
            log.warning("%s: no GNSS records; using the ground-truth positions as the retrieval "
                        "prior (oracle prior)", query.root)
    if mode == "gnss":
        if not has_gnss:
            raise InputError("prior='gnss' but the query has no GNSS records", query.root)
        if conf.get("bridge_gnss_gaps", True):
            from ..data.frames import bridge_prior_gaps

            gnss = bridge_prior_gaps(np.array([f.timestamp for f in query.frames]), gnss)
        return gnss, "gnss"
    if mode == "pose":
        if not has_gt:
            raise InputError("prior='pose' but the query has no poses", query.root)
        return gt, "pose"
    raise InputError(f"unknown prior {mode!r} ({', '.join(PRIOR_MODES)})", "localize.prior")

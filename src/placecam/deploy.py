"""Deploy mode: which camera to localize at each query frame, from a selection file.

``selection.json`` as :mod:`placecam.selection` writes it (places along the route with their
chosen camera), or a minimal one from elsewhere (``places`` with ``place_id``, ``centre_xyz``
and ``chosen_camera`` only). :func:`placecam.localize.main` uses it to localize only the chosen
camera of each frame's place.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError


def load_selection(path: str | Path) -> dict:
    from .fileio import read_json

    path = Path(path)
    sel = read_json(path, "selection file")
    if not sel.get("places"):
        raise InputError("the selection has no places", path)
    for i, p in enumerate(sel["places"]):
        for k in ("place_id", "centre_xyz", "chosen_camera"):
            if k not in p:
                raise InputError(f"place without {k!r}", path, f"places[{i}]")
    return sel


def assign_places(selection: dict, prior_xyz: np.ndarray) -> np.ndarray:
    """Index into ``selection["places"]`` of each prior [N x 3]; -1 = no place (off the route).

    A full placecam selection (with ``route_xyz``/``route_s``) uses the route-based assignment
    of :func:`placecam.places.assign_places` (nearest place centre along the route, off-route
    priors beyond ``max_offroute_m`` get no place); a minimal one (places with ``centre_xyz``
    only) the place whose centre is nearest horizontally.
    """
    prior = np.atleast_2d(np.asarray(prior_xyz, np.float64))
    if "route_xyz" in selection and "route_s" in selection:
        from .places import Places, Route
        from .places import assign_places as assign_on_route

        pl = selection["places"]
        places = Places(Route(np.array(selection["route_xyz"], float),
                              np.array(selection["route_s"], float)),
                        np.array([p["s_start_m"] for p in pl], float),
                        np.array([p["s_end_m"] for p in pl], float))
        idx, _, _ = assign_on_route(places, prior, float(selection.get("max_offroute_m", 30.0)))
        return idx
    centres = np.array([p["centre_xyz"] for p in selection["places"]], np.float64)
    d = np.linalg.norm(prior[:, None, :2] - centres[None, :, :2], axis=2)
    return np.argmin(d, axis=1)

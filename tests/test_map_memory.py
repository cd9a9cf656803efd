"""Memory bounded by the region (issue 18, item 4): a localization worker keeps only the map
images' names and centres, reads each map image's 3D points on demand and holds at most
``cache_size`` images' points, with the correspondences of the whole-map loader."""

from __future__ import annotations

import multiprocessing

import h5py
import numpy as np
import pytest

from kapture_fixtures import case
from placecam import features as features_mod
from placecam import localize
from placecam.localization import matching
from placecam.localization.frame import correspondences
from placecam.localization.maps import NameCamera, load_maps


@pytest.fixture(scope="module")
def percam(tmp_path_factory):
    return case(tmp_path_factory, "percam")


def _maps(c, cache_size):
    return load_maps(c["maps"], ["FL", "SL"], NameCamera({}).get, c["map_h5"], cache_size)


def _whole_index(cmap):
    with h5py.File(cmap.model_dir / "index.h5", "r") as f:
        off, rows, xyz = f["offsets"][()], f["p3d_rows"][()], f["points3D"][()]
    return [rows[off[i]:off[i + 1]] for i in cmap.image], xyz


def _whole_map_correspondences(feats, cmap, prior, conf):
    """The loader of earlier releases: every image's keypoint rows and all 3D points held."""
    from placecam.localization import pairs

    p3d_idx, points3D = _whole_index(cmap)
    top = pairs.nearest_images(prior[:2], cmap.centers[:, :2], int(conf["top_k"]))
    dq = matching.normalize_descriptors(feats["descriptors"])
    out = []
    for k in top:
        m = matching.match_descriptors(dq, cmap.descriptors(int(k)), conf["matching"],
                                       normalized=True)
        if len(m) == 0:
            continue
        p = p3d_idx[int(k)][m[:, 1]]
        out.append(np.stack([m[p >= 0, 0], p[p >= 0]], 1))
    u = np.unique(np.concatenate(out), axis=0)
    return feats["keypoints"][u[:, 0]].astype(np.float64), points3D[u[:, 1]], u[:, 0]


def test_a_map_holds_the_3d_points_of_at_most_cache_size_images(percam):
    cmap = _maps(percam, cache_size=3)["FL"]
    p3d_idx, points3D = _whole_index(cmap)
    assert cmap.held_images() == 0  # loading reads names and centres only
    for k in range(len(cmap.names)):
        ip = cmap.image_points(k)
        assert cmap.held_images() == min(k + 1, 3)
        np.testing.assert_array_equal(ip.rows, p3d_idx[k])
        ok = ip.rows >= 0
        assert ok.sum() > 20
        np.testing.assert_array_equal(ip.xyz_of(ip.rows[ok]), points3D[ip.rows[ok]])
    n = len(cmap.names)
    assert n > 6 and list(cmap._points) == [n - 3, n - 2, n - 1]  # the most recent three
    cmap.image_points(n - 3)  # a hit moves it to the end; the next miss evicts n - 2
    cmap.image_points(0)
    assert list(cmap._points) == [n - 1, n - 3, 0] and cmap.held_images() == 3
    cmap.close()


def test_correspondences_equal_the_whole_map_loaders_value_for_value(percam):
    conf = dict(localize.default_conf)
    maps = _maps(percam, cache_size=2)  # fewer than top_k: images are evicted and read again
    total = 0
    with h5py.File(percam["query_h5"], "r") as qf:
        names = [n for cam in ("FL", "SL") for n in (f"{cam}/{i}" for i in qf[cam])]
        assert len(names) == 8
        for name in names:
            cmap = maps[name.split("/")[0]]
            feats = features_mod.read_features(qf, name)
            prior = cmap.centers[len(cmap.centers) // 2]
            new = correspondences(feats, cmap, prior, conf)
            old = _whole_map_correspondences(feats, cmap, prior, conf)
            for a, b in zip(new, old, strict=True):
                assert a.dtype == b.dtype
                np.testing.assert_array_equal(a, b)
            total += len(new[0])
            assert cmap.held_images() <= 2
    assert total > 400
    for m in maps.values():
        m.close()


def _child_points(cmap, k, q):
    ip = cmap.image_points(k)
    q.put((ip.rows, ip.xyz, cmap._index is not None))
    cmap.close()


def test_a_forked_worker_reads_the_index_through_its_own_handle(percam):
    cmap = _maps(percam, cache_size=4)["SL"]
    here = cmap.image_points(1)  # the parent opens index.h5 before the fork
    parent_file = cmap._index
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_points, args=(cmap, 5, q))
    p.start()
    rows, xyz, opened = q.get(timeout=60)
    p.join(60)
    assert p.exitcode == 0 and opened
    ref = cmap.image_points(5)
    np.testing.assert_array_equal(rows, ref.rows)
    np.testing.assert_array_equal(xyz, ref.xyz)
    assert cmap._index is parent_file and parent_file.id.valid  # the parent's still open
    assert len(here.ids) > 20
    cmap.close()

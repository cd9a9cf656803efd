"""The stages on Dask distributed: the same outputs as the local pool, faults, errors.

A 2-worker LocalCluster (processes of one thread, as a cluster's workers are) runs the
features, the per-camera maps and the localization of the hand-made rig dataset; the tables
must equal the local pool's value for value (``runtime_s`` aside). A worker killed mid-run
loses only its in-flight frames; a killed run resumes from its checkpoint.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import h5py
import numpy as np
import pandas as pd
import pytest

from kapture_fixtures import case, make_traverse, make_world
from placecam import features, localize, mapping
from placecam.cli import main
from placecam.errors import InputError
from placecam.localization import checkpoint
from placecam.utils.executor import LOCAL_CLUSTER_CONFIG, executor_spec

distributed = pytest.importorskip("distributed")
dask = pytest.importorskip("dask")


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return case(tmp_path_factory, "rig")


@pytest.fixture(scope="module")
def cluster():
    with dask.config.set(LOCAL_CLUSTER_CONFIG), distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True,
            dashboard_address=None) as c, distributed.Client(c) as client:
        yield c, client


N_LONG = 10


@pytest.fixture(scope="module")
def long_query(rig, tmp_path_factory):
    """N_LONG query frames over the rig case's world (no features file: the workers extract
    the query images, read by path), and their table localized in this process."""
    q = tmp_path_factory.mktemp("long") / "query"
    make_traverse(q, make_world(14.0, seed=0), np.linspace(2.5, 10.5, N_LONG), lateral=0.4,
                  yaw_jitter_deg=1.0, cameras=rig["cameras"], gnss_sigma=1.0, seed=7, t0=2000)
    return q, _localize(rig, q.parent / "ref.parquet", query=q, query_features=None)


def _localize(c, out, query=None, query_features="default", **kw) -> pd.DataFrame:
    return localize.localize_traverse(
        maps_dir=c["maps"], mapping_dir=c["mapping"], query_dir=query or c["query"],
        query_features=c["query_h5"] if query_features == "default" else query_features,
        mapping_features=c["map_h5"], out=out, progress=False, write_kapture=False, **kw)


def _plan(c, query, out):
    conf = localize.merge_conf(localize.default_conf, None, "localize")
    return localize.plan(maps_dir=c["maps"], mapping_dir=c["mapping"], query_dir=query,
                         mapping_features=c["map_h5"], query_features=None, out=out, conf=conf)


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.drop(columns="runtime_s"), b.drop(columns="runtime_s"))


def test_dask_localization_equals_the_local_pool_value_for_value(rig, cluster, tmp_path):
    pool = _localize(rig, tmp_path / "pool.parquet", workers=2)
    dask = _localize(rig, tmp_path / "dask.parquet", workers=2, executor="dask",
                     scheduler=cluster[0].scheduler_address)
    _same(pool, dask)
    assert len(dask) == 5 * 5 - 1  # 5 frames x (4 cameras + gpnp), SR absent from one
    assert dask["success"].sum() >= 18
    assert not (tmp_path / "dask.parquet.partial.jsonl").exists()


def test_a_local_cluster_of_its_own_gives_the_same_table(rig, tmp_path):
    here = _localize(rig, tmp_path / "here.parquet")
    own = _localize(rig, tmp_path / "own.parquet", workers=2, executor="dask")  # no scheduler
    _same(here, own)


def test_dask_features_and_maps_equal_the_local_pool(rig, cluster, tmp_path):
    addr = cluster[0].scheduler_address
    h5 = features.extract_traverse(rig["mapping"], tmp_path / "m.h5", workers=2,
                                   progress=False, executor="dask", scheduler=addr)
    with h5py.File(h5, "r") as a, h5py.File(rig["map_h5"], "r") as b:
        names = features.list_images(a)
        assert names == features.list_images(b) and len(names) == 14 * 4
        for n in names:
            fa, fb = features.read_features(a, n), features.read_features(b, n)
            assert np.array_equal(fa["keypoints"], fb["keypoints"]), n
            assert np.array_equal(fa["descriptors"], fb["descriptors"]), n
    st = mapping.build_maps(rig["mapping"], h5, tmp_path / "maps", workers=2, executor="dask",
                            scheduler=addr)
    ref = mapping.build_maps(rig["mapping"], rig["map_h5"], tmp_path / "maps_pool", workers=2)
    assert list(st["maps"]) == ["FL", "FR", "SL", "SR"]
    for cam, s in ref["maps"].items():
        got = {k: v for k, v in st["maps"][cam].items() if k != "runtime_s"}
        assert got == {k: v for k, v in s.items() if k != "runtime_s"}, cam
        assert s["num_points3D"] > 100
        with h5py.File(tmp_path / "maps" / cam / "index.h5") as a, \
                h5py.File(tmp_path / "maps_pool" / cam / "index.h5") as b:
            assert np.array_equal(a["points3D"][()], b["points3D"][()]), cam


def _transitions(client) -> list[tuple[str, str, str]]:
    return client.run_on_scheduler(lambda dask_scheduler: [
        (str(e[0]), e[1], e[2]) for e in dask_scheduler.transition_log])


def test_a_killed_worker_loses_only_its_in_flight_frames(rig, long_query, tmp_path):
    query, ref = long_query
    p = _plan(rig, query, tmp_path / "dask.parquet")
    with dask.config.set(LOCAL_CLUSTER_CONFIG), distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True,
            dashboard_address=None) as c, distributed.Client(c) as client:
        res: dict = {}
        th = threading.Thread(target=lambda: res.update(done=localize.run(
            p, 2, False, executor="dask", scheduler=c.scheduler_address, chunk=1)))
        th.start()
        t0 = time.monotonic()
        ckpt = p.checkpoint_path
        while not ckpt.exists() or len(ckpt.read_text().splitlines()) < 2:  # a frame finished
            assert time.monotonic() - t0 < 60 and th.is_alive()
            time.sleep(0.01)
        busy = [a for a, keys in client.processing().items() if keys]
        pids = client.run(os.getpid)
        os.kill(pids[busy[0]], signal.SIGKILL)
        stored = set(checkpoint.read_checkpoint(ckpt, p.key))  # delivered before the kill
        th.join(120)
        log = [t for t in _transitions(client) if t[0].startswith("_localize_chunk")]
    assert not th.is_alive() and len(res["done"]) == N_LONG
    runs: dict[int, int] = {}  # task (= frame, chunk 1) -> times it finished on a worker
    for key, start, end in log:
        if (start, end) == ("processing", "memory"):
            i = int(key.split("-")[1])
            runs[i] = runs.get(i, 0) + 1
    lost = {int(k.split("-")[1]) for k, s, e in log if (s, e) == ("processing", "released")}
    again = lost | {i for i, n in runs.items() if n > 1}
    assert len(runs) == N_LONG and 1 <= len(again) <= 3  # the victim's in-flight frames
    assert stored and not {p.jobs[i].timestamp for i in again} & stored  # none delivered
    _same(ref, localize.assemble(p, res["done"], write_kapture=False))


_RUN = """
import sys
from pathlib import Path
from placecam import localize
c = dict(maps=Path(sys.argv[1]), mapping=Path(sys.argv[2]), map_h5=Path(sys.argv[3]))
conf = localize.merge_conf(localize.default_conf, None, "localize")
p = localize.plan(maps_dir=c["maps"], mapping_dir=c["mapping"], query_dir=Path(sys.argv[4]),
                  mapping_features=c["map_h5"], query_features=None, out=Path(sys.argv[5]),
                  conf=conf)
localize.run(p, 2, False, executor="dask", scheduler=sys.argv[6], chunk=1)
"""


def test_a_killed_dask_run_resumes_recomputing_no_finished_frame(rig, long_query, cluster,
                                                                 tmp_path, caplog):
    query, ref = long_query
    out = tmp_path / "r.parquet"
    args = [str(rig[k]) for k in ("maps", "mapping", "map_h5")]
    proc = subprocess.Popen([sys.executable, "-c", _RUN, *args, str(query), str(out),
                             cluster[0].scheduler_address])
    ckpt = out.with_name(out.name + ".partial.jsonl")
    t0 = time.monotonic()
    while not ckpt.exists() or len(ckpt.read_text().splitlines()) < 4:  # 3 frames finished
        assert time.monotonic() - t0 < 90 and proc.poll() is None
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = len(ckpt.read_text().splitlines()) - 1
    assert 3 <= kept < N_LONG
    p = _plan(rig, query, out)
    with caplog.at_level("INFO", logger="placecam.localize"):
        done = localize.run(p, 2, False, executor="dask", scheduler=cluster[0].scheduler_address)
    assert f"{N_LONG} frames, {N_LONG - kept} to localize" in caplog.text
    _same(ref, localize.assemble(p, done, write_kapture=False))


def test_a_workers_error_is_one_error_line_naming_the_image(rig, cluster, tmp_path, capsys):
    bad = tmp_path / "mapping.h5"
    shutil.copy(rig["map_h5"], bad)
    with h5py.File(bad, "a") as f:
        for n in [n for n in features.list_images(f) if n.startswith("FL/")]:
            del f[n]["descriptors"]  # the FL map's descriptors lost
    with pytest.raises(SystemExit) as exc:
        main(["localize", "--maps-dir", str(rig["maps"]), "--query", str(rig["query"]),
              "--out", str(tmp_path / "r.parquet"), "--mapping-features", str(bad),
              "--query-features", str(rig["query_h5"]), "--executor", "dask",
              "--scheduler", cluster[0].scheduler_address])
    assert exc.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()
           and not ln.startswith("localize:")]  # the progress bar aside
    assert len(err) == 1 and err[0].startswith(f"error: {bad}: FL/0000")  # no traceback
    assert err[0].endswith(": no features for map image")


def test_the_executor_setting_is_checked_where_it_is_set():
    assert executor_spec("dask", "tcp://h:8786", 3).workers == 3
    with pytest.raises(InputError, match="executor: must be 'local' or 'dask', got 'ray'"):
        executor_spec("ray")
    with pytest.raises(InputError, match="scheduler: a scheduler address needs executor"):
        executor_spec("local", "tcp://h:8786")
    with pytest.raises(InputError, match="scheduler: must be an address"):
        executor_spec("dask", "h:8786")
    from placecam.config import config_from_dict

    conf = config_from_dict({"executor": "dask", "scheduler": "tcp://h:8786", "workers": 4})
    assert (conf.executor, conf.scheduler, conf.workers) == ("dask", "tcp://h:8786", 4)
    with pytest.raises(InputError, match="x.toml: executor: must be 'local' or 'dask'"):
        config_from_dict({"executor": "slurm"}, "x.toml")



def _malloc_trim(_state) -> str | None:
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def test_placecams_own_local_cluster_leaves_the_malloc_trim_threshold_unset(monkeypatch):
    """Dask's nanny would start workers with MALLOC_TRIM_THRESHOLD_=65536, which made
    localization 25 % slower in the worker (docs/scaling.md); placecam's own cluster leaves it
    unset (a value in the caller's environment is the caller's choice, and is kept)."""
    from placecam.utils.executor import Task, open_executor

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with open_executor(executor_spec("dask", None, 1), None, 2) as ex:
        got = [r for _, r in ex.completed([Task("env", _malloc_trim)])]
    assert got == [None]

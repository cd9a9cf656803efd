"""Never a silently wrong result: caches keyed by their inputs' content, images that do not
fit their camera, a full disk, outputs that cannot be written."""

from __future__ import annotations

import os
import shutil
from collections import namedtuple

import h5py
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from kapture_fixtures import case, count_localized_frames
from placecam import features, localize, mapping
from placecam.cli import main
from placecam.errors import InputError


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return case(tmp_path_factory, "rig")


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _localize(c, query, out, qf=None, maps=None):
    return localize.localize_traverse(maps_dir=maps or c["maps"], mapping_dir=c["mapping"],
                                      query_dir=query, query_features=qf,
                                      mapping_features=c["map_h5"], out=out, progress=False)


def test_a_changed_image_is_extracted_again(rig, tmp_path, caplog):
    q = _copy(rig["query"], tmp_path / "q")
    h5 = features.extract_traverse(q, tmp_path / "q.h5", progress=False)
    img = q / "sensors" / "records_data" / "FL" / "001000.png"
    Image.open(img).transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(img)
    before = features.read_features(h5, "FL/001000.png")["keypoints"]
    calls = []
    orig = features._extract_job

    def spy(job):
        calls.append(job[0])
        return orig(job)

    features._extract_job, saved = spy, orig
    try:
        features.extract_traverse(q, h5, progress=False)
    finally:
        features._extract_job = saved
    assert calls == ["FL/001000.png"]
    assert "1 images changed (or appeared)" in caplog.text
    after = features.read_features(h5, "FL/001000.png")["keypoints"]
    assert not np.array_equal(np.sort(before[:, 0]), np.sort(after[:, 0]))


def test_a_missing_image_restored_later_is_no_longer_a_cached_failure(rig, tmp_path):
    q = _copy(rig["query"], tmp_path / "q")
    h5 = features.extract_traverse(q, tmp_path / "q.h5", progress=False)
    with h5py.File(h5, "r") as f:
        assert features.list_images(f)["FR/001002.png"].startswith("FileNotFoundError")
    # the image appears (here: the camera's image of the frame before)
    shutil.copy(q / "sensors" / "records_data" / "FR" / "001001.png",
                q / "sensors" / "records_data" / "FR" / "001002.png")
    features.extract_traverse(q, h5, progress=False)
    with h5py.File(h5, "r") as f:
        assert features.list_images(f)["FR/001002.png"] is None


def test_another_traverse_with_the_same_image_names_is_extracted_again(rig, tmp_path):
    h5 = tmp_path / "q.h5"
    features.extract_traverse(rig["query"], h5, progress=False)
    other = _copy(rig["query"], tmp_path / "other")  # the same names, other images
    data = other / "sensors" / "records_data"
    with h5py.File(h5, "r") as f:
        changed = sorted(n for n, why in features.list_images(f).items()
                         if why is None and n.split("/")[0] in ("FL", "SL"))
    assert len(changed) >= 8
    for n in changed:
        Image.open(data / n).transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(data / n)
    before = {n: features.read_features(h5, n)["keypoints"] for n in changed}
    features.extract_traverse(other, h5, progress=False)
    with h5py.File(h5, "r") as f:
        for n in changed:
            assert f[n].attrs["source"] == features.image_source(data / n), n
            assert not np.array_equal(f[n]["keypoints"][()], before[n]), n


def test_maps_of_another_mapping_traverse_are_rebuilt_not_reused(rig, tmp_path):
    out = tmp_path / "maps"
    mapping.build_maps(rig["mapping"], rig["map_h5"], out, cameras=["FL"])
    first = (out / "FL" / "points3D.bin").stat().st_mtime_ns
    m2 = _copy(rig["mapping"], tmp_path / "m2")
    traj = m2 / "sensors" / "trajectories.txt"
    traj.write_text(traj.read_text() + "\n")  # same poses, other bytes: another input
    mapping.build_maps(m2, rig["map_h5"], out, cameras=["FL"])
    assert (out / "FL" / "points3D.bin").stat().st_mtime_ns != first
    again = (out / "FL" / "points3D.bin").stat().st_mtime_ns
    mapping.build_maps(m2, rig["map_h5"], out, cameras=["FL"])  # unchanged: kept
    assert (out / "FL" / "points3D.bin").stat().st_mtime_ns == again


def test_a_localize_checkpoint_of_other_maps_is_discarded(rig, tmp_path, monkeypatch):
    out = tmp_path / "r.parquet"
    count_localized_frames(monkeypatch, die_after=2)
    with pytest.raises(KeyboardInterrupt):
        _localize(rig, rig["query"], out, rig["query_h5"])
    assert out.with_name(out.name + ".partial.jsonl").exists()
    maps2 = _copy(rig["maps"], tmp_path / "maps2")
    stats = maps2 / "stats.json"
    stats.write_text(stats.read_text().replace('"num_pairs"', '"num_pairs" ', 1))  # other maps
    calls = count_localized_frames(monkeypatch)
    _localize(rig, rig["query"], out, rig["query_h5"], maps=maps2)
    assert len(calls) == 5  # every frame again, none taken from the old checkpoint


def test_an_image_of_another_size_than_its_camera_is_a_failure_with_its_reason(rig, tmp_path):
    q = _copy(rig["query"], tmp_path / "q")
    img = q / "sensors" / "records_data" / "FL" / "001000.png"
    im = Image.open(img)
    im.resize((im.width // 2, im.height // 2)).save(img)
    df = _localize(rig, q, tmp_path / "r.parquet")
    row = df[(df.timestamp == 1000) & (df.camera == "FL")].iloc[0]
    assert not row.success
    assert row.error == ("FL/001000.png: the image is 160x120 but sensors.txt gives camera FL "
                         "320x240")


def test_a_full_disk_ends_with_an_error_and_a_readable_resumable_file(rig, tmp_path,
                                                                      monkeypatch):
    h5 = tmp_path / "q.h5"
    Usage = namedtuple("Usage", "total used free")
    writes = []
    real = shutil.disk_usage

    def filling(path):
        writes.append(path)
        return Usage(1, 1, 0) if len(writes) > 5 else real(path)

    monkeypatch.setattr(shutil, "disk_usage", filling)
    with pytest.raises(InputError, match=r"q\.h5: no space left on device \(0\.0 MiB free"):
        features.extract_traverse(rig["query"], h5, progress=False, workers=2)
    with h5py.File(h5, "r") as f:
        assert len(features.list_images(f)) == 5
    monkeypatch.setattr(shutil, "disk_usage", real)
    features.extract_traverse(rig["query"], h5, progress=False)
    with h5py.File(h5, "r") as f:
        assert len(features.list_images(f)) == 19


@pytest.mark.parametrize("command", ["select", "evaluate", "run", "map", "synth"])
def test_an_out_that_is_an_existing_file_is_refused(command, tmp_path, capsys):
    from pathlib import Path

    data = Path(__file__).parent / "data"
    f = tmp_path / "taken"
    f.write_text("x")
    args = {
        "select": ["select", "--results", data / "training_results.csv", "--frames",
                   data / "training_frames.csv", "--out", f],
        "evaluate": ["evaluate", "--results", data / "query_results.csv", "--frames",
                     data / "query_frames.csv", "--selection", tmp_path, "--out", f],
        "run": ["run", "tiny", "--out", f],
        "map": ["map", "--mapping", tmp_path, "--out", f],
        "synth": ["synth", "--out", f],
    }[command]
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: --out {f}: is an existing file, not a folder"


def test_a_file_name_over_255_characters_is_an_error_naming_it(tmp_path, capsys):
    from pathlib import Path

    data = Path(__file__).parent / "data"
    out = tmp_path / ("x" * 300)
    with pytest.raises(SystemExit) as exc:
        main(["select", "--results", str(data / "training_results.csv"), "--frames",
              str(data / "training_frames.csv"), "--out", str(out), "--slice-m", "300"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and err.endswith(": file name too long"), err
    assert "x" * 300 in err


def test_a_results_table_written_where_the_disk_refuses_is_an_error(tmp_path, monkeypatch):
    from placecam.utils.fileio import write_table

    def refuse(*a, **k):
        raise OSError(28, os.strerror(28))

    monkeypatch.setattr(pd.DataFrame, "to_parquet", refuse)
    target = tmp_path / "t.parquet"
    with pytest.raises(InputError, match=r"t\.parquet: no space left on device$"):
        write_table(pd.DataFrame({"a": [1]}), target)
    assert not target.exists() and list(tmp_path.iterdir()) == []


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB file system (tmpfs; needs root, as CI has), unmounted afterwards."""
    import subprocess

    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_real_full_disk_with_two_workers_is_an_error_not_a_crash(rig, small_disk, capsys):
    h5 = small_disk / "q.h5"
    for _ in range(2):  # the first run fills the disk; the second finds it full
        with pytest.raises(SystemExit) as exc:
            main(["features", "--traverse", str(rig["query"]), "--out", str(h5),
                  "--workers", "2"])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith(f"error: {h5}: no space left on device"), err
    with h5py.File(h5, "r") as f:  # readable, and what it holds is complete
        for name, why in features.list_images(f).items():
            if why is None:
                assert len(features.read_features(f, name)["keypoints"]) > 0

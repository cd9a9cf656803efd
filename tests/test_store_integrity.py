"""The statistics store's integrity: multi-camera rows, damaged partitions, the manifest,
concurrent updates and the logs of a later traverse."""

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

import placecam.selection.store as st
from placecam.api import select
from placecam.errors import InputError
from placecam.selection.places import PlaceConfig
from placecam.selection.store import content_key, select_from_store, update_store
from placecam.selection.table import SelectionConfig

DATA = Path(__file__).parent / "data"
CONF = SelectionConfig(places=PlaceConfig(slice_m=300.0))


def training():
    return pd.read_csv(DATA / "training_results.csv"), pd.read_csv(DATA / "training_frames.csv")


def later_traverse(tmp_path: Path, name: str = "tue", shift: int = 100_000):
    """The training traverse driven again later: timestamps shifted, errors scaled."""
    res, fr = training()
    res["timestamp"] += shift
    res["t_err_m"] *= 1.1
    res["traverse"] = name
    fr["timestamp"] += shift
    paths = tmp_path / f"{name}_results.csv", tmp_path / f"{name}_frames.csv"
    res.to_csv(paths[0], index=False)
    fr.to_csv(paths[1], index=False)
    return paths


def with_gpnp_variants(tmp_path: Path) -> Path:
    """The training results with gpnp_alone, gpnp_weighted, a subset and a labelled variant
    rows, far better than any camera (so an arm made of them would win every place)."""
    res, _ = training()
    gp = res[res["camera"] == "gpnp"]
    extra = [gp.assign(camera=c, t_err_m=gp["t_err_m"] * 0.01)
             for c in ("gpnp_alone", "gpnp_weighted", "gpnp-FL-SL", "gpnp_alone.kp1024")]
    path = tmp_path / "variants.csv"
    pd.concat([res, *extra], ignore_index=True).to_csv(path, index=False)
    return path


def build_store(tmp_path: Path) -> Path:
    store = tmp_path / "s"
    update_store(store, DATA / "training_results.csv", DATA / "training_frames.csv",
                 logs=DATA / "logs.csv", selection_conf=CONF)
    return store


def test_gpnp_variants_are_not_arms_and_the_store_selects_as_select_does(tmp_path):
    variants = with_gpnp_variants(tmp_path)
    want = select(out=tmp_path / "a", results=variants, frames=DATA / "training_frames.csv",
                  logs=DATA / "logs.csv", conf=CONF).selection
    rep = update_store(tmp_path / "s", variants, DATA / "training_frames.csv",
                       logs=DATA / "logs.csv", selection_conf=CONF)
    got = select_from_store(tmp_path / "s", tmp_path / "b", CONF)
    man = json.loads((tmp_path / "s" / "route=route" / "store.json").read_text())
    assert man["arms"] == ["FL", "FR", "SL", "SR"]
    assert list(got.chosen) == list(want.chosen)
    pd.testing.assert_frame_equal(got.table, want.table, check_exact=True)
    assert got.static_by_slice == want.static_by_slice
    assert got.global_static == want.global_static
    res, fr = training()
    assert rep.content == content_key(res, fr)  # the variants' rows are not in the key


def test_a_missing_partition_is_an_error_naming_the_traverse(tmp_path):
    store = build_store(tmp_path)
    (store / "route=route" / "traverse=training" / "part-0.parquet").unlink()
    with pytest.raises(InputError) as e:
        select_from_store(store, tmp_path / "o", CONF)
    assert str(e.value) == (f"{store / 'route=route'}: damaged partition of traverse 'training' "
                            "(traverse=training/part-0.parquet is missing): fold it again with "
                            "placecam update")


def test_a_truncated_partition_is_an_error_with_the_reason_and_exit_code_2(tmp_path):
    store = build_store(tmp_path)
    part = store / "route=route" / "traverse=training" / "part-0.parquet"
    part.write_bytes(part.read_bytes()[:200])
    with pytest.raises(InputError) as e:
        select_from_store(store, tmp_path / "o", CONF)
    msg = str(e.value)
    prefix = f"{store / 'route=route'}: damaged partition of traverse 'training' ("
    assert msg.startswith(prefix) and msg.endswith("): fold it again with placecam update")
    assert len(msg) > len(prefix) + len("): fold it again with placecam update")
    r = subprocess.run([sys.executable, "-m", "placecam.cli", "select", "--store", str(store),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {msg}"


def test_update_folds_again_a_traverse_whose_partition_is_gone(tmp_path):
    store = build_store(tmp_path)
    want = select_from_store(store, None, CONF)
    part = store / "route=route" / "traverse=training"
    for f in part.iterdir():
        f.unlink()
    part.rmdir()
    rep = update_store(store, DATA / "training_results.csv", DATA / "training_frames.csv",
                       logs=DATA / "logs.csv", selection_conf=CONF)
    assert rep.status == "added" and (part / "part-0.parquet").is_file()
    got = select_from_store(store, None, CONF)
    assert list(got.chosen) == list(want.chosen)


def edit_manifest(store: Path, edit) -> Path:
    path = store / "route=route" / "store.json"
    man = json.loads(path.read_text())
    edit(man)
    path.write_text(json.dumps(man))
    return path


def test_update_and_select_refuse_a_manifest_without_a_required_key(tmp_path):
    store = build_store(tmp_path)
    path = edit_manifest(store, lambda m: m.pop("arms"))
    for call in (lambda: update_store(store, *later_traverse(tmp_path)),
                 lambda: select_from_store(store, None, CONF)):
        with pytest.raises(InputError) as e:
            call()
        assert str(e.value) == f"{path}: the store manifest has no 'arms'"


def test_update_refuses_a_manifest_of_another_format_or_with_a_wrong_type(tmp_path):
    store = build_store(tmp_path)
    path = edit_manifest(store, lambda m: m.update(format="placecam.store/0"))
    with pytest.raises(InputError) as e:
        update_store(store, *later_traverse(tmp_path))
    assert str(e.value) == f"{path}: not a placecam.store/1 manifest (format 'placecam.store/0')"
    path = edit_manifest(store, lambda m: m.update(format="placecam.store/1", traverses=[]))
    with pytest.raises(InputError) as e:
        update_store(store, *later_traverse(tmp_path))
    assert str(e.value) == f"{path}: the store manifest's 'traverses' must be of type dict, got list"


def test_select_refuses_a_manifest_whose_traverse_entry_has_a_wrong_type(tmp_path):
    store = build_store(tmp_path)
    path = edit_manifest(store, lambda m: m["traverses"]["training"].update(last_us="late"))
    with pytest.raises(InputError) as e:
        select_from_store(store, None, CONF)
    assert str(e.value) == (f"{path}: the store manifest's traverse 'training' needs 'last_us' "
                            "(of type int), got str")


def test_concurrent_updates_keep_both_traverses(tmp_path, monkeypatch):
    fold = st._fold

    def slow_fold(*a, **k):
        time.sleep(0.5)  # both updates read the manifest before either writes, without a lock
        return fold(*a, **k)

    monkeypatch.setattr(st, "_fold", slow_fold)
    store, errors = tmp_path / "s", []
    inputs = [(DATA / "training_results.csv", DATA / "training_frames.csv"),
              later_traverse(tmp_path)]

    def run(paths):
        try:
            update_store(store, *paths)
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(p,)) for p in inputs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    man = json.loads((store / "route=route" / "store.json").read_text())
    assert sorted(man["traverses"]) == ["training", "tue"]
    assert (store / "route=route" / ".lock").is_file()
    assert all((store / "route=route" / f"traverse={t}" / "part-0.parquet").is_file()
               for t in ("training", "tue"))


def test_a_later_traverse_with_other_logs_is_an_error(tmp_path):
    store = build_store(tmp_path)
    logs = pd.read_csv(DATA / "logs.csv")
    logs.loc[0, "s_end_m"] = logs.loc[1, "s_start_m"] = 200.0
    other = tmp_path / "other_logs.csv"
    logs.to_csv(other, index=False)
    with pytest.raises(InputError) as e:
        update_store(store, *later_traverse(tmp_path), logs=other, selection_conf=CONF)
    assert str(e.value) == (
        f"{other}: these logs cut other slices than the store's (they are fixed by the route's "
        f"first traverse, {store / 'route=route' / 'store.json'}): leave --logs out, or fold "
        "into another --route")
    man = json.loads((store / "route=route" / "store.json").read_text())
    assert sorted(man["traverses"]) == ["training"]


def test_a_later_traverse_with_unreadable_logs_is_an_error(tmp_path):
    store = build_store(tmp_path)
    missing = tmp_path / "nope.csv"
    with pytest.raises(InputError) as e:
        update_store(store, *later_traverse(tmp_path), logs=missing, selection_conf=CONF)
    assert str(e.value) == f"{missing}: file not found"


def test_a_later_traverse_with_the_stores_logs_is_folded(tmp_path):
    store = build_store(tmp_path)
    rep = update_store(store, *later_traverse(tmp_path), logs=DATA / "logs.csv",
                       selection_conf=CONF)
    assert rep.status == "added"

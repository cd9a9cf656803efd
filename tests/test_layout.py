"""The package's shape: short functions, the import direction of docs/architecture.md, one
configuration merge, and a CLI that calls the API."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from placecam.errors import InputError
from placecam.utils.conf import merge_conf

SRC = Path(__file__).resolve().parents[1] / "src" / "placecam"
MAX_FUNCTION_LINES = 80


def _modules():
    return sorted(SRC.rglob("*.py"))


def _imports(path: Path) -> list[str]:
    """Absolute names of the placecam modules a file imports (relative imports resolved)."""
    rel = path.relative_to(SRC.parent).with_suffix("").parts
    package = list(rel[:-1]) if rel[-1] != "__init__" else list(rel[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[: len(package) - node.level + 1]
            mod = ".".join(base + ([node.module] if node.module else []))
            out += [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("placecam"):
            out.append(node.module)
    return out


def test_no_function_is_longer_than_80_lines():
    long = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(SRC)}:{node.name} ({n})")
    assert long == []


def test_the_synthetic_world_depends_on_nothing_downstream():
    allowed = ("placecam.synth", "placecam.data", "placecam.utils", "placecam.errors")
    bad = {f"{p.relative_to(SRC)} -> {m}" for p in (SRC / "synth").glob("*.py")
           for m in _imports(p) if not m.startswith(allowed)}
    assert bad == set()


@pytest.mark.parametrize("package", ["utils", "data"])
def test_helpers_and_contracts_import_no_stage(package):
    stages = ("placecam.features", "placecam.mapping", "placecam.localize", "placecam.selection",
              "placecam.evaluate", "placecam.report", "placecam.experiment", "placecam.api",
              "placecam.synth")
    bad = {f"{p.relative_to(SRC)} -> {m}" for p in (SRC / package).glob("*.py")
           for m in _imports(p) if m.startswith(stages)}
    # the fingerprint reads the features HDF5 layout through its one reader
    assert bad <= {"utils/fingerprint.py -> placecam.features"}


def test_every_command_calls_the_api_not_a_stage():
    import re

    stage = re.compile(r"(?<!api\.)\b(extract_traverse|build_maps|localize_traverse|"
                       r"learn_selection|run_experiment|build_experiment_report|generate|"
                       r"evaluate)\(")
    for path in (SRC / "commands").glob("*.py"):
        text = path.read_text()
        calls = [m.group(0) for m in stage.finditer(text)]
        assert calls == [], f"{path.name} calls a stage directly: {calls}"


def test_the_configuration_merge_is_strict_and_recursive():
    default = {"a": 1, "sub": {"b": 2, "c": 3}}
    assert merge_conf(default, {"sub": {"c": 4}}) == {"a": 1, "sub": {"b": 2, "c": 4}}
    assert default["sub"]["c"] == 3  # the defaults are never changed
    with pytest.raises(InputError, match=r"^localize.sub: unknown option 'cc'; valid: b, c$"):
        merge_conf(default, {"sub": {"cc": 4}}, "localize")
    with pytest.raises(InputError, match=r"^conf: unknown option 'aa'; valid: a, sub$"):
        merge_conf(default, {"aa": 1})


@pytest.mark.parametrize("module,call", [
    ("placecam.localization.matching", "match_descriptors"),
    ("placecam.localization.pairs", "pairs_from_poses"),
])
def test_a_typo_in_a_sub_step_option_is_an_error(module, call):
    import importlib

    import numpy as np

    fn = getattr(importlib.import_module(module), call)
    x = np.eye(4, dtype=np.float32)
    with pytest.raises(InputError, match="unknown option 'ratoi'"):
        fn(x, x, {"ratoi": 0.8})


def test_a_typo_in_a_pnp_option_is_an_error():
    import numpy as np

    from placecam.data.dataset import Camera
    from placecam.localization.pnp import estimate_pose

    cam = Camera("FL", "PINHOLE", 640, 480, np.array([500.0, 500, 320, 240]))
    with pytest.raises(InputError, match=r"^pnp: unknown option 'max_eror_px'"):
        estimate_pose(np.zeros((10, 2)), np.zeros((10, 3)), cam, {"max_eror_px": 3})

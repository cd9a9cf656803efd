"""A run killed with SIGKILL leaves no worker behind and resumes to the same values.

`placecam run` on the tiny route is killed (SIGKILL, main process only) while its pool
workers extract features, and again while they localize; 5 s later no process of the run
is left (the workers die with their parent, so none holds the features file), and the third
run finishes with the stored summary of an uninterrupted run (placecam.utils.fingerprint).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from placecam.utils.fingerprint import output_summary, summary_mismatches

SUMMARY = Path(__file__).parent / "data" / "summary_tiny_e2e.json"
CONFIG = """name = "placecam tiny"
workers = 2
ablation = false

[data]
source = "synth"
scenario = "tiny"
traverses = ["mapping", "training", "query"]
length_m = 70.0
size = [320, 240]

[selection.places]
slice_m = 50.0
"""


def _processes_of(exp: Path) -> list[str]:
    """Command lines of the live processes started for the experiment folder ``exp``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = next(ln for ln in (d / "status").read_text().splitlines()
                         if ln.startswith("State:"))
        except (OSError, StopIteration):
            continue
        if str(exp) in cmd and "zombie" not in state:
            out.append(f"{d.name}: {cmd}")
    return out


def _run_until(args: list[str], marker: str, timeout: float = 900.0) -> subprocess.Popen:
    """Start ``placecam`` and return once ``marker`` appears in its output (then wait 1.5 s)."""
    proc = subprocess.Popen([sys.executable, "-m", "placecam.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    t0 = time.monotonic()
    for line in proc.stdout:
        if marker in line:
            time.sleep(1.5)  # the pool is busy by now
            return proc
        if time.monotonic() - t0 > timeout:
            break
    proc.kill()
    raise AssertionError(f"never saw {marker!r}")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc (Linux)")
def test_sigkill_during_features_and_localize_leaves_no_worker_and_resumes(tmp_path):
    conf = tmp_path / "tiny.toml"
    conf.write_text(CONFIG)
    exp = tmp_path / "exp"
    args = ["run", str(conf), "--out", str(exp)]
    for marker in ("[features_query] running", "[localize_query] running"):
        proc = _run_until(args, marker)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        time.sleep(5)
        assert _processes_of(exp) == []
    done = subprocess.run([sys.executable, "-m", "placecam.cli", *args], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "[features_mapping] up to date" in done.stdout
    assert summary_mismatches(output_summary(exp), json.loads(SUMMARY.read_text())) == {}

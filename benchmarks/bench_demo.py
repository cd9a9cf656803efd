"""Wall time and peak memory of `placecam demo` from an empty folder (target: <= 5 minutes).

    python benchmarks/bench_demo.py [--out /tmp/placecam_demo]

Runs the demo under /usr/bin/time -v (when available) and records the stage times.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from common import write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="/tmp/placecam_demo")
    a = ap.parse_args()
    out = Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "placecam.cli", "demo", "--out", str(out)]
    timer = ["/usr/bin/time", "-v"] if Path("/usr/bin/time").exists() else []
    t0 = time.perf_counter()
    p = subprocess.run(timer + cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        print(p.stdout[-3000:], p.stderr[-3000:])
        raise SystemExit(p.returncode)
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    rss = f"{int(m.group(1)) / 1024:.0f} MiB" if m else "n/a"
    stages = json.loads((out / "run.json").read_text())["stages"]
    rows = [("demo end to end (synthesis to report)", f"{wall:.0f} s", "300 s", "yes" if wall <= 300 else "no"),
            ("peak resident memory (largest process)", rss, "-", "-")]
    rows += [(f"stage {k}", f"{v['seconds']:.1f} s", "-", "-") for k, v in stages.items()]
    write_result("demo", "Demo (`placecam demo`)", rows)


if __name__ == "__main__":
    main()

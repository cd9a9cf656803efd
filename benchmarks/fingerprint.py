"""An experiment folder's fingerprint: bit-exact digests (``--digests``, for two runs on one
machine, e.g. before and after a refactoring) or the summary that holds across machines (the
default; the tests store these), and a comparison with a stored one.

    python benchmarks/fingerprint.py EXP [--digests] [--out FILE] [--compare FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from placecam.utils.fingerprint import output_fingerprint, output_summary, summary_mismatches


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("exp", type=Path)
    ap.add_argument("--digests", action="store_true", help="bit-exact digests (one machine)")
    ap.add_argument("--out", type=Path, help="write it here (JSON)")
    ap.add_argument("--compare", type=Path, help="a stored one to compare with")
    a = ap.parse_args()
    got = output_fingerprint(a.exp) if a.digests else output_summary(a.exp)
    if a.out:
        a.out.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    if not a.compare:
        if not a.out:
            print(json.dumps(got, indent=1, sort_keys=True))
        return 0
    want = json.loads(a.compare.read_text())
    diff = ({k: (got.get(k), want.get(k)) for k in set(got) | set(want) if got.get(k) != want.get(k)}
            if a.digests else summary_mismatches(got, want))
    for k, (g, w) in sorted(diff.items()):
        print(f"{k}: {g} (stored {w})")
    print(f"{len(diff)} of {len(set(got) | set(want))} differ")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())

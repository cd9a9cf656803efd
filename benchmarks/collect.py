"""Gather the figures of every benchmark (benchmarks/results/*.md) into BENCHMARKS.md.

    python benchmarks/collect.py
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = ["demo", "selection", "render", "render_passes", "calibration", "localize", "paper"]


def main() -> None:
    res = ROOT / "benchmarks" / "results"
    files = sorted(res.glob("*.md"), key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER else 99, p.stem))
    files = [f for f in files if not f.stem.endswith("_quick")]
    parts = ["# Benchmarks", "",
             "Speed, memory and accuracy figures of placecam, each with the command that produced it "
             "and the machine it ran on. Every section is written by its script under `benchmarks/`; "
             "`python benchmarks/collect.py` gathers them here.", ""]
    for f in files:
        parts.append(f.read_text().strip())
        parts.append("")
    (ROOT / "BENCHMARKS.md").write_text("\n".join(parts))
    print(f"wrote BENCHMARKS.md from {len(files)} result files")


if __name__ == "__main__":
    main()

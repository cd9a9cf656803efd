"""Rendering throughput of the synthetic world (images/s), written to results/render.md.

    python benchmarks/bench_render.py [--size 640x480] [--frames 100] [--scenario demo]

Measures, on the query traverse of the same route:
1. the renderer alone: one OpenGL context (llvmpipe with a thread per core), scene + sensor
   pass + read-back with the frame's traffic, four cameras per frame, no JPEG;
2. rendering and writing (render, JPEG encode, atomic write) in steady state, with one
   renderer in this process and with one renderer process per core, after their set-up;
3. ``placecam.synth.generate`` end to end for the same frames (world, set-up, kapture files).
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def render_setup(world, plans, w, h):
    """What a renderer of the benchmark's route at w x h needs (seed 0, true rig)."""
    from placecam.synth.render_frames import RenderSetup
    from placecam.synth.rig import make_rig
    from placecam.synth.writer import EPOCH

    return RenderSetup(world, make_rig(0, w, h), plans, EPOCH, 0, w, h)


def time_query_frames(fr, plans) -> tuple[int, float]:
    """(images, seconds) of FrameRenderer ``fr`` rendering every query frame, no JPEG."""
    n = 0
    t0 = time.perf_counter()
    for i in range(len(plans["query"].s)):
        for _ in fr.frame_images("query", i):
            n += 1
    return n, time.perf_counter() - t0


def _renderer_only(world, plans, w, h):
    """(images, images/s, GL renderer) of one in-process renderer, no JPEG, no writing."""
    from placecam.synth.render_frames import FrameRenderer

    fr = FrameRenderer(render_setup(world, plans, w, h))
    name = fr.renderer.ctx.info.get("GL_RENDERER", "?")
    next(fr.frame_images("query", 0))  # loads the mesh outside the timing
    n, dt = time_query_frames(fr, plans)
    fr.release()
    return n, n / dt, name


def _steady(world, plans, w, h, workers, tmp):
    """(set-up s, images, images/s) of FramePool after its workers are up."""
    from placecam.synth.render_frames import FRAMES_PER_TASK, FramePool

    setup = render_setup(world, plans, w, h)
    frames = list(range(len(plans["query"].s)))
    # a block per worker (blocks go to whichever worker is free): all renderers started and
    # their mesh loaded before the timing
    warm = frames[: FRAMES_PER_TASK * workers]
    root = Path(tmp) / f"w{workers}"
    t0 = time.perf_counter()
    pool = FramePool(setup, workers)
    pool.render("query", warm, root)
    setup_s = time.perf_counter() - t0
    rest = frames[len(warm) :]
    t0 = time.perf_counter()
    pool.render("query", rest, root)
    dt = time.perf_counter() - t0
    pool.close()
    return setup_s, 4 * len(rest), 4 * len(rest) / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="640x480,480x360", help="comma-separated WxH")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--scenario", default="demo")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "render.md"))
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in sz.split("x")) for sz in args.size.split(",")]

    from placecam.synth import build, generate
    from placecam.synth.render_frames import default_workers

    length = float(args.frames) + 1.0
    _, world, plans = build(args.scenario, 0, length)
    cores = default_workers()
    rows, notes, renderer_name = [], [], "?"
    for w, h in sizes:
        n, ips, renderer_name = _renderer_only(world, plans, w, h)
        rows.append(f"| renderer alone, 1 context ({os.cpu_count()} llvmpipe threads) | {n} | "
                    f"{w}x{h} | {ips:.1f} |")
        with tempfile.TemporaryDirectory() as tmp:
            for k in sorted({1, cores}):
                setup_s, n_img, ips = _steady(world, plans, w, h, k, tmp)
                label = "1 renderer in-process" if k == 1 else f"{k} renderer processes"
                rows.append(f"| render + JPEG + write, steady state, {label} | {n_img} | "
                            f"{w}x{h} | **{ips:.1f}** |")
                notes.append(f"{w}x{h}, {label}: set-up {setup_s:.1f} s")
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            generate(tmp, args.scenario, 0, length, (w, h), ["query"], progress=False)
            e2e_s = time.perf_counter() - t0
            n_img = sum(1 for _ in Path(tmp).rglob("*.jpg"))
        rows.append(f"| generate() end to end (world, set-up, JPEG, kapture) | {n_img} | "
                    f"{w}x{h} | {n_img / e2e_s:.1f} |")

    cmd = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *sys.argv[1:]])
    lines = [
        "## Rendering throughput (placecam.synth)",
        "",
        f"Command: `{cmd}`",
        "",
        f"Machine: {os.cpu_count()} CPU cores ({_cpu()}), OpenGL renderer `{renderer_name}`, "
        f"Python {platform.python_version()}",
        "",
        "| measure | images | size | images/s |",
        "|---|---|---|---|",
        *rows,
        "",
        "Set-up (worker start, textures, mesh upload) before the steady state: "
        + "; ".join(notes)
        + f". generate() uses {cores} renderer process(es) here (one per core). "
        "Target: >= 50 images/s at 640x480 on 2 cores.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()

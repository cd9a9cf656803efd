"""Rendering throughput of the synthetic world (images/s), written to results/render.md.

    python benchmarks/bench_render.py [--size 640x480] [--frames 100] [--scenario demo]

Measures (1) the renderer alone (scene + sensor pass + read-back) over the four cameras of
consecutive frames, and (2) end to end through ``placecam.synth.generate`` (render, JPEG
encode, write) on one traverse, both on the same route.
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="640x480,480x360", help="comma-separated WxH")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--scenario", default="demo")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "render.md"))
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in sz.split("x")) for sz in args.size.split(",")]

    from placecam.synth import build, generate
    from placecam.synth.conditions import CONDITIONS
    from placecam.synth.render import Renderer
    from placecam.synth.rig import CAMERA_NAMES, make_rig
    from placecam.synth.scene import CHUNK_M, MARGIN_BEFORE
    from placecam.synth.textures import make_textures

    length = float(args.frames) + 1.0
    sc, world, plans = build(args.scenario, 0, length)
    rows, setup_s, renderer_name = [], 0.0, "?"
    for w, h in sizes:
        rig = make_rig(0, w, h)
        t0 = time.perf_counter()
        r = Renderer(w, h, make_textures(0))
        opaque, alpha = world.mesh()
        r.set_scene(opaque, alpha, CHUNK_M, -MARGIN_BEFORE)
        setup_s = time.perf_counter() - t0
        renderer_name = r.ctx.info.get("GL_RENDERER", "?")
        plan, cond = plans["query"], CONDITIONS["query"]
        n = 0
        t0 = time.perf_counter()
        for i in range(len(plan.s)):
            for c in CAMERA_NAMES:
                P = rig.true_cam_from_rig[c] * plan.rig_from_world[i]
                r.render(
                    P.R,
                    P.tvec,
                    rig.cameras[c].params,
                    float(plan.s[i]),
                    cond,
                    -P.R @ (plan.velocity[i] * cond["exposure_s"]),
                    n,
                )
                n += 1
        render_ips = n / (time.perf_counter() - t0)
        r.release()
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            generate(tmp, args.scenario, 0, length, (w, h), ["query"], progress=False)
            e2e_s = time.perf_counter() - t0
            n_img = sum(1 for _ in Path(tmp).rglob("*.jpg"))
        rows.append(
            f"| renderer only (scene + sensor pass + read-back) | {n} | {w}x{h} | "
            f"{render_ips:.1f} |"
        )
        rows.append(
            f"| generate() end to end (incl. world, JPEG, kapture) | {n_img} | {w}x{h} | "
            f"{n_img / e2e_s:.1f} |"
        )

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
        f"Renderer set-up (textures, mesh, context): {setup_s:.1f} s. Target: >= 50 images/s "
        "at 640x480 on 2 cores.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()

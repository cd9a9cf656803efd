"""Where a rendered image's time goes: milliseconds per image in each pass of the renderer,
written to results/render_passes.md.

    python benchmarks/bench_render_passes.py [--size 640x480] [--frames 30] [--scenario demo]

One renderer in this process with one llvmpipe thread (what each renderer process gets on a
2-core machine), the query traverse of the demo route, four cameras per frame. Each draw call
is timed on its own, with the GPU queue drained (``ctx.finish()``) before and after it, so
the passes add up to a little more than the image time measured without the timing (printed
as well); the fragments a pass writes are counted with an occlusion query.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path


class _Timed:
    """Stands in for a vertex array: times and counts every draw call under one label."""

    def __init__(self, vao, label: str, ctx, totals: dict, samples: dict, query):
        self.vao, self.label, self.ctx = vao, label, ctx
        self.totals, self.samples, self.query = totals, samples, query

    def render(self, mode, vertices=-1, first=0):
        self.ctx.finish()
        t0 = time.perf_counter()
        with self.query:
            self.vao.render(mode, vertices=vertices, first=first)
        self.ctx.finish()
        self.totals[self.label] = self.totals.get(self.label, 0.0) + time.perf_counter() - t0
        self.samples[self.label] = self.samples.get(self.label, 0) + self.query.samples

    def release(self):
        self.vao.release()


def _kind_label(kind) -> str:
    parts = ["alpha-tested" if kind.alpha else "opaque"]
    parts.append("stained" if kind.stained else "unstained")
    if kind.foliage:
        parts.append("foliage")
    return "scene: " + ", ".join(parts)


def main() -> None:
    os.environ["LP_NUM_THREADS"] = "1"  # as in each renderer process on 2 cores
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--scenario", default="demo")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "render_passes.md"))
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))

    from bench_render import render_setup, time_query_frames
    from placecam.synth import build
    from placecam.synth.render_frames import FrameRenderer

    _, world, plans = build(args.scenario, 0, float(args.frames) + 1.0)
    fr = FrameRenderer(render_setup(world, plans, w, h))
    r = fr.renderer
    next(fr.frame_images("query", 0))  # mesh loaded, programs compiled

    def image_ms() -> float:
        n, dt = time_query_frames(fr, plans)
        return 1000 * dt / n

    plain_ms = image_ms()
    totals: dict[str, float] = {}
    samples: dict[str, int] = {}
    q = r.ctx.query(samples=True)
    for b in r.scene:
        b.vao = _Timed(b.vao, _kind_label(b.kind), r.ctx, totals, samples, q)
    r.dyn_vao = _Timed(r.dyn_vao, "scene: moving vehicles", r.ctx, totals, samples, q)
    r.sky_vao = _Timed(r.sky_vao, "sky (where nothing was drawn)", r.ctx, totals, samples, q)
    r.post_vao = _Timed(
        r.post_vao, "sensor pass (blur, exposure, noise)", r.ctx, totals, samples, q
    )
    read = r.out.read

    def timed_read(*a, **kw):
        t0 = time.perf_counter()
        out = read(*a, **kw)
        totals["read-back"] = totals.get("read-back", 0.0) + time.perf_counter() - t0
        return out

    r.out.read = timed_read
    n = 4 * len(plans["query"].s)
    timed_ms = image_ms()
    fr.release()

    px = w * h
    rows = [
        "| pass | ms per image | fragments written per image (x pixels) |",
        "|---|---|---|",
    ]
    for label, t in totals.items():
        frag = f"{samples[label] / n / px:.2f}" if label in samples else ""
        rows.append(f"| {label} | {1000 * t / n:.2f} | {frag} |")
    rest = timed_ms - 1000 * sum(totals.values()) / n
    rows.append(f"| the rest (Python, uniforms, traffic, clear) | {rest:.2f} | |")
    rows.append(f"| **image, with the timing above** | **{timed_ms:.1f}** | |")
    rows.append(f"| image, without the timing | {plain_ms:.1f} | |")
    cmd = "python benchmarks/" + Path(sys.argv[0]).name
    if sys.argv[1:]:
        cmd += " " + shlex.join(sys.argv[1:])
    text = (
        "## Where a rendered image's time goes (placecam.synth)\n\n"
        f"Command: `{cmd}`\n\n"
        f"{args.size}, one llvmpipe thread, query traverse of the {args.scenario} route, "
        f"{n} images.\n\n" + "\n".join(rows) + "\n"
    )
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()

"""Contact sheet: each camera at a few places of each log, one PNG to look at."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..data.kapture_io import read_traverse
from .rig import CAMERA_NAMES


def contact_sheet(
    out_dir: str | Path,
    png: str | Path,
    traverse: str = "query",
    places_per_log: int = 2,
    thumb=(200, 150),
) -> Path:
    """Write a grid PNG: rows = (log, place), columns = FL FR SL SR."""
    from PIL import Image, ImageDraw, ImageFont

    from .writer import planned_route_s

    out_dir = Path(out_dir)
    scene = json.loads((out_dir / "scene.json").read_text())
    trav = read_traverse(out_dir / traverse)
    s = planned_route_s(out_dir, scene, traverse, len(trav.frames))
    tw, th = thumb
    label_w = 110
    rows = []
    for lg in scene["logs"]:
        for k in range(places_per_log):
            target = lg["s_start_m"] + (k + 1) / (places_per_log + 1) * (
                lg["s_end_m"] - lg["s_start_m"]
            )
            i = int(np.argmin(np.abs(s - target)))
            rows.append((lg, i, float(s[i])))
    sheet = Image.new("RGB", (label_w + 4 * tw, 20 + len(rows) * th), (255, 255, 255))
    d = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=13)
    for c, cam in enumerate(CAMERA_NAMES):
        d.text((label_w + c * tw + tw // 2 - 8, 3), cam, fill=(0, 0, 0), font=font)
    for r, (lg, i, sv) in enumerate(rows):
        y = 20 + r * th
        d.text(
            (4, y + th // 2 - 20),
            f"{lg['log']}\n{lg['env']}\ns = {sv:.0f} m",
            fill=(0, 0, 0),
            font=font,
        )
        for c, cam in enumerate(CAMERA_NAMES):
            im = Image.open(trav.image_path(trav.frames[i], cam)).convert("RGB").resize(thumb)
            sheet.paste(im, (label_w + c * tw, y))
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    sheet.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(png, optimize=True)
    return png

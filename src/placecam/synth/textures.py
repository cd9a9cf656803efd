"""Procedural textures of the synthetic world, one RGBA layer of a texture array each.

Every layer is drawn with numpy and Pillow from a seeded ``numpy.random.Generator``, so the
same seed gives the same bytes. Layers are stored top row first (as an image reads); the
renderer flips them when it uploads, so text on a sign reads the right way round.

Rich surfaces (windows with varied blinds, brick, shop signs with text, foliage) give SIFT
many distinctive corners; poor ones (plain concrete, grass, sky, corrugated metal, identical
repetitive windows) give few or ambiguous ones.
"""

from __future__ import annotations

import functools

import numpy as np
from PIL import Image, ImageDraw, ImageFilter, ImageFont

TEX_SIZE = 1024

# name -> metres covered by one repeat of the layer (u, v); the scene uses it for UVs.
LAYERS: dict[str, tuple[float, float]] = {
    "asphalt": (8.0, 8.0),
    "grass": (12.0, 12.0),
    "gravel": (10.0, 10.0),
    "concrete": (16.0, 16.0),
    "brick": (10.0, 10.0),
    "facade_a": (30.0, 30.0),
    "facade_b": (30.0, 30.0),
    "facade_c": (30.0, 30.0),
    "facade_d": (30.0, 30.0),
    "shopfront": (40.0, 5.0),
    "facade_repetitive": (24.0, 24.0),
    "foliage": (6.0, 6.0),
    "bark": (2.0, 4.0),
    "hedge": (6.0, 3.0),
    "siding": (14.0, 7.0),
    "roof": (8.0, 8.0),
    "corrugated": (20.0, 10.0),
    "fence": (6.0, 2.0),
    "barrier": (12.0, 1.0),
    "truck": (10.0, 3.5),
    "paint": (4.0, 4.0),
    "sign": (6.0, 2.5),
    "distant": (120.0, 60.0),
    "marking": (1.0, 1.0),
    "paving": (4.0, 4.0),
    "campus": (36.0, 18.0),
    "noise": (1.0, 1.0),  # grey stains, sampled in world coordinates by the shader
    "hangar_front": (40.0, 6.0),
    "billboard": (36.0, 3.0),  # four 9 m boards side by side
    "sound_wall": (24.0, 6.0),
}
LAYER_INDEX = {name: i for i, name in enumerate(LAYERS)}
FACADE_LAYERS = ["facade_a", "facade_b", "facade_c", "facade_d"]

_WORDS = [
    "CAFE",
    "BAKERY",
    "PHARMACY",
    "BOOKS",
    "HARDWARE",
    "DINER",
    "BANK",
    "FLOWERS",
    "SHOES",
    "PIZZA",
    "TAILOR",
    "MARKET",
    "DENTIST",
    "OPTICIAN",
    "LAUNDRY",
    "GROCERY",
    "HOTEL",
    "BAR",
    "NOODLES",
    "TOYS",
    "MUSIC",
    "GYM",
    "TAXES",
    "CYCLES",
    "POST",
    "DELI",
    "SALON",
    "PAWN",
]
_AIRPORT_WORDS = [
    "CARGO",
    "GATE",
    "HANGAR",
    "FREIGHT",
    "CATERING",
    "FUEL",
    "RENTAL",
    "SECURITY",
    "CUSTOMS",
    "AVIATION",
    "LOGISTICS",
    "MAINT",
    "STAFF",
    "DELIVERIES",
]
_SIGN_WORDS = [
    "EXIT",
    "NORTH",
    "SOUTH",
    "AIRPORT",
    "DOWNTOWN",
    "CENTER",
    "MAIN ST",
    "UNIVERSITY",
    "I-94",
    "US-12",
    "ANN ARBOR",
    "DETROIT",
    "DEARBORN",
    "LANSING",
]


def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def _noise(rng: np.random.Generator, n: int, scales=(4, 16, 64, 256), amps=(1, 0.5, 0.25, 0.125)):
    """Multi-octave value noise in [-1, 1] approx, [n x n] float32."""
    out = np.zeros((n, n), np.float32)
    for s, a in zip(scales, amps, strict=True):
        g = rng.standard_normal((s, s)).astype(np.float32)
        img = Image.fromarray(g, mode="F").resize((n, n), Image.BICUBIC)
        out += a * np.asarray(img, np.float32)
    return out / sum(amps)


def _rgb(base, var: np.ndarray) -> np.ndarray:
    base = np.asarray(base, np.float32)
    return np.clip(base[None, None, :] * (1.0 + var[..., None]), 0, 255)


def _to_rgba(rgb: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    a = np.full(rgb.shape[:2], 255, np.uint8) if alpha is None else alpha.astype(np.uint8)
    return np.dstack([np.clip(rgb, 0, 255).astype(np.uint8), a])


def _asphalt(rng, n):
    v = 0.25 * _noise(rng, n, (8, 64, 256, 512), (0.4, 0.6, 1.0, 1.0))
    speck = (rng.random((n, n)) < 0.01) * rng.uniform(0.2, 0.6, (n, n))
    return _to_rgba(_rgb((88, 88, 92), v + speck))


def _grass(rng, n):
    """Meadow: low-contrast patches, clumps and a few dry spots (poor, but not blank)."""
    v = 0.14 * _noise(rng, n, (4, 16, 128), (1, 0.6, 0.4))
    clumps = 0.18 * _noise(rng, n, (256, 1024), (1, 0.7))
    dry = (_noise(rng, n, (32, 128), (1, 0.5)) > 0.9) * 0.35
    rgb = _rgb((92, 118, 60), v + clumps)
    rgb = rgb * (1 - dry[..., None]) + dry[..., None] * np.array([150, 130, 90], np.float32)
    return _to_rgba(rgb)


def _gravel(rng, n):
    v = 0.25 * _noise(rng, n, (16, 128, 512), (0.5, 1, 1))
    return _to_rgba(_rgb((132, 124, 108), v))


def _concrete(rng, n):
    v = 0.04 * _noise(rng, n, (4, 16, 64), (1, 0.5, 0.3))
    return _to_rgba(_rgb((178, 176, 170), v))


def _brick(rng, n, base=(150, 72, 52)):
    img = np.zeros((n, n, 3), np.float32)
    rows, cols = 40, 20
    bh, bw = n // rows, n // cols
    col = np.asarray(base, np.float32)
    for r in range(rows):
        off = (bw // 2) * (r % 2)
        for c in range(-1, cols + 1):
            x0 = c * bw + off
            shade = col * rng.uniform(0.75, 1.2)
            img[r * bh + 2 : (r + 1) * bh, max(x0 + 2, 0) : max(min(x0 + bw, n), 0)] = shade
    mortar = img.sum(-1) == 0
    img[mortar] = (190, 185, 175)
    img *= 1 + 0.08 * _noise(rng, n, (32, 256), (1, 1))[..., None]
    return _to_rgba(img)


def _windows(draw: ImageDraw.ImageDraw, rng, n, x0, y0, w, h, lit_p=0.2, vary=True):
    """One window with frame, glass gradient, blinds or curtains."""
    frame = tuple(int(v) for v in rng.integers(20, 90, 3)) if vary else (60, 60, 66)
    draw.rectangle([x0, y0, x0 + w, y0 + h], fill=frame)
    g = int(rng.integers(40, 110)) if vary else 70
    glass = (g, g + 10, g + 30)
    if vary and rng.random() < lit_p:
        glass = (230, 210, 150)
    draw.rectangle([x0 + 3, y0 + 3, x0 + w - 3, y0 + h - 3], fill=glass)
    if not vary:
        draw.line([x0 + w // 2, y0 + 3, x0 + w // 2, y0 + h - 3], fill=frame, width=2)
        return
    kind = rng.integers(0, 4)
    if kind == 0:  # blinds down to a random height
        yb = y0 + 3 + int(rng.uniform(0.1, 0.9) * (h - 6))
        draw.rectangle([x0 + 3, y0 + 3, x0 + w - 3, yb], fill=(200, 195, 180))
        for yy in range(y0 + 5, yb, 4):
            draw.line([x0 + 3, yy, x0 + w - 3, yy], fill=(160, 155, 140))
    elif kind == 1:  # curtains
        cc = tuple(int(v) for v in rng.integers(80, 230, 3))
        cw = int(rng.uniform(0.15, 0.45) * w)
        draw.rectangle([x0 + 3, y0 + 3, x0 + 3 + cw, y0 + h - 3], fill=cc)
        draw.rectangle([x0 + w - 3 - cw, y0 + 3, x0 + w - 3, y0 + h - 3], fill=cc)
    elif kind == 2:  # mullions
        draw.line([x0 + w // 2, y0 + 3, x0 + w // 2, y0 + h - 3], fill=frame, width=3)
        draw.line([x0 + 3, y0 + h // 3, x0 + w - 3, y0 + h // 3], fill=frame, width=3)
    # a reflection streak
    xs = x0 + int(rng.uniform(0.1, 0.7) * w)
    draw.line([xs, y0 + h - 4, xs + w // 4, y0 + 4], fill=(200, 210, 225), width=2)


def _facade(rng, n, base, floor_m=3.3, cover_m=30.0):
    px = n / cover_m
    wall = _rgb(base, 0.10 * _noise(rng, n, (8, 64, 256), (1, 0.7, 0.5)))
    img = Image.fromarray(wall.astype(np.uint8))
    d = ImageDraw.Draw(img)
    fh = floor_m * px
    nf = int(cover_m / floor_m)
    # irregular window columns (a few building "modules" inside one layer)
    x = 0.0
    cols = []
    while x < n - 10:
        ww = rng.uniform(0.9, 1.8) * px
        gap = rng.uniform(0.8, 2.2) * px
        cols.append((x + gap / 2, ww))
        x += ww + gap
    for f in range(nf):
        y_top = f * fh + rng.uniform(0.6, 0.9) * px
        wh = rng.uniform(1.2, 1.7) * px
        for cx, ww in cols:
            if rng.random() < 0.07:
                continue
            _windows(d, rng, n, int(cx), int(y_top), int(ww), int(wh))
        # floor band
        if rng.random() < 0.5:
            yb = int((f + 1) * fh - 0.15 * px)
            d.rectangle([0, yb, n, yb + int(0.15 * px)], fill=tuple(int(v * 0.8) for v in base))
    img = img.filter(ImageFilter.GaussianBlur(0.6))
    return _to_rgba(np.asarray(img, np.float32))


def _repetitive(rng, n):
    """Identical windows on a plain wall: many corners, all alike."""
    wall = _rgb((196, 190, 178), 0.02 * _noise(rng, n, (8, 32), (1, 1)))
    img = Image.fromarray(wall.astype(np.uint8))
    d = ImageDraw.Draw(img)
    px = n / 24.0
    step = int(2.0 * px)
    for y in range(int(0.8 * px), n - step // 2, int(3.0 * px)):
        for x in range(int(0.5 * px), n - step // 2, step):
            _windows(d, rng, n, x, y, int(1.0 * px), int(1.5 * px), vary=False)
    return _to_rgba(np.asarray(img, np.float32))


def _shopfront(rng, n):
    h = n // 8  # 40 m x 5 m mapped on n x n: anisotropic, drawn on a (n x h) strip then stretched
    strip = Image.new("RGB", (n, h), (90, 80, 70))
    d = ImageDraw.Draw(strip)
    px = n / 40.0
    x = 0
    while x < n:
        w = int(rng.uniform(4, 9) * px)
        col = tuple(int(v) for v in rng.integers(30, 230, 3))
        d.rectangle([x, 0, x + w, h], fill=col)
        # sign band with a word
        sc = tuple(int(v) for v in rng.integers(0, 255, 3))
        d.rectangle([x + 2, int(0.06 * h), x + w - 2, int(0.28 * h)], fill=sc)
        word = _WORDS[int(rng.integers(len(_WORDS)))]
        tc = (255, 255, 255) if sum(sc) < 380 else (10, 10, 10)
        d.text((x + 6, int(0.08 * h)), word, fill=tc, font=_font(max(int(0.16 * h), 8)))
        # shop window and door
        d.rectangle([x + 6, int(0.38 * h), x + int(0.65 * w), int(0.95 * h)], fill=(60, 70, 85))
        for _ in range(int(rng.integers(2, 6))):  # goods in the window
            gx = x + 8 + int(rng.uniform(0, 0.55 * w))
            gy = int(rng.uniform(0.55, 0.85) * h)
            d.rectangle(
                [gx, gy, gx + int(rng.uniform(4, 16)), gy + int(rng.uniform(4, 14))],
                fill=tuple(int(v) for v in rng.integers(0, 255, 3)),
            )
        d.rectangle([x + int(0.72 * w), int(0.4 * h), x + w - 6, h], fill=(50, 35, 25))
        x += w
    return _to_rgba(np.asarray(strip.resize((n, n), Image.BILINEAR), np.float32))


def _foliage(rng, n):
    v = _noise(rng, n, (8, 32, 128, 512), (0.6, 1, 1, 0.8))
    rgb = _rgb((64, 104, 44), 0.35 * v)
    blob = _noise(rng, n, (4, 12, 48), (1, 0.7, 0.4))
    yy, xx = np.mgrid[0:n, 0:n] / n - 0.5
    r = np.sqrt(xx**2 + yy**2)
    alpha = ((blob * 0.35 + 0.45 - r) > 0) & (v > -0.55)
    return _to_rgba(rgb, alpha * 255)


def _hedge(rng, n):
    v = _noise(rng, n, (16, 64, 256, 512), (0.6, 1, 1, 0.8))
    return _to_rgba(_rgb((58, 96, 40), 0.35 * v))


def _bark(rng, n):
    v = _noise(rng, n, (4, 64, 256), (0.5, 1, 0.6))
    stripes = 0.15 * np.sin(np.arange(n)[None, :] / n * 60 + 3 * v)
    return _to_rgba(_rgb((90, 70, 55), 0.3 * v + stripes))


def _siding(rng, n):
    px = n / 14.0
    y = np.arange(n)[:, None]
    planks = 0.08 * ((y % int(0.2 * px * 7 / 7 + 6)) < 2)
    base = tuple(int(v) for v in rng.integers(150, 235, 3))
    rgb = _rgb(base, -planks + 0.04 * _noise(rng, n, (16, 128), (1, 1)))
    img = Image.fromarray(np.repeat(rgb, 1, 0).astype(np.uint8)[:n, :n])
    d = ImageDraw.Draw(img)
    for _house in range(3):
        for _w in range(int(rng.integers(3, 7))):
            x = int(rng.uniform(0, n - 1.5 * px))
            yt = int(rng.choice([0.6, 0.62]) * n) if rng.random() < 0.5 else int(0.25 * n)
            _windows(d, rng, n, x, yt, int(1.1 * px), int(1.4 * px))
            d.rectangle([x - 8, yt, x - 2, yt + int(1.4 * px)], fill=(40, 50, 40))  # shutter
    door_x = int(rng.uniform(0.2, 0.7) * n)
    d.rectangle([door_x, int(0.62 * n), door_x + int(1.0 * px), n], fill=(110, 30, 30))
    return _to_rgba(np.asarray(img, np.float32))


def _roof(rng, n):
    y = np.arange(n)[:, None]
    rows = 0.15 * ((y % 24) < 3)
    return _to_rgba(_rgb((80, 70, 68), -rows + 0.1 * _noise(rng, n, (32, 256), (1, 1))))


def _hangar_front(rng, n):
    """40 m x 6 m of a shed's front: office windows, roll-up doors with numbers, company signs."""
    h = n // 6
    strip = Image.new("RGB", (n, h), (150, 156, 160))
    d = ImageDraw.Draw(strip)
    px = n / 40.0
    x = int(rng.uniform(0, 2) * px)
    while x < n:
        w = int(rng.uniform(5, 11) * px)
        kind = rng.random()
        if kind < 0.45:  # roll-up door with a bay number
            d.rectangle(
                [x, int(0.25 * h), x + w, h], fill=tuple(int(v) for v in rng.integers(60, 200, 3))
            )
            for yy in range(int(0.25 * h), h, 4):
                d.line([x, yy, x + w, yy], fill=(40, 40, 40))
            d.text(
                (x + 4, int(0.05 * h)),
                str(int(rng.integers(1, 99))),
                fill=(20, 20, 20),
                font=_font(max(int(0.16 * h), 8)),
            )
        else:  # office: a sign band and windows
            sc = tuple(int(v) for v in rng.integers(0, 255, 3))
            d.rectangle([x, int(0.04 * h), x + w, int(0.22 * h)], fill=sc)
            tc = (255, 255, 255) if sum(sc) < 380 else (10, 10, 10)
            word = _AIRPORT_WORDS[int(rng.integers(len(_AIRPORT_WORDS)))]
            d.text((x + 4, int(0.06 * h)), word, fill=tc, font=_font(max(int(0.14 * h), 8)))
            for wx in range(x + 4, x + w - 10, int(2.2 * px)):
                d.rectangle(
                    [wx, int(0.35 * h), wx + int(1.4 * px), int(0.62 * h)],
                    fill=tuple(int(v) for v in rng.integers(40, 110, 3)),
                )
            d.rectangle(
                [x + w - int(1.8 * px), int(0.5 * h), x + w - int(0.6 * px), h], fill=(50, 45, 40)
            )
        x += w + int(rng.uniform(0.5, 3) * px)
    return _to_rgba(np.asarray(strip.resize((n, n), Image.BILINEAR), np.float32))


def _sound_wall(rng, n):
    """24 m x 6 m of highway sound wall: 4 m precast panels with a cast stone (ashlar)
    pattern between steel posts, a plain cap band; lighter and darker stones."""
    h = n // 4
    img = Image.new("RGB", (n, h), (168, 162, 150))
    d = ImageDraw.Draw(img)
    px = n / 24.0  # pixels per metre along the wall (and h / 6 up it)
    py = h / 6.0
    y = int(0.4 * py)
    while y < h:
        sh = int(rng.uniform(0.25, 0.6) * py)
        x = -int(rng.uniform(0, 0.8) * px)
        while x < n:
            sw = int(rng.uniform(0.4, 1.3) * px)
            g = int(rng.integers(120, 200))
            d.rectangle([x + 1, y + 1, x + sw - 1, y + sh - 1], fill=(g, g - 4, g - 14))
            x += sw
        y += sh
    d.rectangle([0, 0, n, int(0.35 * py)], fill=(180, 178, 172))  # cap
    for k in range(6):  # steel H posts every 4 m
        x = int(k * 4 * px)
        d.rectangle([x, 0, x + max(2, int(0.25 * px)), h], fill=(70, 72, 78))
    return _to_rgba(np.asarray(img.resize((n, n), Image.BILINEAR), np.float32))


def _billboard(rng, n):
    """Four advertising boards (9 m x 3 m each): colour fields, a product shape, big words."""
    h = n // 12
    strip = Image.new("RGB", (n, h), (240, 240, 235))
    d = ImageDraw.Draw(strip)
    bw = n // 4
    for k in range(4):
        x = k * bw
        bg = tuple(int(v) for v in rng.integers(0, 255, 3))
        d.rectangle([x, 0, x + bw, h], fill=bg)
        for _ in range(3):  # shapes: a product, a face, a logo
            cx, cy = x + int(rng.uniform(0.55, 0.9) * bw), int(rng.uniform(0.2, 0.8) * h)
            r = int(rng.uniform(0.12, 0.35) * h)
            col = tuple(int(v) for v in rng.integers(0, 255, 3))
            if rng.random() < 0.5:
                d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=col)
            else:
                d.rectangle([cx - r, cy - r // 2, cx + r, cy + r], fill=col)
        tc = (255, 255, 255) if sum(bg) < 380 else (10, 10, 10)
        for j in range(2):
            word = (_WORDS + _AIRPORT_WORDS)[int(rng.integers(len(_WORDS) + len(_AIRPORT_WORDS)))]
            d.text(
                (x + 6, int((0.1 + 0.42 * j) * h)), word, fill=tc, font=_font(max(int(0.3 * h), 8))
            )
        d.rectangle([x, 0, x + bw - 1, h - 1], outline=(250, 250, 250), width=3)
    return _to_rgba(np.asarray(strip.resize((n, n), Image.BILINEAR), np.float32))


def _corrugated(rng, n):
    x = np.arange(n)[None, :]
    ridges = 0.12 * np.sin(x / n * 2 * np.pi * 160)
    rust = 0.06 * _noise(rng, n, (4, 16), (1, 1))
    return _to_rgba(_rgb((150, 156, 160), ridges + rust))


def _fence(rng, n):
    yy, xx = np.mgrid[0:n, 0:n]
    p = n // 24
    wire = ((xx + yy) % p < 2) | ((xx - yy) % p < 2)
    post = (xx % (n // 2)) < 8
    rail = yy < 8
    mask = wire | post | rail
    rgb = np.full((n, n, 3), (150, 152, 150), np.float32)
    return _to_rgba(rgb, mask * 255)


def _barrier(rng, n):
    v = 0.05 * _noise(rng, n, (8, 64), (1, 1))
    y = np.arange(n)[:, None] / n
    shade = np.where(y > 0.6, -0.12, 0.0) + 0 * v
    return _to_rgba(_rgb((170, 168, 160), v + shade))


def _truck(rng, n):
    img = Image.fromarray(
        _rgb((225, 225, 222), 0.015 * _noise(rng, n, (8,), (1,))).astype(np.uint8)
    )
    d = ImageDraw.Draw(img)
    d.text((int(0.05 * n), int(0.35 * n)), "FREIGHT", fill=(180, 40, 40), font=_font(n // 14))
    return _to_rgba(np.asarray(img, np.float32))


def _paint(rng, n):
    return _to_rgba(_rgb((200, 200, 200), 0.01 * _noise(rng, n, (8,), (1,))))


def _sign(rng, n):
    img = Image.new("RGB", (n, n), (20, 110, 60))
    d = ImageDraw.Draw(img)
    d.rectangle([8, 8, n - 8, n - 8], outline=(240, 240, 240), width=10)
    for i in range(3):
        w = _SIGN_WORDS[int(rng.integers(len(_SIGN_WORDS)))]
        d.text(
            (int(0.08 * n), int((0.1 + 0.28 * i) * n)), w, fill=(245, 245, 245), font=_font(n // 6)
        )
    return _to_rgba(np.asarray(img.resize((n, n)), np.float32))


def _distant(rng, n):
    img = Image.new("RGB", (n, n), (150, 160, 172))
    d = ImageDraw.Draw(img)
    x = 0
    while x < n:
        w = int(rng.uniform(0.04, 0.12) * n)
        h = int(rng.uniform(0.3, 1.0) * n)
        c = int(rng.integers(110, 150))
        d.rectangle([x, n - h, x + w, n], fill=(c, c + 5, c + 12))
        for yy in range(n - h + 6, n - 4, 10):
            for xx in range(x + 3, x + w - 3, 8):
                if rng.random() < 0.6:
                    d.rectangle([xx, yy, xx + 4, yy + 5], fill=(c - 30, c - 25, c - 15))
        x += w + int(rng.uniform(0, 0.05) * n)
    return _to_rgba(np.asarray(img, np.float32))


def _marking(rng, n):
    return _to_rgba(_rgb((235, 235, 225), 0.05 * _noise(rng, n, (32, 128), (1, 1))))


def _paving(rng, n):
    yy, xx = np.mgrid[0:n, 0:n]
    joints = ((xx % (n // 8)) < 3) | ((yy % (n // 8)) < 3)
    v = 0.06 * _noise(rng, n, (16, 128), (1, 1)) - 0.25 * joints
    return _to_rgba(_rgb((168, 162, 155), v))


def _campus(rng, n):
    """A university block: brick wall with tall varied windows (drawn over the brick layer)."""
    brick = _brick(rng, n, base=(140, 80, 60))[..., :3]
    img = Image.fromarray(brick)
    d = ImageDraw.Draw(img)
    px = n / 36.0
    pv = n / 18.0
    for f in range(4):
        y = int((f * 4.2 + 1.2) * pv)
        x = int(rng.uniform(0.5, 2) * px)
        while x < n - 2 * px:
            w = int(rng.uniform(1.2, 2.5) * px)
            _windows(d, rng, n, x, y, w, int(2.0 * pv))
            x += w + int(rng.uniform(1.0, 4.0) * px)
    d.text(
        (int(0.3 * n), int(0.93 * n)),
        "HALL OF ENGINEERING",
        fill=(230, 220, 200),
        font=_font(n // 30),
    )
    return _to_rgba(np.asarray(img, np.float32))


_MAKERS = {
    "asphalt": _asphalt,
    "grass": _grass,
    "gravel": _gravel,
    "concrete": _concrete,
    "brick": _brick,
    "facade_a": lambda r, n: _facade(r, n, (176, 160, 140)),
    "facade_b": lambda r, n: _facade(r, n, (120, 128, 140), floor_m=3.8),
    "facade_c": lambda r, n: _facade(r, n, (200, 190, 160), floor_m=3.0),
    "facade_d": lambda r, n: _facade(r, n, (150, 100, 80), floor_m=3.5),
    "shopfront": _shopfront,
    "facade_repetitive": _repetitive,
    "foliage": _foliage,
    "bark": _bark,
    "hedge": _hedge,
    "siding": _siding,
    "roof": _roof,
    "corrugated": _corrugated,
    "fence": _fence,
    "barrier": _barrier,
    "truck": _truck,
    "paint": _paint,
    "sign": _sign,
    "distant": _distant,
    "marking": _marking,
    "paving": _paving,
    "campus": _campus,
    "noise": lambda r, n: _to_rgba(
        np.repeat(
            (127.5 + 110 * _noise(r, n, (16, 64, 256, 1024), (1, 0.8, 0.6, 0.5)))[..., None], 3, 2
        )
    ),
    "hangar_front": _hangar_front,
    "billboard": _billboard,
    "sound_wall": _sound_wall,
}


@functools.lru_cache(maxsize=2)
def make_textures(seed: int, size: int = TEX_SIZE) -> np.ndarray:
    """All layers as one array [L x size x size x 4] uint8 (row 0 = top of the image).

    Cached per process (read-only array): the layers depend on the seed only.
    """
    out = np.empty((len(LAYERS), size, size, 4), np.uint8)
    for i, name in enumerate(LAYERS):
        rng = np.random.default_rng([seed, 7919, i])
        out[i] = _MAKERS[name](rng, size)
    out.flags.writeable = False
    return out

"""Seeded procedural wall, floor and obstacle textures for the simulator.

The thesis' robot navigated real rooms by SIFT matching (seed slides 11-15):
posters and furniture give many features, painted walls and repeated tiles
give few or ambiguous ones. These generators produce both kinds, so the front
end meets the failure modes of real rooms: high-contrast `posters`,
blob-rich `noise`, `wood`, repetitive `brick`/`tiles`/`stripes`, smooth
`plain`, and `checker` (exact corners, for projection tests).

Every generator is a pure function of (kind, seed, size); results are cached.
Images are BGR uint8 (H, W, 3); row 0 is the top of the tile.
"""

from __future__ import annotations

import functools
import logging

import cv2
import numpy as np

log = logging.getLogger(__name__)

PROCEDURAL_KINDS = ("noise", "brick", "tiles", "stripes", "posters", "plain", "wood", "checker")


def _periodic_upsample(grid: np.ndarray, h: int, w: int) -> np.ndarray:
    """Bicubic upsampling of a (gh, gw) grid to (h, w) that wraps around: the result tiles seamlessly."""
    gh, gw = grid.shape
    pad = np.pad(grid, 2, mode="wrap")
    xs = ((np.arange(w, dtype=np.float32) + 0.5) * (gw / w) - 0.5 + 2.0)[None, :]
    ys = ((np.arange(h, dtype=np.float32) + 0.5) * (gh / h) - 0.5 + 2.0)[:, None]
    mx = np.broadcast_to(xs, (h, w)).astype(np.float32)
    my = np.broadcast_to(ys, (h, w)).astype(np.float32)
    return cv2.remap(pad, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def _value_noise(rng: np.random.Generator, h: int, w: int, cells: float, octaves: int = 4,
                 persistence: float = 0.55) -> np.ndarray:
    """(h, w) float32 tileable multi-octave value noise in about [-1, 1]; `cells` = coarsest grid cells across w."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    c = cells
    for _ in range(octaves):
        gw = max(2, int(round(min(c, w / 1.5))))
        gh = max(2, int(round(min(c * h / w, h / 1.5))))
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * _periodic_upsample(grid, h, w)
        total += amp
        amp *= persistence
        c *= 2.1
    out /= total
    return np.clip(out / (3.0 * out.std() + 1e-6), -1.0, 1.0)


def _tint(gray01: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """Blend two BGR colours by a [0, 1] map -> uint8 (h, w, 3)."""
    g = np.clip(gray01, 0.0, 1.0)[..., None]
    return np.clip(c0 * (1.0 - g) + c1 * g, 0, 255).astype(np.uint8)


def _rand_colour(rng: np.random.Generator, lo: int = 0, hi: int = 256) -> tuple[int, int, int]:
    return tuple(int(v) for v in rng.integers(lo, hi, 3))


def _noise(rng, h, w):
    # stone / granite: multi-octave blobs with hard-edged speckles at several sizes
    n = _value_noise(rng, h, w, cells=w / 30.0, octaves=6, persistence=0.7)
    c0 = np.array(_rand_colour(rng, 20, 110), np.float32)
    c1 = np.array(_rand_colour(rng, 150, 250), np.float32)
    g = 0.5 + 0.5 * n
    for cells, thr, val in ((w / 12.0, 0.55, 0.0), (w / 5.0, 0.6, 1.0), (w / 3.0, 0.62, 0.1)):
        sp = _value_noise(rng, h, w, cells=cells, octaves=1)
        g = np.where(sp > thr, val, g)
    return cv2.GaussianBlur(_tint(g, c0, c1), (0, 0), 0.7)


def _plain(rng, h, w):
    # smooth paint with a faint shading gradient: few or no features (a failure mode)
    base = np.array(_rand_colour(rng, 150, 220), np.float32)
    n = _value_noise(rng, h, w, cells=2.0, octaves=1)
    img = base[None, None, :] * (1.0 + 0.04 * n[..., None])
    return np.clip(img, 0, 255).astype(np.uint8)


def _stripes(rng, h, w):
    n = int(rng.integers(10, 16))
    x = np.arange(w)
    band = (((x * 2 * n) // w) % 2).astype(np.float32)
    g = np.repeat(band[None, :], h, axis=0)
    c0 = np.array(_rand_colour(rng, 40, 120), np.float32)
    c1 = np.array(_rand_colour(rng, 170, 240), np.float32)
    img = _tint(g, c0, c1)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def _brick(rng, h, w):
    rows = 2 * int(rng.integers(7, 10))  # even: the half-brick offset repeats across the tile
    bh = h / rows
    bw = w / max(1, int(round(w / (bh * 3.0))))
    mortar = np.array([190, 195, 200], np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = mortar
    base = np.array(_rand_colour(rng, 40, 90), np.float32) + np.array([0, 10, 60], np.float32)
    grain = _value_noise(rng, h, w, cells=w / 6.0, octaves=3)
    for r in range(rows):
        y0, y1 = int(round(r * bh)) + 1, int(round((r + 1) * bh)) - 1
        off = (bw / 2.0) * (r % 2)
        x = -off
        while x < w:
            x0, x1 = int(round(x)) + 1, int(round(x + bw)) - 1
            shade = base * float(rng.uniform(0.75, 1.3))
            lo, hi = max(0, x0), min(w, x1)
            if hi > lo:
                img[y0:y1, lo:hi] = shade
            x += bw
    img *= (1.0 + 0.12 * grain)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _tiles(rng, h, w):
    n = int(rng.integers(4, 7))
    step = w / n
    rows = max(1, int(round(h / step)))
    step_y = h / rows
    img = np.empty((h, w, 3), np.float32)
    grout = np.array([90, 90, 95], np.float32)
    img[:] = grout
    base = np.array(_rand_colour(rng, 150, 230), np.float32)
    for i in range(rows):
        for j in range(n):
            y0, x0 = int(i * step_y) + 2, int(j * step) + 2
            y1, x1 = int((i + 1) * step_y) - 2, int((j + 1) * step) - 2
            img[y0:y1, x0:x1] = base * float(rng.uniform(0.9, 1.08))
    grain = _value_noise(rng, h, w, cells=w / 10.0, octaves=3)
    img *= (1.0 + 0.06 * grain)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _wood(rng, h, w):
    planks = int(rng.integers(5, 9))
    pw = w / planks
    x = np.arange(w, dtype=np.float32)[None, :]
    warp = _value_noise(rng, h, w, cells=6.0, octaves=3) * 6.0
    drift = _value_noise(rng, h, w, cells=2.0, octaves=1) * 2.0
    fine = _value_noise(rng, h, w, cells=w / 8.0, octaves=3)
    img = np.zeros((h, w, 3), np.float32)
    for p in range(planks):
        x0, x1 = int(round(p * pw)), int(round((p + 1) * pw))
        freq = float(rng.uniform(0.25, 0.5))
        phase = float(rng.uniform(0, 6.28))
        ring = 0.5 + 0.5 * np.sin((x[:, x0:x1] - x0 + warp[:, x0:x1]) * freq + phase + drift[:, x0:x1])
        tone = float(rng.uniform(0.8, 1.15))
        c0 = np.array([30, 60, 110], np.float32) * tone
        c1 = np.array([80, 130, 190], np.float32) * tone
        g = (0.7 * ring + 0.3 * (0.5 + 0.5 * fine[:, x0:x1]))[..., None]
        img[:, x0:x1] = c0 * (1 - g) + c1 * g
        img[:, x0:min(x0 + 2, w)] = (20, 35, 60)
        # plank butt joints
        for _ in range(2):
            yj = int(rng.integers(0, h))
            img[max(0, yj - 1):yj + 1, x0:x1] = (25, 40, 70)
    return np.clip(img, 0, 255).astype(np.uint8)


def _checker(rng, h, w):
    n = 8
    yy, xx = np.mgrid[0:h, 0:w]
    g = (((xx * n) // w + (yy * n) // h) % 2).astype(np.float32)
    return _tint(g, np.array([20, 20, 20], np.float32), np.array([235, 235, 235], np.float32))


def _draw_glyph_lines(img, rng, x0, y0, x1, y1, colour):
    """Text-like rows of small blocks (headline and body text of a poster)."""
    line_h = max(4, int(rng.integers(5, 11)))
    y = y0
    while y + line_h < y1:
        x = x0
        while x < x1:
            gw = int(rng.integers(2, 9)) * max(1, line_h // 4)
            if x + gw > x1:
                break
            if rng.random() < 0.85:
                cv2.rectangle(img, (x, y), (x + gw - 1, y + line_h - 2), colour, -1)
            x += gw + int(rng.integers(2, 5))
        y += int(line_h * 1.7)


def _poster(rng, ph, pw) -> np.ndarray:
    bg = _rand_colour(rng)
    p = np.empty((ph, pw, 3), np.uint8)
    p[:] = bg
    style = int(rng.integers(0, 3))
    if style == 0:  # photo-like: coloured noise field with shapes
        n = _value_noise(rng, ph, pw, cells=max(3.0, pw / 30.0), octaves=5)
        p = _tint(0.5 + 0.5 * n, np.array(_rand_colour(rng, 0, 120), np.float32),
                  np.array(_rand_colour(rng, 130, 256), np.float32))
    for _ in range(int(rng.integers(4, 12))):
        c = _rand_colour(rng)
        kind = rng.integers(0, 3)
        cx, cy = int(rng.integers(0, pw)), int(rng.integers(0, ph))
        s = int(rng.integers(max(3, pw // 20), max(4, pw // 3)))
        if kind == 0:
            cv2.circle(p, (cx, cy), s, c, -1, lineType=cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(p, (cx - s, cy - s // 2), (cx + s, cy + s // 2), c, -1)
        else:
            pts = rng.integers(-s, s, (int(rng.integers(3, 6)), 2)) + np.array([cx, cy])
            cv2.fillPoly(p, [pts.astype(np.int32)], c, lineType=cv2.LINE_AA)
    if style != 0 or rng.random() < 0.5:
        band = int(ph * rng.uniform(0.3, 0.5))
        top = int(rng.integers(0, ph - band)) if ph > band else 0
        box_c = _rand_colour(rng, 200, 256) if rng.random() < 0.5 else _rand_colour(rng, 0, 60)
        txt_c = tuple(255 - v for v in box_c)
        cv2.rectangle(p, (pw // 12, top), (pw - pw // 12, top + band), box_c, -1)
        _draw_glyph_lines(p, rng, pw // 12 + 4, top + 4, pw - pw // 12 - 4, top + band - 4, txt_c)
    cv2.rectangle(p, (0, 0), (pw - 1, ph - 1), (250, 250, 250), max(2, pw // 60))
    return p


def _posters(rng, h, w):
    # a wallpapered wall (mottled, some texture) crowded with posters, notices and fittings
    wall = _plain(rng, h, w).astype(np.float32)
    wall *= (1.0 + 0.10 * _value_noise(rng, h, w, cells=w / 15.0, octaves=5, persistence=0.75))[..., None]
    img = np.clip(wall, 0, 255).astype(np.uint8)
    n_cols = max(2, int(round(w / (0.26 * h))))
    slot = w / n_cols
    for k in range(n_cols):
        for _ in range(3):
            ph = int(h * rng.uniform(0.14, 0.36))
            pw = int(min(slot * 0.9, ph * rng.uniform(0.65, 1.5)))
            x0 = int(k * slot + rng.uniform(0.0, 1.0) * max(1.0, slot - pw))
            y0 = int(rng.uniform(0.2, 1.0) * (h - ph))  # most posters below 1.6 m, where the camera looks
            if rng.random() < 0.9:
                img[y0:y0 + ph, x0:x0 + pw] = _poster(rng, ph, pw)
    # small notices and sockets low on the wall
    for _ in range(int(w / h * 4)):
        sh = int(h * rng.uniform(0.03, 0.07))
        sw = int(sh * rng.uniform(0.8, 2.0))
        x0, y0 = int(rng.integers(0, w - sw)), int(rng.uniform(0.8, 0.95) * (h - sh))
        cv2.rectangle(img, (x0, y0), (x0 + sw, y0 + sh), _rand_colour(rng, 180, 256), -1)
        cv2.rectangle(img, (x0, y0), (x0 + sw, y0 + sh), (60, 60, 60), 1)
    return img


_GENERATORS = {
    "noise": _noise, "brick": _brick, "tiles": _tiles, "stripes": _stripes,
    "posters": _posters, "plain": _plain, "wood": _wood, "checker": _checker,
}


@functools.lru_cache(maxsize=64)
def _cached(kind: str, seed: int, width_px: int, height_px: int) -> np.ndarray:
    rng = np.random.default_rng([seed, PROCEDURAL_KINDS.index(kind)])
    img = _GENERATORS[kind](rng, height_px, width_px)
    img.setflags(write=False)
    log.debug("generated %s texture seed=%d %dx%d", kind, seed, width_px, height_px)
    return img


def procedural_texture(kind: str, seed: int, width_px: int, height_px: int) -> np.ndarray:
    """A read-only BGR uint8 (height_px, width_px, 3) texture; deterministic in (kind, seed, size)."""
    if kind not in _GENERATORS:
        raise ValueError(f"unknown procedural texture kind {kind!r}; expected one of {', '.join(PROCEDURAL_KINDS)}")
    if width_px < 8 or height_px < 8:
        raise ValueError(f"texture too small: {width_px}x{height_px} px")
    return _cached(kind, int(seed), int(width_px), int(height_px))

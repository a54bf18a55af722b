"""Procedural textures for the synthetic landmark: facades and ground.

Rich and non-repetitive on purpose, so that SIFT finds many distinctive features at all
scales: multi-scale value noise, irregular masonry with per-block tints, windows whose
size, frame, glass reflections and curtains all differ, posters, signs and graffiti with
random text (cv2.putText), ornaments, cracks and stains. Textures are 8-bit BGRA: BGR is
the sRGB albedo, A is the mask of windows that glow at night (0 elsewhere).

Sizes are in texels; ``ppm`` is texels per metre, so features keep their physical size
whatever the texture density.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FONTS = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
         cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_SCRIPT_SIMPLEX, cv2.FONT_HERSHEY_PLAIN,
         cv2.FONT_HERSHEY_COMPLEX_SMALL)
ALPHABET = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789&%#@"

# Wall base colours, sRGB BGR in [0, 1]: sandstone, ochre, grey stone, brick, plaster...
WALL_PALETTE = np.array([
    [0.55, 0.68, 0.78], [0.40, 0.60, 0.76], [0.60, 0.62, 0.64], [0.30, 0.38, 0.62],
    [0.70, 0.76, 0.80], [0.46, 0.55, 0.63], [0.52, 0.66, 0.70], [0.36, 0.46, 0.56],
], np.float32)


@dataclass
class Texture:
    bgra: np.ndarray        # (h, w, 4) uint8
    ppm_u: float            # texels per metre along the plane's width
    ppm_v: float            # texels per metre along its height
    windows: list           # [(x0, y0, x1, y1), ...] texel rectangles of windows


def texture_size(width_m: float, height_m: float, ppm: float, multiple: int = 16) -> tuple[int, int]:
    """(w, h) in texels, rounded up to a multiple (so mip levels halve exactly)."""
    w = max(multiple, int(np.ceil(width_m * ppm / multiple)) * multiple)
    h = max(multiple, int(np.ceil(height_m * ppm / multiple)) * multiple)
    return w, h


# ---------------------------------------------------------------- noise
def value_noise(rng: np.random.Generator, h: int, w: int, cell_px: float) -> np.ndarray:
    """Smooth zero-mean, unit-ish noise with features about ``cell_px`` texels wide."""
    gh = max(2, int(round(h / cell_px)) + 2)
    gw = max(2, int(round(w / cell_px)) + 2)
    grid = rng.standard_normal((gh, gw), dtype=np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


LOWRES = 8   # octaves coarser than 2 * LOWRES texels are summed at 1/LOWRES resolution


def fractal_noise(rng, h, w, cells_px, amplitudes, channels: int = 1) -> np.ndarray:
    """Sum of value-noise octaves, (h, w) or (h, w, channels). Coarse octaves are built at
    low resolution and upsampled once (same look, a fraction of the cost)."""
    hl, wl = max(2, h // LOWRES), max(2, w // LOWRES)
    coarse = np.zeros((hl, wl, channels), np.float32)
    fine = np.zeros((h, w, channels), np.float32)
    for cell, amp in zip(cells_px, amplitudes):
        for c in range(channels):
            if cell >= 2 * LOWRES:
                coarse[..., c] += amp * value_noise(rng, hl, wl, cell / LOWRES)
            elif cell >= 1.0:
                fine[..., c] += amp * value_noise(rng, h, w, cell)
            else:
                fine[..., c] += amp * rng.standard_normal((h, w), dtype=np.float32)
    up = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, channels)
    out = fine + up
    return out[..., 0] if channels == 1 else out


def random_text(rng, lo=3, hi=10) -> str:
    n = int(rng.integers(lo, hi + 1))
    return "".join(ALPHABET[i] for i in rng.integers(0, len(ALPHABET), n))


def random_color(rng, lo=0.0, hi=1.0) -> tuple:
    return tuple(float(c) for c in rng.uniform(lo, hi, 3))


def _u8(c) -> tuple:
    return tuple(int(round(255 * min(1.0, max(0.0, float(v))))) for v in c)


# ---------------------------------------------------------------- drawing primitives (uint8 BGR)
def draw_text(img, rng, x, y, height_px, color=None, thickness=None, font=None, text=None):
    """Random text with its baseline-left at (x, y) and cap height about ``height_px``."""
    font = FONTS[int(rng.integers(len(FONTS)))] if font is None else font
    text = random_text(rng) if text is None else text
    scale = max(0.2, height_px / 22.0)
    th = max(1, int(round(scale * rng.uniform(0.8, 2.6)))) if thickness is None else thickness
    color = _u8(random_color(rng)) if color is None else color
    cv2.putText(img, text, (int(x), int(y)), font, scale, color, th, cv2.LINE_AA)


def draw_rotated_text(img, rng, cx, cy, height_px, color):
    """Text rotated by a random angle, pasted with its mask at (cx, cy)."""
    font = FONTS[int(rng.integers(len(FONTS)))]
    text = random_text(rng, 2, 8)
    scale = max(0.2, height_px / 22.0)
    th = max(1, int(round(scale * rng.uniform(1.0, 2.5))))
    (tw, tht), base = cv2.getTextSize(text, font, scale, th)
    pad = th + 2
    patch = np.zeros((tht + base + 2 * pad, tw + 2 * pad), np.uint8)
    cv2.putText(patch, text, (pad, pad + tht), font, scale, 255, th, cv2.LINE_AA)
    side = int(np.hypot(*patch.shape)) + 2
    big = np.zeros((side, side), np.uint8)
    oy, ox = (side - patch.shape[0]) // 2, (side - patch.shape[1]) // 2
    big[oy:oy + patch.shape[0], ox:ox + patch.shape[1]] = patch
    M = cv2.getRotationMatrix2D((side / 2, side / 2), float(rng.uniform(-70, 70)), 1.0)
    mask = cv2.warpAffine(big, M, (side, side))
    paste_mask(img, mask, int(cx - side / 2), int(cy - side / 2), color)


def paste_mask(img, mask, x0, y0, color):
    """Blend a solid colour into img through an 8-bit mask placed at (x0, y0) (clipped)."""
    h, w = img.shape[:2]
    mh, mw = mask.shape
    xa, ya, xb, yb = max(0, x0), max(0, y0), min(w, x0 + mw), min(h, y0 + mh)
    if xa >= xb or ya >= yb:
        return
    m = mask[ya - y0:yb - y0, xa - x0:xb - x0].astype(np.float32)[..., None] / 255.0
    roi = img[ya:yb, xa:xb].astype(np.float32)
    img[ya:yb, xa:xb] = (roi * (1 - m) + np.array(color, np.float32) * m).astype(np.uint8)


def paste(img, patch, x0, y0):
    """Copy ``patch`` into ``img`` with its top-left corner at (x0, y0), clipped to img."""
    h, w = img.shape[:2]
    ph, pw = patch.shape[:2]
    xa, ya, xb, yb = max(0, x0), max(0, y0), min(w, x0 + pw), min(h, y0 + ph)
    if xa < xb and ya < yb:
        img[ya:yb, xa:xb] = patch[ya - y0:yb - y0, xa - x0:xb - x0]


def noise_patch(rng, h, w, base=None) -> np.ndarray:
    """A small picture-like patch (poster, mural): coloured multi-scale noise + shapes + text."""
    h, w = max(4, int(h)), max(4, int(w))
    base = np.array(random_color(rng, 0.1, 0.9) if base is None else base, np.float32)
    img = np.empty((h, w, 3), np.float32)
    s = max(h, w)
    for c in range(3):
        img[..., c] = base[c] + fractal_noise(rng, h, w, (s / 2, s / 6, s / 18), (0.25, 0.15, 0.08))
    img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    for _ in range(int(rng.integers(2, 7))):
        col = _u8(random_color(rng))
        kind = rng.integers(3)
        cx, cy = int(rng.uniform(0, w)), int(rng.uniform(0, h))
        r = int(rng.uniform(0.05, 0.35) * s)
        if kind == 0:
            cv2.circle(img, (cx, cy), max(1, r), col, -1, cv2.LINE_AA)
        elif kind == 1:
            pts = np.stack([rng.uniform(0, w, 5), rng.uniform(0, h, 5)], 1).astype(np.int32)
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
        else:
            cv2.rectangle(img, (cx, cy), (cx + r, cy + r // 2), col, -1)
    for _ in range(int(rng.integers(1, 4))):
        draw_text(img, rng, rng.uniform(0, 0.5 * w), rng.uniform(0.2 * h, h), rng.uniform(0.06, 0.2) * h)
    return img


def draw_crack(img, rng, x, y, length_px, color):
    pts = [(x, y)]
    ang = rng.uniform(0, 2 * np.pi)
    step = max(2.0, length_px / 12)
    for _ in range(12):
        ang += rng.normal(0, 0.5)
        x, y = x + step * np.cos(ang), y + step * np.sin(ang)
        pts.append((x, y))
    cv2.polylines(img, [np.array(pts, np.int32)], False, color, 1, cv2.LINE_AA)


def stain_map(rng, h, w, n, size_px) -> np.ndarray:
    """Soft random blobs in [-1, 1] (drawn and blurred at low resolution)."""
    hl, wl = max(2, h // LOWRES), max(2, w // LOWRES)
    s = size_px / LOWRES
    mask = np.zeros((hl, wl), np.float32)
    for _ in range(n):
        r = rng.uniform(0.3, 1.0) * s
        cv2.ellipse(mask, (int(rng.uniform(0, wl)), int(rng.uniform(0, hl))),
                    (max(1, int(r)), max(1, int(r * rng.uniform(0.3, 1.5)))), float(rng.uniform(0, 180)),
                    0, 360, float(rng.uniform(-1, 1)), -1)
    mask = cv2.GaussianBlur(mask, (0, 0), max(0.5, s / 4))
    return cv2.resize(mask, (w, h), interpolation=cv2.INTER_LINEAR)


def to_u8(color, base, lum) -> np.ndarray:
    """sRGB albedo ``lum * base * (1 + color)`` as uint8 (``color`` is overwritten)."""
    color += 1.0
    color *= np.asarray(base, np.float32)
    color *= lum[..., None]
    return cv2.convertScaleAbs(color, alpha=255.0)


# ---------------------------------------------------------------- facades
def facade_texture(rng: np.random.Generator, width_m: float, height_m: float, ppm: float,
                   ground_floor_m: float = 0.0, windows: bool = True, lit_fraction: float = 0.3) -> Texture:
    """A facade ``width_m`` x ``height_m``; row 0 is its top edge.

    ``ground_floor_m``: height at which the facade's bottom edge stands above the ground
    (for the upper part of a tower, say), so that doors and posters go only near the ground.
    """
    w, h = texture_size(width_m, height_m, ppm)
    pu, pv = w / width_m, h / height_m
    p = 0.5 * (pu + pv)
    base = WALL_PALETTE[int(rng.integers(len(WALL_PALETTE)))] * rng.uniform(0.85, 1.1, 3).astype(np.float32)
    lum = 1 + fractal_noise(rng, h, w, (4 * p, 1.2 * p, 0.35 * p, 0.08 * p, 0), (0.10, 0.07, 0.05, 0.03, 0.02))
    # masonry: irregular courses and blocks, each block tinted
    tint = np.ones((h, w), np.float32)
    mortar = np.zeros((h, w), np.uint8)
    y = 0.0
    lw = max(1, int(round(0.025 * p)))
    while y < h:
        ch = rng.uniform(0.22, 0.6) * p
        x = -rng.uniform(0, 1.0) * p
        while x < w:
            bw = rng.uniform(0.3, 1.4) * p
            cv2.rectangle(tint, (int(x), int(y)), (int(x + bw), int(y + ch)), float(rng.normal(1.0, 0.07)), -1)
            cv2.line(mortar, (int(x), int(y)), (int(x), int(y + ch)), 255, lw)
            x += bw
        cv2.line(mortar, (0, int(y)), (w, int(y)), 255, lw)
        y += ch
    ms = rng.uniform(0.4, 1.0)
    lum *= 1 + ms * (tint - 1)
    lum *= 1 - np.float32(ms * 0.35 / 255) * mortar
    lum *= 1 + 0.25 * stain_map(rng, h, w, int(width_m * height_m / 6) + 3, 1.2 * p)
    # dirt near the ground
    z_m = ground_floor_m + (h - np.arange(h, dtype=np.float32) - 0.5) / pv
    lum *= (1 - 0.25 * np.exp(-z_m / 0.6))[:, None]
    color = fractal_noise(rng, h, w, (2.5 * p, 0.6 * p), (0.04, 0.03), channels=3)
    out = to_u8(color, base, lum)
    alpha = np.zeros((h, w), np.uint8)
    rects = []

    def yrow(z):  # height above ground (m) -> texel row
        return int(round(h - (z - ground_floor_m) * pv))

    # cornices: horizontal bands with a light top and a dark bottom edge
    for z in np.arange(ground_floor_m + rng.uniform(3.2, 4.2), ground_floor_m + height_m - 0.5, rng.uniform(3.3, 4.2)):
        r0 = yrow(z)
        bh = max(2, int(rng.uniform(0.15, 0.35) * pv))
        col = _u8(np.clip(base * rng.uniform(1.05, 1.3), 0, 1))
        cv2.rectangle(out, (0, r0 - bh), (w, r0), col, -1)
        cv2.line(out, (0, r0 - bh), (w, r0 - bh), _u8(np.clip(base * 1.45, 0, 1)), max(1, lw))
        cv2.line(out, (0, r0), (w, r0), _u8(base * 0.45), max(1, 2 * lw))
    if windows:
        floor_h = rng.uniform(3.3, 4.2)
        z0 = ground_floor_m + (0.0 if ground_floor_m > 0 else floor_h)
        z = z0
        while z + 2.2 < ground_floor_m + height_m:
            x = rng.uniform(0.3, 1.5)
            while True:
                ww = rng.uniform(0.75, 1.7)
                wh = rng.uniform(1.2, 2.3)
                if x + ww > width_m - 0.3:
                    break
                sill = z + rng.uniform(0.6, 1.0)
                if sill + wh > ground_floor_m + height_m - 0.3:
                    break
                x0, x1 = int(x * pu), int((x + ww) * pu)
                y0, y1 = yrow(sill + wh), yrow(sill)
                draw_window(out, alpha, rng, x0, y0, x1, y1, p, base, lit=rng.random() < lit_fraction)
                rects.append((x0, y0, x1, y1))
                x += ww + rng.uniform(0.6, 2.8)
            z += floor_h
        if ground_floor_m == 0.0:
            draw_ground_floor(out, alpha, rng, width_m, pu, pv, h, p, lit_fraction, rects)
    # ornaments, plaques, medallions on the upper part
    for _ in range(int(width_m * height_m / 12) + 1):
        cx, cy = int(rng.uniform(0, w)), int(rng.uniform(0, h))
        r = int(rng.uniform(0.12, 0.6) * p)
        col = _u8(np.clip(base * rng.uniform(0.4, 1.5), 0, 1))
        kind = rng.integers(4)
        if kind == 0:
            cv2.circle(out, (cx, cy), r, col, -1, cv2.LINE_AA)
            cv2.circle(out, (cx, cy), max(1, int(r * rng.uniform(0.3, 0.8))), _u8(random_color(rng)), max(1, lw), cv2.LINE_AA)
        elif kind == 1:
            n = int(rng.integers(5, 12))
            ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 1)
            rad = r * rng.uniform(0.4, 1.0, n)
            pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1).astype(np.int32)
            cv2.fillPoly(out, [pts], col, cv2.LINE_AA)
        elif kind == 2:
            pw, ph = int(r * rng.uniform(1.5, 3)), int(r * rng.uniform(0.6, 1.2))
            cv2.rectangle(out, (cx, cy), (cx + pw, cy + ph), col, -1)
            cv2.rectangle(out, (cx, cy), (cx + pw, cy + ph), _u8(base * 0.4), max(1, lw))
            draw_text(out, rng, cx + 0.1 * pw, cy + 0.75 * ph, 0.45 * ph, color=_u8(base * 0.3))
        else:
            draw_crack(out, rng, cx, cy, r * 4, _u8(base * 0.35))
    return Texture(np.dstack([out, alpha]), pu, pv, rects)


def draw_window(out, alpha, rng, x0, y0, x1, y1, p, wall, lit):
    """One window: frame, unique glass (noise, reflections, curtains), mullions, maybe shutters."""
    ww, wh = x1 - x0, y1 - y0
    fw = max(2, int(rng.uniform(0.06, 0.16) * p))
    frame = _u8(np.clip(wall * rng.uniform(1.1, 1.5), 0, 1) if rng.random() < 0.6 else random_color(rng, 0.15, 0.9))
    arched = rng.random() < 0.35
    cv2.rectangle(out, (x0 - fw, y0 - fw), (x1 + fw, y1 + fw), frame, -1)
    if arched:
        cv2.ellipse(out, ((x0 + x1) // 2, y0), (ww // 2 + fw, ww // 3 + fw), 0, 180, 360, frame, -1, cv2.LINE_AA)
    glass = noise_patch(rng, wh, ww, base=(rng.uniform(0.12, 0.35), rng.uniform(0.1, 0.3), rng.uniform(0.08, 0.25)))
    glass = (glass * rng.uniform(0.55, 0.85)).astype(np.uint8)   # seen through glass: darker
    # reflection streak
    if rng.random() < 0.7:
        a = rng.uniform(0, ww)
        pts = np.array([[a, 0], [a + rng.uniform(0.1, 0.4) * ww, 0], [a - 0.3 * ww, wh], [a - 0.5 * ww, wh]], np.int32)
        cv2.fillPoly(glass, [pts], _u8((0.6, 0.62, 0.6)), cv2.LINE_AA)
    # curtains
    if rng.random() < 0.6:
        cc = _u8(random_color(rng, 0.2, 0.95))
        cw = int(rng.uniform(0.15, 0.45) * ww)
        side = rng.integers(2)
        xa = 0 if side == 0 else ww - cw
        cv2.rectangle(glass, (xa, 0), (xa + cw, wh), cc, -1)
        for k in range(int(rng.integers(2, 6))):
            xx = xa + int(rng.uniform(0, cw))
            cv2.line(glass, (xx, 0), (xx, wh), tuple(int(c * 0.6) for c in cc), 1, cv2.LINE_AA)
    paste(out, glass, x0, y0)
    if arched:
        cv2.ellipse(out, ((x0 + x1) // 2, y0), (ww // 2, ww // 3), 0, 180, 360, _u8((0.2, 0.18, 0.15)), -1, cv2.LINE_AA)
    # mullions
    mc = frame
    mt = max(1, fw // 2)
    if rng.random() < 0.8:
        cv2.line(out, ((x0 + x1) // 2, y0), ((x0 + x1) // 2, y1), mc, mt)
    for k in range(int(rng.integers(0, 3))):
        yy = int(y0 + (k + 1) * wh / (rng.integers(2, 4) + 1))
        cv2.line(out, (x0, yy), (x1, yy), mc, mt)
    if lit:
        alpha[y0:y1, x0:x1] = 255
    # shutters
    if rng.random() < 0.3:
        sc = _u8(random_color(rng, 0.1, 0.8))
        sw = ww // 2
        for xa in (x0 - fw - sw, x1 + fw):
            cv2.rectangle(out, (xa, y0), (xa + sw, y1), sc, -1)
            for yy in range(y0, y1, max(3, int(0.06 * p))):
                cv2.line(out, (xa, yy), (xa + sw, yy), tuple(int(c * 0.55) for c in sc), 1)
    # sill
    cv2.rectangle(out, (x0 - 2 * fw, y1 + fw), (x1 + 2 * fw, y1 + 2 * fw), _u8(np.clip(wall * 1.3, 0, 1)), -1)


def draw_ground_floor(out, alpha, rng, width_m, pu, pv, h, p, lit_fraction, rects):
    """Doors, shop fronts, posters, signs and graffiti in the lowest 3 m."""
    x = rng.uniform(0.2, 1.0)
    while x < width_m - 1.0:
        kind = rng.integers(4)
        if kind == 0:   # door or shop front
            dw, dh = rng.uniform(1.0, 2.6), rng.uniform(2.1, 2.8)
            x0, x1, y0, y1 = int(x * pu), int(min(width_m, x + dw) * pu), int(h - dh * pv), h
            col = _u8(random_color(rng, 0.05, 0.7))
            cv2.rectangle(out, (x0, y0), (x1, y1), col, -1)
            inner = noise_patch(rng, (y1 - y0) * 0.55, (x1 - x0) * 0.8)
            ix, iy = x0 + (x1 - x0) // 10, y0 + (y1 - y0) // 10
            paste(out, inner, ix, iy)
            if rng.random() < lit_fraction:
                alpha[iy:iy + inner.shape[0], ix:ix + inner.shape[1]] = 255
            rects.append((x0, y0, x1, y1))
            # sign above
            sy = y0 - int(0.5 * pv)
            cv2.rectangle(out, (x0, sy), (x1, y0 - 2), _u8(random_color(rng, 0.0, 1.0)), -1)
            draw_text(out, rng, x0 + 4, y0 - int(0.12 * pv), 0.28 * pv)
            x += dw
        elif kind == 1:  # poster
            pw, ph = rng.uniform(0.6, 1.6), rng.uniform(0.8, 1.8)
            y1 = h - int(rng.uniform(0.4, 0.9) * pv)
            patch = noise_patch(rng, ph * pv, pw * pu)
            x0 = int(x * pu)
            y0 = y1 - patch.shape[0]
            paste(out, patch, x0, y0)
            x += pw
        elif kind == 2:  # graffiti: thick strokes + rotated text
            gx0 = x * pu
            for _ in range(int(rng.integers(2, 6))):
                n = int(rng.integers(3, 8))
                pts = np.stack([gx0 + rng.uniform(0, 2.0, n) * pu, h - rng.uniform(0.3, 2.2, n) * pv], 1).astype(np.int32)
                cv2.polylines(out, [pts], False, _u8(random_color(rng)), max(1, int(rng.uniform(0.02, 0.08) * p)), cv2.LINE_AA)
            draw_rotated_text(out, rng, gx0 + pu, h - 1.3 * pv, rng.uniform(0.2, 0.5) * pv, _u8(random_color(rng)))
            x += 2.0
        else:   # plain wall with a small plaque or number
            draw_text(out, rng, x * pu, h - rng.uniform(1.2, 2.4) * pv, rng.uniform(0.08, 0.25) * pv,
                      color=_u8(random_color(rng, 0.0, 0.5)))
        x += rng.uniform(0.3, 1.5)


# ---------------------------------------------------------------- ground
def ground_texture(rng: np.random.Generator, width_m: float, height_m: float, ppm: float) -> Texture:
    """Paved square: irregular slabs with tints and joints, noise, stains, painted lines,
    manholes, ground text and litter."""
    w, h = texture_size(width_m, height_m, ppm)
    pu, pv = w / width_m, h / height_m
    p = 0.5 * (pu + pv)
    base = np.array([0.50, 0.52, 0.54], np.float32) * rng.uniform(0.85, 1.1, 3).astype(np.float32)
    lum = 1 + fractal_noise(rng, h, w, (8 * p, 2 * p, 0.5 * p, 0.12 * p, 0), (0.10, 0.08, 0.05, 0.04, 0.03))
    tint = np.ones((h, w), np.float32)
    joints = np.zeros((h, w), np.uint8)
    y = 0.0
    while y < h:
        rh = rng.uniform(0.4, 1.1) * p
        x = -rng.uniform(0, 1.2) * p
        while x < w:
            sw = rng.uniform(0.4, 1.6) * p
            cv2.rectangle(tint, (int(x), int(y)), (int(x + sw), int(y + rh)), float(rng.normal(1.0, 0.09)), -1)
            cv2.line(joints, (int(x), int(y)), (int(x), int(y + rh)), 255, 1)
            x += sw
        cv2.line(joints, (0, int(y)), (w, int(y)), 255, 1)
        y += rh
    lum *= tint
    lum *= 1 - np.float32(0.3 / 255) * joints
    lum *= 1 + 0.3 * stain_map(rng, h, w, int(width_m * height_m / 25), 1.5 * p)
    out = to_u8(fractal_noise(rng, h, w, (3 * p,), (0.03,), channels=3), base, lum)
    area = width_m * height_m
    for _ in range(int(area / 40)):     # painted marks and text
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        kind = rng.integers(4)
        col = _u8(random_color(rng, 0.5, 1.0) if rng.random() < 0.5 else (0.85, 0.85, 0.85))
        if kind == 0:
            draw_text(out, rng, x, y, rng.uniform(0.2, 0.8) * p, color=col, thickness=max(1, int(0.05 * p)))
        elif kind == 1:
            L = rng.uniform(1, 5) * p
            a = rng.uniform(0, np.pi)
            cv2.line(out, (int(x), int(y)), (int(x + L * np.cos(a)), int(y + L * np.sin(a))), col,
                     max(1, int(rng.uniform(0.05, 0.15) * p)), cv2.LINE_AA)
        elif kind == 2:   # manhole / drain
            r = int(rng.uniform(0.3, 0.5) * p)
            cv2.circle(out, (int(x), int(y)), r, (60, 62, 64), -1, cv2.LINE_AA)
            for k in range(int(rng.integers(3, 7))):
                cv2.circle(out, (int(x), int(y)), int(r * (k + 1) / 8), (95, 97, 100), 1, cv2.LINE_AA)
            draw_text(out, rng, x - 0.6 * r, y + 0.2 * r, 0.25 * r, color=(110, 112, 115))
        else:
            patch = noise_patch(rng, rng.uniform(0.5, 2.0) * pv, rng.uniform(0.5, 2.0) * pu)
            paste(out, patch, int(x), int(y))
    for _ in range(int(area / 3)):     # litter, leaves, pebbles
        cv2.ellipse(out, (int(rng.uniform(0, w)), int(rng.uniform(0, h))),
                    (max(1, int(rng.uniform(0.02, 0.1) * p)), max(1, int(rng.uniform(0.02, 0.06) * p))),
                    float(rng.uniform(0, 180)), 0, 360, _u8(random_color(rng, 0.05, 0.9)), -1, cv2.LINE_AA)
    for _ in range(int(area / 30)):
        draw_crack(out, rng, rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0.5, 3) * p, (50, 52, 55))
    return Texture(np.dstack([out, np.zeros((h, w), np.uint8)]), pu, pv, [])

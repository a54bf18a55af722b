"""Synthetic scenes for the matcher tests: a textured image, a warped night copy with exact
ground truth (a homography), and a panning sequence with exact per-frame offsets."""
from __future__ import annotations

import cv2
import numpy as np


def scene_image(seed: int = 0, size=(640, 480)) -> np.ndarray:
    """A facade-like 8-bit grey image: rectangles (windows), polygons, lines, texture."""
    rng = np.random.default_rng(seed)
    w, h = size
    img = np.full((h, w), 0.55, np.float32)
    # multi-scale smooth texture
    for s in (4, 16, 64):
        n = rng.standard_normal((h // s + 2, w // s + 2)).astype(np.float32)
        img += 0.08 * cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w]
    for _ in range(160):
        v = float(rng.uniform(0, 1))
        kind = rng.integers(3)
        if kind == 0:
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            cv2.rectangle(img, (x, y), (x + int(rng.integers(6, 60)), y + int(rng.integers(6, 60))), v, -1)
        elif kind == 1:
            pts = rng.integers(0, [w, h], size=(int(rng.integers(3, 6)), 2)).astype(np.int32)
            pts = (pts - pts.mean(0)) * rng.uniform(0.05, 0.25) + rng.integers(0, [w, h])
            cv2.fillPoly(img, [pts.astype(np.int32)], v)
        else:
            p0 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            p1 = (p0[0] + int(rng.integers(-80, 80)), p0[1] + int(rng.integers(-80, 80)))
            cv2.line(img, p0, p1, v, int(rng.integers(1, 4)))
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def random_homography(seed: int, size=(640, 480), amount: float = 0.08) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, h = size
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = (src + rng.uniform(-amount, amount, (4, 2)) * [w, h]).astype(np.float32)
    return cv2.getPerspectiveTransform(src, dst)


def night(img: np.ndarray, seed: int = 0, gamma: float = 1.5, gain: float = 0.45,
          noise: float = 0.01) -> np.ndarray:
    """Darken (gamma, gain) and add sensor noise: an illumination change."""
    f = (img.astype(np.float32) / 255.0) ** gamma * gain
    f += np.random.default_rng(seed).normal(0, noise, f.shape).astype(np.float32)
    return np.clip(f * 255, 0, 255).astype(np.uint8)


def warped_night_pair(seed: int = 0, size=(640, 480)):
    """(day image, night image warped by H, H): x2 = H x1 exactly."""
    a = scene_image(seed, size)
    H = random_homography(seed + 100, size)
    b = cv2.warpPerspective(a, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return a, night(b, seed), H


def correct_matches(xy1: np.ndarray, xy2: np.ndarray, H: np.ndarray, tol: float = 3.0) -> np.ndarray:
    """(M,) bool: xy2 within tol px of H xy1."""
    if len(xy1) == 0:
        return np.zeros(0, bool)
    p = cv2.perspectiveTransform(np.asarray(xy1, np.float64).reshape(1, -1, 2), H)[0]
    return np.linalg.norm(p - np.asarray(xy2, np.float64), axis=1) < tol


def pan_sequence(img: np.ndarray, n: int, step=(3, 2), size=(480, 360)):
    """n crops of ``img`` sliding by ``step`` px per frame, oldest first, and their offsets.

    A point at (x, y) in the newest frame is at (x, y) + (n - 1 - i) * step in frame i.
    """
    w, h = size
    frames, offsets = [], []
    for i in range(n):
        ox, oy = i * step[0], i * step[1]
        frames.append(np.ascontiguousarray(img[oy:oy + h, ox:ox + w]))
        offsets.append((ox, oy))
    return frames, np.array(offsets, np.float64)

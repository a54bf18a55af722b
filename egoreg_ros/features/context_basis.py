"""The generic PCA basis of the context descriptors, fitted on procedurally generated images.

The covariance of 128-d dense SIFT would give 8,256-d context vectors; the dense descriptors are
first projected to 16 dimensions by a fixed, whitened PCA basis shipped with the package
(``egoreg_ros/data/context_pca16.npz``). The paper insists that the context must not depend
on a data set (no codebook); to keep it so the basis is fitted on images this module
synthesises from a fixed seed, none of them from any benchmark: piecewise-constant
polygons, rectangles and line drawings (man-made structure: edges, corners, T-junctions,
windows), 1/f fractal noise (natural texture), oriented gratings and mixtures of them, each
randomly blurred, gamma-changed, contrast-scaled and noised so that dark, low-contrast and
noisy renderings (night) are represented as well as sharp daylight ones. Dense RootSIFT
descriptors are sampled at random positions and cell sizes with the same ``DenseSift`` the
context uses. Whitening makes the average covariance of a region close to the identity, the
tangent point the Log-Euclidean map uses (the paper's H = I).

Regenerate (deterministic, ~1 min on one core):

    python -m egoreg_ros.features.context_basis --out egoreg_ros/data/context_pca16.npz
"""
from __future__ import annotations

import argparse
import math

import cv2
import numpy as np

from .context import CELLS_PER_ROI, DenseSift, PcaBasis, load_basis


def _fractal_noise(rng, h, w, beta):
    f = np.fft.rfft2(rng.standard_normal((h, w)))
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    r = np.sqrt(fx ** 2 + fy ** 2)
    r[0, 0] = 1.0
    img = np.fft.irfft2(f / r ** beta, s=(h, w))
    img -= img.min()
    return img / max(img.max(), 1e-9)


def _shapes(rng, h, w, n):
    img = np.full((h, w), rng.uniform(0, 1), np.float32)
    for _ in range(n):
        kind = rng.integers(4)
        v = float(rng.uniform(0, 1))
        if kind == 0:   # axis-aligned rectangle (windows, doors, bricks)
            x0, y0 = rng.integers(0, w), rng.integers(0, h)
            x1, y1 = x0 + rng.integers(4, w // 3), y0 + rng.integers(4, h // 3)
            cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), v, -1)
        elif kind == 1:  # polygon
            pts = rng.integers(0, [w, h], size=(int(rng.integers(3, 7)), 2)).astype(np.int32)
            cv2.fillPoly(img, [pts], v)
        elif kind == 2:  # ellipse
            c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            ax = (int(rng.integers(3, w // 4)), int(rng.integers(3, h // 4)))
            cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, v, -1)
        else:            # line
            p0 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            p1 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.line(img, p0, p1, v, int(rng.integers(1, 6)))
    return img


def _grating(rng, h, w):
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    th = rng.uniform(0, math.pi)
    period = rng.uniform(4, 60)
    g = 0.5 + 0.5 * np.sin(2 * math.pi * (x * math.cos(th) + y * math.sin(th)) / period)
    return g if rng.random() < 0.5 else (g > 0.5).astype(np.float32)


def synthetic_image(rng, h=256, w=256) -> np.ndarray:
    """One procedurally generated 8-bit grey image (see module docstring)."""
    kind = rng.integers(4)
    if kind == 0:
        img = _shapes(rng, h, w, int(rng.integers(10, 80)))
    elif kind == 1:
        img = _fractal_noise(rng, h, w, rng.uniform(0.8, 2.0))
    elif kind == 2:
        img = _grating(rng, h, w)
    else:
        a = rng.uniform(0.2, 0.8)
        img = a * _shapes(rng, h, w, int(rng.integers(10, 60))) + (1 - a) * _fractal_noise(rng, h, w, rng.uniform(1, 2))
    img = img.astype(np.float32)
    if rng.random() < 0.7:
        img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(0.3, 3.0)))
    img = np.clip(img, 0, 1) ** rng.uniform(0.4, 2.5)           # gamma
    img = img * rng.uniform(0.05, 1.0) + rng.uniform(0, 0.1)     # contrast / darkening
    img = img + rng.normal(0, rng.uniform(0, 0.03), img.shape)   # sensor noise
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def sample_dense_descriptors(n_images=300, per_image=400, seed=0) -> np.ndarray:
    """(n_images * per_image * GRID^2 / 5, 128) dense RootSIFT samples from synthetic images."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_images):
        img = synthetic_image(rng)
        h, w = img.shape
        dense = DenseSift(img)
        side = CELLS_PER_ROI * np.exp(rng.uniform(math.log(1.5), math.log(12.0), per_image))
        xy = rng.uniform([0, 0], [w, h], size=(per_image, 2))
        d = dense.roi_descriptors(xy, side)
        keep = rng.random(d.shape[:2]) < 0.2          # a fifth of each RoI's descriptors
        out.append(d[keep])
    return np.concatenate(out).astype(np.float64)


def fit_basis(dim=16, n_images=300, per_image=400, seed=0) -> PcaBasis:
    x = sample_dense_descriptors(n_images, per_image, seed)
    mean = x.mean(axis=0)
    cov = np.cov(x - mean, rowvar=False)
    vals, vecs = np.linalg.eigh(cov)
    order = np.argsort(vals)[::-1][:dim]
    explained = vals[order].sum() / vals.sum()
    note = (f"egoreg_ros.features.context_basis: whitened PCA of {len(x)} dense RootSIFT descriptors from "
            f"{n_images} procedurally generated images (seed {seed}), dim {dim}, explained "
            f"variance {explained:.3f}; no benchmark data used")
    return PcaBasis(mean, vecs[:, order].T.copy(), vals[order], note)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m egoreg_ros.features.context_basis",
                                description="Fit the generic context PCA basis on synthetic images.")
    p.add_argument("--out", required=True, help="output .npz")
    p.add_argument("--dim", type=int, default=16)
    p.add_argument("--images", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    basis = fit_basis(a.dim, a.images, seed=a.seed)
    basis.save(a.out)
    load_basis.cache_clear()
    print(basis.note)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

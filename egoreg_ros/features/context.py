"""Context descriptors: covariance of densely sampled SIFT around each keypoint (paper Sec. 3).

For a keypoint of scale ``s`` (``Features.scales``, the SIFT sigma in pixels) the region of
interest is the square of side ``a = 24 * roi_scale * s`` centred on it (paper: base size
[24, 24] x psi_s, factor 1 best). Inside it ``grid x grid`` (default 5 x 5 = 25) SIFT
descriptors are sampled densely; each is projected by a fixed, shipped PCA basis to ``d``
dimensions (default 16, whitened; see ``context_basis``), their covariance ``C`` is
regularised (``C + lambda I``, ``lambda = reg * trace(C) / d``) and mapped to the tangent space
at the identity by the Log-Euclidean map ``vec_I(log C)``: the upper triangle of ``log C``
with off-diagonal entries times sqrt(2), so that Euclidean distance between two context
vectors equals the Frobenius distance between the matrix logarithms. With d = 16 a context
vector has 136 entries.

Dense SIFT is computed once per image, not per keypoint (``DenseSift``): for each scale level
the gradient orientations are soft-binned into 8 channels and smoothed by the triangular
(bilinear) spatial kernel of a SIFT cell, so that a SIFT cell histogram centred anywhere is a
single look-up; a descriptor is 4 x 4 such look-ups, Gaussian weighted, normalised as SIFT
(L2, clip 0.2, L2) and then RootSIFT'ed, like the keypoint descriptors. Levels step by
sqrt(2) in cell size and coarse levels work on a downsampled image. A keypoint uses the level
whose cell size is nearest its own (``2 * roi_scale * s``: the 25 descriptors have 4 x 4 cells
of a/12 each, centred on a 5 x 5 grid with stride a/6, i.e. they tile the RoI with half
overlap); the sample positions are exact, only the histogram smoothing width is quantised
(by at most 2^(1/4)). The dense descriptors are upright (not rotated to the keypoint's
orientation): the cameras here are upright and orientation estimates are unreliable across
day and night. Everything is batched over all keypoints of the image with numpy.

This is about 20x faster than cv2.SIFT.compute on 25 extra keypoints per keypoint (measured:
4.3 s for 2,700 keypoints of a 640x427 image with cv2, see docs/BENCHMARKS.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

DEFAULT_BASIS = Path(__file__).resolve().parents[1] / "data" / "context_pca16.npz"

# SIFT geometry: a descriptor is NBINS x NBINS cells of NORI orientations.
NBINS = 4
NORI = 8
# Context geometry: a GRID x GRID lattice of dense descriptors inside the RoI; with
# the cell size a/12 and stride a/6 the cell centres fall on a 12 x 12 lattice of step a/12.
GRID = 5
ROI_BASE = 24.0          # paper: base RoI [24, 24] x psi_s
CELLS_PER_ROI = 12.0     # RoI side / dense cell size
MIN_CELL = 1.5           # finest dense cell size (pixels)
LEVEL_STEP = math.sqrt(2.0)


@dataclass
class PcaBasis:
    """Whitening PCA of dense RootSIFT: y = (x - mean) @ components.T / sqrt(variances)."""
    mean: np.ndarray          # (128,)
    components: np.ndarray    # (d, 128), orthonormal rows
    variances: np.ndarray     # (d,)
    note: str = ""

    @property
    def dim(self) -> int:
        return int(self.components.shape[0])

    def projection(self) -> tuple[np.ndarray, np.ndarray]:
        """(128, d) matrix and (d,) offset of the whitened projection y = x @ A - b."""
        A = (self.components / np.sqrt(self.variances)[:, None]).T.astype(np.float32)
        return A, (self.mean.astype(np.float32) @ A)

    def save(self, path) -> None:
        np.savez_compressed(path, mean=self.mean.astype(np.float32),
                            components=self.components.astype(np.float32),
                            variances=self.variances.astype(np.float32), note=np.array(self.note))

    @staticmethod
    def load(path) -> "PcaBasis":
        with np.load(path) as z:
            return PcaBasis(z["mean"], z["components"], z["variances"], str(z["note"]))


@lru_cache(maxsize=4)
def load_basis(path: str | None = None) -> PcaBasis:
    """The shipped generic basis (``data/context_pca16.npz``) or one given by path."""
    p = Path(path) if path else DEFAULT_BASIS
    if not p.is_file():
        raise FileNotFoundError(f"context PCA basis not found: {p} (regenerate with "
                                "`python -m egoreg_ros.features.context_basis`)")
    return PcaBasis.load(p)


# ------------------------------------------------------------------ Log-Euclidean map
def vec_upper_indices(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row/column indices of the upper triangle in vec_I order and the weights (1 or sqrt 2)."""
    iu, ju = np.triu_indices(d)
    w = np.where(iu == ju, 1.0, math.sqrt(2.0)).astype(np.float64)
    return iu, ju, w


def vec_I(W: np.ndarray) -> np.ndarray:
    """vec_I of symmetric matrices (..., d, d): [w11, sqrt2 w12, ..., w22, sqrt2 w23, ..., wdd]."""
    d = W.shape[-1]
    iu, ju, w = vec_upper_indices(d)
    return W[..., iu, ju] * w.astype(W.dtype)


def logm_spd(C: np.ndarray) -> np.ndarray:
    """Matrix logarithm of symmetric positive-definite matrices (..., d, d), via eigh."""
    vals, vecs = np.linalg.eigh(C)
    return (vecs * np.log(vals)[..., None, :]) @ np.swapaxes(vecs, -1, -2)


def regularize(C: np.ndarray, reg: float) -> np.ndarray:
    """C + lambda I with lambda = reg * trace(C) / d (plus a tiny floor for all-zero C)."""
    d = C.shape[-1]
    lam = reg * np.trace(C, axis1=-2, axis2=-1) / d + 1e-12
    return C + lam[..., None, None] * np.eye(d, dtype=C.dtype)


def log_euclidean_vectors(samples: np.ndarray, reg: float = 1e-2) -> np.ndarray:
    """(n, N, d) sets of N samples -> (n, d(d+1)/2) vec_I(log(cov + lambda I))."""
    samples = np.asarray(samples)
    n, N, d = samples.shape
    centred = samples - samples.mean(axis=1, keepdims=True)
    C = np.matmul(np.swapaxes(centred, 1, 2), centred) / max(N - 1, 1)
    return vec_I(logm_spd(regularize(C, reg))).astype(np.float32)


# ------------------------------------------------------------------ dense SIFT
def _triangle_kernel(half_width: float) -> np.ndarray:
    r = int(math.ceil(half_width))
    x = np.arange(-r, r + 1, dtype=np.float32)
    k = np.maximum(0.0, 1.0 - np.abs(x) / half_width)
    return k / k.sum()


def _cell_weights() -> np.ndarray:
    """Gaussian window of a SIFT descriptor (sigma = half its width) per cell, (16,) in cell order."""
    c = np.arange(NBINS) - (NBINS - 1) / 2.0
    r2 = c[:, None] ** 2 + c[None, :] ** 2
    return np.exp(-r2 / (2.0 * (NBINS / 2.0) ** 2)).ravel().astype(np.float32)


class DenseSift:
    """Dense SIFT of one image at arbitrary positions and cell sizes (levels built on demand)."""

    def __init__(self, gray: np.ndarray):
        if gray.ndim != 2:
            raise ValueError("DenseSift expects a single-channel image")
        self.image = gray.astype(np.float32) / 255.0
        self._octaves = {0: self.image}
        self._levels: dict[int, np.ndarray] = {}

    @staticmethod
    def level_for(cell: np.ndarray) -> np.ndarray:
        """Index of the level whose cell size (MIN_CELL * sqrt2^l) is nearest in log scale."""
        l = np.round(np.log(np.maximum(cell, 1e-6) / MIN_CELL) / math.log(LEVEL_STEP))
        return np.maximum(l, 0).astype(np.int64)

    @staticmethod
    def level_geometry(level: int) -> tuple[int, float]:
        """(octave, cell size in that octave's pixels) of a level: two levels per octave,
        the first two at full resolution."""
        octave = max(0, level // 2 - 1)
        return octave, MIN_CELL * LEVEL_STEP ** level / 2 ** octave

    def _octave(self, o: int) -> np.ndarray:
        if o not in self._octaves:
            prev = self._octave(o - 1)
            self._octaves[o] = cv2.pyrDown(prev) if min(prev.shape) >= 8 else prev
        return self._octaves[o]

    def channels(self, level: int) -> np.ndarray:
        """(8, H_o, W_o) orientation channels smoothed by the cell's triangular kernel."""
        if level in self._levels:
            return self._levels[level]
        octave, cell = self.level_geometry(level)
        img = self._octave(octave)
        sigma = cell / 3.0                       # SIFT: cell = 3 sigma
        if sigma > 0.5:
            img = cv2.GaussianBlur(img, (0, 0), math.sqrt(sigma ** 2 - 0.25))
        gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1, borderType=cv2.BORDER_REPLICATE) * 0.5
        gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1, borderType=cv2.BORDER_REPLICATE) * 0.5
        mag, ang = cv2.cartToPolar(gx, gy)       # ang in [0, 2 pi)
        t = ang * (NORI / (2.0 * math.pi))
        b0 = np.floor(t).astype(np.int32) % NORI
        w1 = t - np.floor(t)
        kern = _triangle_kernel(cell)
        ch = np.empty((NORI,) + img.shape, np.float32)
        for o in range(NORI):
            c = mag * ((b0 == o) * (1.0 - w1) + (b0 == (o - 1) % NORI) * w1)
            ch[o] = cv2.sepFilter2D(c.astype(np.float32), -1, kern, kern, borderType=cv2.BORDER_REPLICATE)
        self._levels[level] = ch
        return ch

    def roi_descriptors(self, xy: np.ndarray, side: np.ndarray) -> np.ndarray:
        """(n, GRID*GRID, 128) RootSIFT descriptors tiling the square RoIs (centre xy, side)."""
        xy = np.asarray(xy, np.float32).reshape(-1, 2)
        side = np.asarray(side, np.float32).reshape(-1)
        n = len(xy)
        out = np.empty((n, GRID * GRID, NBINS * NBINS * NORI), np.float32)
        if n == 0:
            return out
        cell = side / CELLS_PER_ROI
        levels = self.level_for(cell)
        ncell = int(CELLS_PER_ROI)
        offs = (np.arange(ncell, dtype=np.float32) - (ncell - 1) / 2.0)  # in cells
        wcell = _cell_weights()
        for level in np.unique(levels):
            sel = np.flatnonzero(levels == level)
            ch = self.channels(int(level))
            octave, _ = self.level_geometry(int(level))
            f = 1.0 / 2 ** octave
            h, w = ch.shape[1:]
            cx = (xy[sel, 0] + 0.5) * f - 0.5
            cy = (xy[sel, 1] + 0.5) * f - 0.5
            step = cell[sel] * f
            X = np.clip(np.rint(cx[:, None] + offs[None] * step[:, None]), 0, w - 1).astype(np.intp)
            Y = np.clip(np.rint(cy[:, None] + offs[None] * step[:, None]), 0, h - 1).astype(np.intp)
            # (8, m, 12, 12) cell histograms on the RoI's lattice
            H = ch[:, Y[:, :, None], X[:, None, :]]
            H = np.moveaxis(H, 0, -1)                               # (m, 12, 12, 8)
            win = np.lib.stride_tricks.sliding_window_view(H, (NBINS, NBINS), axis=(1, 2))
            win = win[:, ::2, ::2]                                   # (m, 5, 5, 8, 4, 4)
            desc = np.moveaxis(win, 3, -1).reshape(len(sel), GRID * GRID, NBINS * NBINS, NORI)
            desc = desc * wcell[None, None, :, None]
            out[sel] = desc.reshape(len(sel), GRID * GRID, -1)
        return sift_normalize(out)


def sift_normalize(desc: np.ndarray) -> np.ndarray:
    """SIFT normalisation (L2, clip at 0.2) then RootSIFT (L1, sqrt); rows end unit-L2.

    SIFT's second L2 normalisation is skipped: the L1 normalisation that follows makes it moot.
    """
    norm = np.sqrt(np.einsum("...i,...i->...", desc, desc))[..., None] + 1e-7
    d = np.minimum(desc / norm, 0.2)
    d /= d.sum(axis=-1, keepdims=True) + 1e-7
    return np.sqrt(d, out=d)


# ------------------------------------------------------------------ the descriptor
class ContextDescriptor:
    """psi_c for all keypoints of an image: vec_I(log(cov of projected dense SIFT in the RoI))."""

    def __init__(self, roi_scale: float = 1.0, reg: float = 1e-2, basis: PcaBasis | None = None):
        if roi_scale <= 0:
            raise ValueError("context RoI scale factor must be > 0")
        self.roi_scale = float(roi_scale)
        self.reg = float(reg)
        self.basis = basis or load_basis()
        self._A, self._b = self.basis.projection()

    @property
    def dim(self) -> int:
        d = self.basis.dim
        return d * (d + 1) // 2

    def roi_side(self, scales: np.ndarray) -> np.ndarray:
        return ROI_BASE * self.roi_scale * np.asarray(scales, np.float32)

    def compute(self, gray: np.ndarray, keypoints: np.ndarray, scales: np.ndarray,
                dense: DenseSift | None = None, chunk: int = 1024) -> np.ndarray:
        """(n, d(d+1)/2) float32 context vectors of the keypoints (pixels, OpenCV convention)."""
        dense = dense or DenseSift(gray)
        keypoints = np.asarray(keypoints, np.float32).reshape(-1, 2)
        side = self.roi_side(scales)
        out = np.empty((len(keypoints), self.dim), np.float32)
        for s in range(0, len(keypoints), chunk):
            r = dense.roi_descriptors(keypoints[s:s + chunk], side[s:s + chunk])
            proj = r @ self._A - self._b
            out[s:s + chunk] = log_euclidean_vectors(proj, self.reg)
        return out

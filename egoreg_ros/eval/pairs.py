"""Scoring putative matches of an image pair against ground-truth epipolar geometry.

The rules are those of ``../shared/data/README.md`` for the WxBS pairs:
- F_gt is the 8-point fundamental matrix of all ground-truth correspondences (corrs.txt);
- a match (x1, x2) is an inlier when max(dist(x2, F_gt x1), dist(x1, F_gt^T x2)) < 4 px;
- matches, inliers and ratio = inliers / matches (the paper's Table 2);
- pair success: F estimated from the matches by MAGSAC (1 px) has a mean symmetric
  point-line distance over the ground-truth correspondences below 10 px;
- the oracle figure: how many ground-truth correspondences have a detected keypoint within
  4 px in both images (an upper bound on what any matcher of these keypoints can find there);
- the chance level: the inlier ratio of random keypoint pairs (a wide epipolar band over a
  small image lets some random pairs in).
For a sequence with known cameras, F_gt comes from the relative pose instead
(:func:`fundamental_from_cameras`); the same inlier rule applies.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..io.files import InputError
from ..io.images import read_gray

INLIER_PX = 4.0
SUCCESS_PX = 10.0
MAGSAC_PX = 1.0
ORACLE_PX = 4.0


@dataclass
class Pair:
    """A WxBS-format pair: ``01.*``, ``02.*`` and ``corrs.txt`` (x1 y1 x2 y2 per line)."""
    name: str
    image1: np.ndarray
    image2: np.ndarray
    corrs: np.ndarray          # (N, 4) float64

    @property
    def category(self) -> str:
        return self.name.split("_", 1)[0]


def _find_image(folder: Path, stem: str) -> Path:
    for p in sorted(folder.glob(stem + ".*")):
        if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".ppm", ".bmp", ".tif", ".tiff"):
            return p
    raise InputError(f"{folder}: no image {stem}.png/.jpg")


def load_pair(folder) -> Pair:
    folder = Path(folder)
    corrs_path = folder / "corrs.txt"
    if not corrs_path.is_file():
        raise InputError(f"{folder}: corrs.txt not found (not a WxBS-format pair)")
    corrs = np.loadtxt(corrs_path, ndmin=2)
    if corrs.shape[1] != 4 or len(corrs) < 8:
        raise InputError(f"{corrs_path}: need >= 8 lines of 'x1 y1 x2 y2'")
    return Pair(folder.name, read_gray(_find_image(folder, "01")), read_gray(_find_image(folder, "02")), corrs)


def list_pairs(root) -> list[Path]:
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"pairs folder not found: {root}")
    dirs = sorted(d for d in root.iterdir() if (d / "corrs.txt").is_file())
    if not dirs:
        raise InputError(f"{root}: no WxBS-format pair folders (with corrs.txt)")
    return dirs


# ------------------------------------------------------------------ geometry
def fundamental_8point(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    F, _ = cv2.findFundamentalMat(np.asarray(x1, np.float64), np.asarray(x2, np.float64), cv2.FM_8POINT)
    if F is None or F.shape != (3, 3):
        raise ValueError("8-point F failed (degenerate correspondences)")
    return F


def fundamental_from_cameras(cam1, cam2) -> np.ndarray:
    """F with x2^T F x1 = 0 for two CameraPose (world-to-camera, OpenCV pixel convention)."""
    R = cam2.R @ cam1.R.T
    t = np.asarray(cam2.tvec, np.float64) - R @ np.asarray(cam1.tvec, np.float64)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = np.linalg.inv(cam2.K).T @ tx @ R @ np.linalg.inv(cam1.K)
    return F / np.linalg.norm(F)


def epipolar_distances(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dist(x2, F x1), dist(x1, F^T x2)) in pixels for (N, 2) point arrays."""
    x1 = np.asarray(x1, np.float64).reshape(-1, 2)
    x2 = np.asarray(x2, np.float64).reshape(-1, 2)
    h1 = np.hstack([x1, np.ones((len(x1), 1))])
    h2 = np.hstack([x2, np.ones((len(x2), 1))])
    l2 = h1 @ F.T            # lines in image 2
    l1 = h2 @ F              # lines in image 1
    num = np.abs(np.sum(h2 * l2, axis=1))
    d2 = num / np.maximum(np.hypot(l2[:, 0], l2[:, 1]), 1e-12)
    d1 = num / np.maximum(np.hypot(l1[:, 0], l1[:, 1]), 1e-12)
    return d2, d1


def inlier_mask(F_gt: np.ndarray, matches: np.ndarray, threshold: float = INLIER_PX) -> np.ndarray:
    """(M,) bool: max of the two epipolar distances below the threshold; matches (M, 4)."""
    matches = np.asarray(matches, np.float64).reshape(-1, 4)
    if len(matches) == 0:
        return np.zeros(0, bool)
    d2, d1 = epipolar_distances(F_gt, matches[:, :2], matches[:, 2:])
    return np.maximum(d1, d2) < threshold


def estimate_fundamental(matches: np.ndarray, threshold: float = MAGSAC_PX) -> np.ndarray | None:
    """F from putative matches by MAGSAC (OpenCV USAC_MAGSAC), None if it fails."""
    matches = np.asarray(matches, np.float64).reshape(-1, 4)
    if len(matches) < 8:
        return None
    F, _ = cv2.findFundamentalMat(matches[:, :2], matches[:, 2:], cv2.USAC_MAGSAC, threshold, 0.999, 10000)
    if F is None or F.shape != (3, 3):
        return None
    return F


def mean_symmetric_error(F: np.ndarray, corrs: np.ndarray) -> float:
    d2, d1 = epipolar_distances(F, corrs[:, :2], corrs[:, 2:])
    return float(np.mean((d1 + d2) / 2.0))


def oracle_count(corrs: np.ndarray, kp1: np.ndarray, kp2: np.ndarray, radius: float = ORACLE_PX) -> int:
    """Ground-truth correspondences with a detected keypoint within ``radius`` in both images."""
    if len(kp1) == 0 or len(kp2) == 0:
        return 0
    d1, _ = cKDTree(np.asarray(kp1, np.float64)).query(corrs[:, :2])
    d2, _ = cKDTree(np.asarray(kp2, np.float64)).query(corrs[:, 2:])
    return int(np.sum((d1 < radius) & (d2 < radius)))


def random_inlier_ratio(F_gt: np.ndarray, kp1: np.ndarray, kp2: np.ndarray, samples: int = 20000,
                        seed: int = 0) -> float:
    """Inlier ratio of random keypoint pairs: what a matcher without signal scores."""
    if len(kp1) == 0 or len(kp2) == 0:
        return 0.0
    rng = np.random.default_rng(seed)
    m = np.hstack([kp1[rng.integers(0, len(kp1), samples)], kp2[rng.integers(0, len(kp2), samples)]])
    return float(inlier_mask(F_gt, m).mean())


@dataclass
class PairScore:
    matches: int
    inliers: int
    f_success: bool
    f_error: float            # mean symmetric distance of the estimated F over the GT (inf: none)

    @property
    def ratio(self) -> float:
        return self.inliers / self.matches if self.matches else 0.0


def score_matches(F_gt: np.ndarray, matches: np.ndarray, corrs: np.ndarray | None = None) -> PairScore:
    """Score (M, 4) pixel matches x1 y1 x2 y2; F success needs the GT correspondences."""
    matches = np.asarray(matches, np.float64).reshape(-1, 4)
    inl = int(inlier_mask(F_gt, matches).sum())
    err = np.inf
    if corrs is not None:
        F = estimate_fundamental(matches)
        if F is not None:
            err = mean_symmetric_error(F, corrs)
    return PairScore(len(matches), inl, bool(err < SUCCESS_PX), float(err))

"""Similarity alignment of a reconstruction to ground-truth cameras.

Finds (s, R, t) with  c_gt ~ s R c_rec + t  for the camera centres and, for the
orientations,  R_gt ~ R_rec R^T  (world-to-camera rotations), in one least-squares problem:
centres alone leave the rotation about their line free when they are nearly collinear
(a straight drive), orientations fix it. Closed form per step (Umeyama / orthogonal
Procrustes on a combined cross-covariance), alternated with the scale a few times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import rotation_angle_deg


@dataclass
class Similarity:
    scale: float
    R: np.ndarray   # (3, 3): new_from_old rotation
    t: np.ndarray   # (3,)

    def apply(self, X: np.ndarray) -> np.ndarray:
        return self.scale * (np.asarray(X) @ self.R.T) + self.t

    def inverse(self) -> "Similarity":
        Ri = self.R.T
        return Similarity(1.0 / self.scale, Ri, -(Ri @ self.t) / self.scale)

    def transform_pose(self, R_cw: np.ndarray, t_cw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-to-camera pose in the old frame -> in the new frame."""
        c_old = -R_cw.T @ t_cw
        R_new = R_cw @ self.R.T
        c_new = self.apply(c_old[None])[0]
        return R_new, -R_new @ c_new

    def matrix(self) -> np.ndarray:
        return np.hstack([self.scale * self.R, self.t[:, None]])


def _project_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def estimate_similarity(centers_src, centers_dst, rotations_src=None, rotations_dst=None,
                        orientation_weight: float = 1.0, iterations: int = 5) -> Similarity:
    """Least-squares similarity mapping source cameras onto destination cameras.

    centers_*: (N, 3) camera centres; rotations_*: (N, 3, 3) world-to-camera rotations (optional).
    The orientation term is weighted so that one radian of rotation error costs as much as a
    centre error of the cameras' RMS spread (times ``orientation_weight``).
    """
    A = np.asarray(centers_src, np.float64)
    B = np.asarray(centers_dst, np.float64)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != 3:
        raise ValueError("centres must be matching (N, 3) arrays")
    use_rot = rotations_src is not None and rotations_dst is not None
    if len(A) < (1 if use_rot else 3):
        raise ValueError("need at least 3 cameras (or 1 with orientations) to align")
    ma, mb = A.mean(0), B.mean(0)
    A0, B0 = A - ma, B - mb
    var_a = float((A0 ** 2).sum()) / len(A)
    H = B0.T @ A0  # sum_i b_i a_i^T
    Rsum = np.zeros((3, 3))
    if use_rot:
        Rs = np.asarray(rotations_src, np.float64)
        Rd = np.asarray(rotations_dst, np.float64)
        Rsum = np.einsum("nji,njk->ik", Rd, Rs)  # sum R_dst^T R_src  (R = R_dst^T R_src per camera)
    # initial scale from spreads (Umeyama's scale for the centre-only problem)
    s = np.sqrt(((B0 ** 2).sum() / max((A0 ** 2).sum(), 1e-300))) if var_a > 0 else 1.0
    R = np.eye(3)
    for _ in range(iterations):
        w = orientation_weight * s * s * max(var_a, 1e-12) if use_rot else 0.0
        R = _project_rotation(s * H + w * Rsum)
        if var_a > 1e-12:
            s = float(np.trace(B0.T @ (A0 @ R.T)) / (A0 ** 2).sum())
            s = max(s, 1e-12)
    t = mb - s * (R @ ma)
    return Similarity(s, R, t)


def alignment_residuals(sim: Similarity, centers_src, centers_dst, rotations_src=None, rotations_dst=None) -> dict:
    A = sim.apply(np.asarray(centers_src))
    err = np.linalg.norm(A - np.asarray(centers_dst), axis=1)
    out = {"cameras": int(len(err)), "center_rms_m": float(np.sqrt((err ** 2).mean())),
           "center_median_m": float(np.median(err)), "center_max_m": float(err.max())}
    if rotations_src is not None:
        ang = [rotation_angle_deg(Rs @ sim.R.T, Rd) for Rs, Rd in zip(rotations_src, rotations_dst)]
        out.update({"rotation_median_deg": float(np.median(ang)), "rotation_max_deg": float(np.max(ang))})
    return out

"""Frame-to-frame pose tracking between registrations (continuous localization).

A registration is slow (0.2-2 s) and gives the pose of a frame that is already old when it
finishes. The tracker gives a pose for *every* camera frame in between:

* **Seed**: the registration's inlier 2D-3D correspondences (query keypoints and the map's 3D
  points), at most ``2 x max_points`` of them, those that fit the registration's pose best
  (:meth:`Correspondences.best_fitting`). They are carried forward from the registered frame to the newest frame through
  the tracker's own history of recent frames (:meth:`PoseTracker.carry_forward`, run in the
  registration worker's thread, so the camera callback never pays for the catch-up), then
  handed over with :meth:`PoseTracker.reseed`; the next :meth:`PoseTracker.push` merges them
  with the points still tracked (a 3D point seen by both keeps the new 2D position).
* **Track**: every frame, the 2D points are tracked from the previous frame by pyramidal
  Lucas-Kanade with the forward-backward check the K+1 window uses, on the same
  contrast-normalised images (:func:`~egoreg_ros.frontend.window.local_contrast`; LK's
  constant-brightness assumption fails on raw night frames).
* **Pose**: a motion-only PnP: RANSAC seeded with the previous pose (OpenCV's iterative PnP
  from the extrinsic guess, few iterations: the tracked set is mostly inliers), then
  Levenberg-Marquardt refinement on the inliers, repeated on the refined pose's inliers until
  they no longer change (so the pose is the least-squares pose of the set its covariance is
  computed over). Points that fail the forward-backward
  check or the reprojection threshold are dropped from the set for good.
* **Covariance**: ``(J^T J)^-1`` of the reprojection residuals over the inliers, for unit
  pixel noise, directly in the published convention of :mod:`egoreg_ros.pose.covariance`
  (map frame, ROS order: position then rotation about the map axes).
* **Lost**: fewer than ``min_points`` inliers, or the pose fails. The tracker then forgets
  its set; only a registration (or a replenishment, :mod:`egoreg_ros.continuous`) seeds it again.

Cost, per 640x480 frame (the camera callback's budget): LK of ``max_points`` (150) points
forward and back with a 15x15 window over 3 pyramid levels, plus the PnP (~1 ms); the
normalised image is the one the front end already computed for the window when the frame
is kept. ``egoreg bench track`` measures it, with a registration running in a worker thread.

No ROS, no threads of its own: :meth:`push` runs on the caller's (camera) thread;
:meth:`carry_forward` may run on another thread (it reads an immutable copy of the history),
and :meth:`reseed` hands its result over under a lock.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import CameraPose, quat_to_rotmat, rotmat_to_quat


@dataclass(frozen=True)
class TrackerParams:
    win_size: int = 15             # LK window side (pixels)
    max_level: int = 2             # LK pyramid levels above full resolution
    fb_max_error_px: float = 1.0   # forward-backward round-trip error allowed (pixels)
    max_points: int = 150          # tracked correspondences kept (the strongest are a registration's inliers)
    min_points: int = 12           # fewer PnP inliers: tracking lost
    max_error_px: float = 3.0      # RANSAC and outlier threshold of the motion-only PnP (pixels)
    ransac_iterations: int = 50
    history_frames: int = 90       # frames kept to carry a registration forward (3 s at 30 Hz)


@dataclass(frozen=True)
class Correspondences:
    """2D points in frame ``seq`` with the map's 3D points they observe."""
    seq: int
    points2d: np.ndarray    # (N, 2) float32, OpenCV pixel convention
    points3d: np.ndarray    # (N, 3) float64, map frame
    point_ids: np.ndarray   # (N,) int64 map point ids (-1: unknown)

    def __len__(self) -> int:
        return int(self.points2d.shape[0])

    def subset(self, keep) -> "Correspondences":
        return Correspondences(self.seq, self.points2d[keep], self.points3d[keep], self.point_ids[keep])

    def thinned(self, cap: int) -> "Correspondences":
        """At most ``cap`` of them, evenly spread over their order (all when there are fewer)."""
        if len(self) <= cap:
            return self
        return self.subset(np.unique(np.linspace(0, len(self) - 1, cap).round().astype(int)))

    def best_fitting(self, cap: int, camera: CameraPose, qvec, tvec) -> "Correspondences":
        """At most ``cap`` of them: those with the smallest reprojection error under the pose
        (qvec, tvec), in their order (all when there are fewer).

        A registration's pose rests on all its inliers (800-2000 for XFeat), so it is far more
        precise than any one of them, and its residuals measure each correspondence's own error
        (keypoint and map point): on the 20 s night walk the XFeat inliers' residuals correlate
        0.98-1.00 with their errors against the ground-truth pose. Tracking keeps a few of them
        for a long time, so it should keep the precise ones, not a sample of all."""
        if len(self) <= cap:
            return self
        uv, z = camera.with_pose(qvec, tvec).project(self.points3d)
        err = np.linalg.norm(uv - np.asarray(self.points2d, np.float64), axis=1)
        err = np.where((z > 0) & np.isfinite(err), err, np.inf)
        return self.subset(np.sort(np.argsort(err, kind="stable")[:cap]))


@dataclass(frozen=True)
class TrackedPose:
    """The tracker's pose of one frame (cam_from_world, as everywhere in the package)."""
    seq: int
    qvec: np.ndarray
    tvec: np.ndarray
    covariance: np.ndarray   # 6x6, map frame, ROS order (position, rotation), for unit pixel noise
    num_points: int          # correspondences tracked into this frame
    num_inliers: int         # of which PnP inliers (the set kept for the next frame)
    reseeded: bool           # a registration's correspondences joined at this frame
    residual_px: float = 0.0 # a-posteriori pixel noise of the inliers: sqrt(sum r^2 / (2N - 6))
    origin: object = None    # when reseeded: what the caller handed to reseed() with them


def pose_jacobian(R_cw: np.ndarray, t_cw: np.ndarray, points3d: np.ndarray, K: np.ndarray) -> np.ndarray:
    """d(reprojection) / d(published pose error): (2N, 6), columns (dp, dtheta) as in
    :mod:`egoreg_ros.pose.covariance` (``c' = c + dp``, ``R_wc' = Exp(dtheta) R_wc``).

    With ``x_c = R_cw (X - c)``: ``d x_c / d dp = -R_cw`` and, since ``R_cw' = R_cw Exp(-dtheta)``,
    ``d x_c / d dtheta = R_cw [X - c]_x``."""
    X = np.asarray(points3d, np.float64)
    c = -R_cw.T @ t_cw
    xc = (R_cw @ (X - c).T).T                      # (N, 3)
    fx, fy = K[0, 0], K[1, 1]
    z = xc[:, 2]
    # d(u, v) / d x_c
    du = np.stack([fx / z, np.zeros_like(z), -fx * xc[:, 0] / z ** 2], axis=1)   # (N, 3)
    dv = np.stack([np.zeros_like(z), fy / z, -fy * xc[:, 1] / z ** 2], axis=1)
    d = X - c
    # R_cw [d]_x, per point: rows of R_cw crossed with d
    cross = np.stack([np.cross(R_cw[i], d) for i in range(3)], axis=1)            # (N, 3, 3)
    J = np.zeros((2 * len(X), 6))
    J[0::2, :3] = du @ (-R_cw)
    J[1::2, :3] = dv @ (-R_cw)
    J[0::2, 3:] = np.einsum("nk,nkj->nj", du, cross)
    J[1::2, 3:] = np.einsum("nk,nkj->nj", dv, cross)
    return J


def pose_covariance(R_cw: np.ndarray, t_cw: np.ndarray, points3d: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(J^T J)^-1`` for unit pixel noise (see :func:`pose_jacobian`); a huge diagonal if singular."""
    J = pose_jacobian(R_cw, t_cw, points3d, K)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.eye(6) * 1e6
    return 0.5 * (cov + cov.T)


def residual_sigma_px(points2d: np.ndarray, points3d: np.ndarray, camera: CameraPose, qvec, tvec) -> float:
    """The a-posteriori pixel noise of a pose over its inliers: ``sqrt(sum |r|^2 / (2N - 6))``
    (the residual degrees of freedom of a 6-dof fit); NaN with fewer than 4 points."""
    n = len(points2d)
    if n < 4:
        return float("nan")
    uv, _ = camera.with_pose(qvec, tvec).project(points3d)
    r2 = float(np.sum((uv - np.asarray(points2d, np.float64)) ** 2))
    return float(np.sqrt(r2 / max(1, 2 * n - 6)))


MAX_REFITS = 5   # LM refinements on the refined pose's inliers (stops when they no longer change)


def motion_only_pnp(points2d: np.ndarray, points3d: np.ndarray, camera: CameraPose, qvec, tvec,
                    max_error_px: float = 3.0, iterations: int = 50, min_inliers: int = 6):
    """RANSAC PnP seeded with the pose (qvec, tvec), then LM refinement on the inliers, repeated
    on the refined pose's inliers until they no longer change (at most ``MAX_REFITS`` times).

    Returns (qvec, tvec, inlier mask) or None; the mask is the points within ``max_error_px`` of
    the returned pose (in front of it), which is the least-squares pose of those points when the
    refits converged."""
    n = len(points2d)
    if n < max(4, min_inliers):
        return None
    K = camera.K
    p3 = np.ascontiguousarray(points3d, np.float64).reshape(-1, 1, 3)
    p2 = np.ascontiguousarray(points2d, np.float64).reshape(-1, 1, 2)
    rvec, _ = cv2.Rodrigues(quat_to_rotmat(qvec))
    tv = np.asarray(tvec, np.float64).reshape(3, 1).copy()
    try:
        ok, rvec, tv, inl = cv2.solvePnPRansac(p3, p2, K, None, rvec.copy(), tv, useExtrinsicGuess=True,
                                               iterationsCount=int(iterations), reprojectionError=float(max_error_px),
                                               confidence=0.99, flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not ok or inl is None or len(inl) < min_inliers:
        return None
    mask = np.zeros(n, bool)
    mask[inl.ravel()] = True
    # refit on the inliers of the refined pose until they no longer change: RANSAC's inliers are
    # those of a minimal sample's pose, and with points of 1-2 px error a 3 px threshold around
    # that pose leaves out good points (or keeps bad ones); refined once on them, the pose was
    # 4 cm (median) to 13 cm (p90) from the least-squares pose of its own returned inliers on the
    # 20 s night walk (XFeat), a frame-to-frame jitter 3x the converged one that tripped the
    # motion gate, and not the pose that its covariance (J^T J over those inliers) describes
    for _ in range(MAX_REFITS):
        rvec, tv = cv2.solvePnPRefineLM(p3[mask], p2[mask], K, None, rvec, tv)
        proj, _ = cv2.projectPoints(p3, rvec, tv, K, None)
        err = np.linalg.norm(proj.reshape(-1, 2) - p2.reshape(-1, 2), axis=1)
        R = cv2.Rodrigues(rvec)[0]
        depth = (p3.reshape(-1, 3) @ R.T + tv.ravel())[:, 2]
        new_mask = (err <= max_error_px) & (depth > 0)
        if new_mask.sum() < min_inliers or not np.all(np.isfinite(tv)):
            return None
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return rotmat_to_quat(R), tv.ravel().astype(np.float64), mask


class PoseTracker:
    """Tracks a registration's 2D-3D correspondences from frame to frame (see module doc)."""

    def __init__(self, params: TrackerParams | None = None):
        self.params = params or TrackerParams()
        p = self.params
        self._lk = dict(winSize=(p.win_size, p.win_size), maxLevel=p.max_level,
                        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03))
        self._history: deque = deque(maxlen=max(2, p.history_frames))   # (seq, gray) newest last
        self._lock = threading.Lock()
        self._pending: tuple | None = None   # (Correspondences, qvec, tvec) from reseed()
        self.points: Correspondences | None = None
        self.pose: TrackedPose | None = None

    # ------------------------------------------------------------ state
    @property
    def tracking(self) -> bool:
        return self.points is not None and self.pose is not None

    @property
    def newest_seq(self) -> int | None:
        return self._history[-1][0] if self._history else None

    def lose(self) -> None:
        """Forget the tracked set (tracking lost, or the caller decided the pose is wrong)."""
        self.points, self.pose = None, None

    def reset(self) -> None:
        """Forget everything, the history and a pending seed included (a new stream)."""
        self.lose()
        with self._lock:
            self._history.clear()
            self._pending = None

    # ------------------------------------------------------------ worker side
    def history_snapshot(self) -> tuple:
        with self._lock:
            return tuple(self._history)

    def carry_forward(self, corr: Correspondences, until_seq: int | None = None) -> Correspondences | None:
        """``corr`` tracked from its frame to the newest frame in the history (or ``until_seq``);
        None if its frame has left the history. Safe to call from another thread.

        Without ``until_seq`` it catches up: frames that arrive while it tracks are tracked too,
        until it has reached the newest one, so the camera thread's :meth:`push` has at most the
        frame of that moment left to carry (it once had 10-20 frames of 800 points: 0.1-0.6 s)."""
        pts = corr
        while True:
            frames = self.history_snapshot()
            seqs = [s for s, _ in frames]
            if pts.seq not in seqs:
                return None
            i = seqs.index(pts.seq)
            end = len(frames) - 1 if until_seq is None else (seqs.index(until_seq) if until_seq in seqs else -1)
            if end < i:
                return None
            if end == i:
                return pts
            for j in range(i + 1, end + 1):
                pts = self._track_points(frames[j - 1][1], frames[j][1], pts, frames[j][0])
                if len(pts) == 0:
                    return pts
            if until_seq is not None:
                return pts

    def reseed(self, corr: Correspondences, qvec, tvec, replace: bool = False, origin: object = None) -> None:
        """Hand over correspondences (already carried forward) with the pose of their frame;
        they join the tracked set at the next :meth:`push` (``replace``: they replace it), whose
        pose returns ``origin`` (the caller's record of where they came from: it travels with
        them, so a push on another thread cannot pair them with another seed's record)."""
        with self._lock:
            self._pending = (corr, np.asarray(qvec, np.float64), np.asarray(tvec, np.float64), bool(replace),
                             origin)

    # ------------------------------------------------------------ camera side
    def push(self, seq: int, gray: np.ndarray, camera: CameraPose) -> TrackedPose | None:
        """The frame ``seq`` (contrast-normalised grey, as the window tracks it): its tracked pose,
        or None when there is nothing to track or tracking is lost at this frame."""
        with self._lock:
            prev = self._history[-1] if self._history else None
            self._history.append((seq, gray))
            pending, self._pending = self._pending, None
        reseeded, origin = False, None
        if pending is not None and prev is not None:
            corr, q, t, replace, origin = pending
            if corr.seq != prev[0]:
                corr = self.carry_forward(corr, until_seq=prev[0])
            if corr is not None and len(corr) >= self.params.min_points:
                if replace:
                    self.lose()
                self._merge(corr, q, t)
                reseeded = True
        if self.points is None or prev is None or self.pose is None:
            return None
        if prev[1].shape != gray.shape:
            self.lose()
            return None
        tracked = self._track_points(prev[1], gray, self.points, seq)
        res = motion_only_pnp(tracked.points2d, tracked.points3d, camera, self.pose.qvec, self.pose.tvec,
                              self.params.max_error_px, self.params.ransac_iterations, self.params.min_points)
        if res is None:
            self.lose()
            return None
        q, t, mask = res
        self.points = tracked.subset(mask)
        R = quat_to_rotmat(q)
        cov = pose_covariance(R, t, self.points.points3d, camera.K)
        sigma = residual_sigma_px(self.points.points2d, self.points.points3d, camera, q, t)
        self.pose = TrackedPose(seq, q, t, cov, len(tracked), int(mask.sum()), reseeded, sigma,
                                origin if reseeded else None)
        return self.pose

    # ------------------------------------------------------------ internals
    def _merge(self, corr: Correspondences, qvec, tvec) -> None:
        """The new correspondences first (capped, evenly spread over their order), then the old
        ones that observe other 3D points, up to ``max_points``."""
        cap = self.params.max_points
        corr = corr.thinned(cap)
        merged = corr
        if self.points is not None and self.points.seq == corr.seq and len(corr) < cap:
            old = self.points
            keep = ~np.isin(old.point_ids, corr.point_ids) | (old.point_ids < 0)
            old = old.subset(np.flatnonzero(keep)[:cap - len(corr)])
            merged = Correspondences(corr.seq, np.concatenate([corr.points2d, old.points2d]),
                                     np.concatenate([corr.points3d, old.points3d]),
                                     np.concatenate([corr.point_ids, old.point_ids]))
        self.points = merged
        # the registration's pose seeds the next PnP (it is of frame corr.seq's predecessor chain;
        # a few frames of motion are well inside the seeded RANSAC's reach)
        cov = self.pose.covariance if self.pose is not None else np.eye(6)
        self.pose = TrackedPose(corr.seq, qvec, tvec, cov, len(merged), len(merged), True)

    def _track_points(self, src: np.ndarray, dst: np.ndarray, corr: Correspondences, seq: int) -> Correspondences:
        if len(corr) == 0:
            return Correspondences(seq, corr.points2d, corr.points3d, corr.point_ids)
        fwd, ok = lk_forward_backward(src, dst, corr.points2d, self._lk, self.params.fb_max_error_px)
        return Correspondences(seq, fwd[ok].astype(np.float32), corr.points3d[ok], corr.point_ids[ok])


def lk_forward_backward(src: np.ndarray, dst: np.ndarray, points: np.ndarray, lk: dict, fb_max_error_px: float,
                        initial: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal LK of ``points`` from ``src`` to ``dst`` and back: (N, 2) positions in ``dst``
    and the mask of those tracked both ways within ``fb_max_error_px`` and inside ``dst``.
    ``initial``: starting guesses in ``dst`` (OPTFLOW_USE_INITIAL_FLOW), else ``points``."""
    start = np.ascontiguousarray(points, np.float32).reshape(-1, 1, 2)
    if initial is None:
        fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(src, dst, start, None, **lk)
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(dst, src, fwd, None, **lk)
    else:
        guess = np.ascontiguousarray(initial, np.float32).reshape(-1, 1, 2)
        fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(src, dst, start, guess.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(dst, src, fwd, start.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    fwd = fwd.reshape(-1, 2)
    fb = np.linalg.norm(back.reshape(-1, 2) - start.reshape(-1, 2), axis=1)
    h, w = dst.shape[:2]
    ok = ((st_f.ravel() == 1) & (st_b.ravel() == 1) & (fb <= fb_max_error_px)
          & (fwd[:, 0] >= 0) & (fwd[:, 0] <= w - 1) & (fwd[:, 1] >= 0) & (fwd[:, 1] <= h - 1))
    return fwd, ok

"""Recovery of lost tracking against recent keyframes: no ROS, the camera thread's.

A fast head turn loses the tracked points (blur, and the landmark leaves the view); until
now every frame after the turn then waited for a full registration (0.3-0.6 s: 9-18 frames
at 30 Hz). Most head turns are out and back (the synthetic walks' are, by construction): the
view after the turn is one the tracker saw just before it. The relocalizer keeps the last
tracked frames as *keyframes* (contrast-normalised image, tracked 2D-3D set, pose) and, on a
kept frame while tracking is lost, recovers the pose from them:

1. ORB features of the frame matched to the keyframe's (Hamming, Lowe ratio test). The two
   images are of the same illumination a second or two apart, which is easy for ORB even at
   night, unlike the day/night matching of a registration.
2. A homography in RANSAC between them: a head turn is nearly a pure rotation of a head that
   walked a few decimetres, and the image motion of a rotation is a homography.
3. The keyframe's tracked points mapped through it, then refined by KLT from the keyframe
   warped by the homography to the frame (what is left to track is the parallax of the walk:
   a few pixels), with the forward-backward check of the tracker.
4. Motion-only PnP (RANSAC, then refinement: :func:`~egoreg_ros.frontend.tracker.motion_only_pnp`)
   seeded with the keyframe's pose on the refined points and their 3D map points.

The result is a 2D-3D set of the current frame with its pose: the same kind of evidence as a
tracked pose (the map points the last registration gave), so the caller gates it like one
(within reach of the last published pose) and hands it to the tracker. A view that the
keyframes did not see (a turn to a new part of the landmark) is not recovered: the next
registration is. Keyframe ORB features are computed only when a relocalization tries that
keyframe, on half-resolution images, and at most ``max_tries`` keyframes are tried per frame:
the cost falls on lost kept frames only, on the camera thread (``egoreg bench track``
measures it).
"""
from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry import CameraPose
from .tracker import Correspondences, lk_forward_backward, motion_only_pnp

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class RelocalizerParams:
    keyframe_every: int = 10       # tracked frames between keyframes (the newest tracked frame is tried too)
    keyframes: int = 3             # kept, besides the newest tracked frame
    max_tries: int = 4             # keyframes tried per frame (newest first): bounds the camera thread's cost
    max_age_s: float = 3.0         # keyframes older than this are not tried
    orb_features: int = 500        # on the half-resolution frame (the cost: ~4x less than full)
    ratio: float = 0.8             # Lowe ratio of the ORB matches
    min_matches: int = 25          # homography inliers
    homography_error_px: float = 4.0
    min_points: int = 30           # PnP inliers (the tracker's own floor is track_min_points)
    max_error_px: float = 3.0      # PnP threshold, as the tracker's
    fb_max_error_px: float = 1.0
    win_size: int = 15
    max_level: int = 2
    ransac_iterations: int = 100


@dataclass
class Keyframe:
    seq: int
    stamp: float
    gray: np.ndarray               # contrast-normalised, as the tracker sees it
    points: Correspondences        # the tracked inliers of this frame
    qvec: np.ndarray
    tvec: np.ndarray
    orb: tuple | None = field(default=None, repr=False)   # (points (N, 2), descriptors), lazily


@dataclass(frozen=True)
class Relocalized:
    keyframe_seq: int
    qvec: np.ndarray
    tvec: np.ndarray
    points: Correspondences        # of the current frame, PnP inliers
    matches: int                   # homography inliers between the frame and the keyframe


class KeyframeRelocalizer:
    """Keeps keyframes of a tracked stream and recovers lost tracking from them (module doc)."""

    def __init__(self, params: RelocalizerParams | None = None):
        self.params = p = params or RelocalizerParams()
        self._orb = cv2.ORB_create(nfeatures=p.orb_features)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._lk = dict(winSize=(p.win_size, p.win_size), maxLevel=p.max_level,
                        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03))
        self._keyframes: deque = deque(maxlen=max(1, p.keyframes))
        self._newest: Keyframe | None = None

    def reset(self) -> None:
        self._keyframes.clear()
        self._newest = None

    def observe(self, seq: int, stamp: float, gray: np.ndarray, points: Correspondences, qvec, tvec) -> None:
        """A frame tracked with a published pose (references only: nothing is computed here)."""
        kf = Keyframe(seq, float(stamp), gray, points, np.asarray(qvec, float), np.asarray(tvec, float))
        self._newest = kf
        if not self._keyframes or seq - self._keyframes[-1].seq >= self.params.keyframe_every:
            self._keyframes.append(kf)

    def candidates(self, stamp: float) -> list:
        """Keyframes to try at ``stamp``: the newest tracked frame first, then the older ones."""
        out, seen = [], set()
        for kf in [self._newest, *reversed(self._keyframes)]:
            if kf is not None and kf.seq not in seen and abs(float(stamp) - kf.stamp) <= self.params.max_age_s:
                out.append(kf)
                seen.add(kf.seq)
        return out

    def relocalize(self, seq: int, stamp: float, gray: np.ndarray, camera: CameraPose) -> Relocalized | None:
        """The pose of frame ``seq`` (contrast-normalised ``gray``) from a keyframe, or None."""
        kfs = self.candidates(stamp)
        if not kfs:
            return None
        pts, desc = self._features(gray)
        if desc is None or len(pts) < self.params.min_matches:
            return None
        for kf in kfs[:max(1, self.params.max_tries)]:
            got = self._from_keyframe(kf, seq, gray, camera, pts, desc)
            if got is not None:
                return got
        return None

    def _features(self, gray: np.ndarray) -> tuple:
        """ORB of the half-resolution image, points in full-resolution pixels."""
        kp, desc = self._orb.detectAndCompute(cv2.pyrDown(gray), None)
        # pyrDown's pixel x is the Gaussian centred on full-resolution pixel 2x
        pts = np.float32([k.pt for k in kp]).reshape(-1, 2) * 2.0 if kp else np.zeros((0, 2), np.float32)
        return pts, desc

    def _keyframe_orb(self, kf: Keyframe) -> tuple:
        if kf.orb is None:
            kf.orb = self._features(kf.gray)
        return kf.orb

    def _from_keyframe(self, kf: Keyframe, seq: int, gray: np.ndarray, camera: CameraPose,
                       pts: np.ndarray, desc: np.ndarray) -> Relocalized | None:
        p = self.params
        if len(kf.points) < p.min_points or kf.gray.shape != gray.shape:
            return None
        kf_pts, kf_desc = self._keyframe_orb(kf)
        if kf_desc is None or len(kf_pts) < p.min_matches:
            return None
        pairs = self._matcher.knnMatch(desc, kf_desc, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < p.ratio * m[1].distance]
        if len(good) < p.min_matches:
            return None
        src = kf_pts[[m.trainIdx for m in good]]
        dst = pts[[m.queryIdx for m in good]]
        H, mask = cv2.findHomography(src, dst, cv2.RANSAC, p.homography_error_px)
        if H is None or mask is None or int(mask.sum()) < p.min_matches:
            return None
        h, w = gray.shape[:2]
        start = cv2.perspectiveTransform(kf.points.points2d.reshape(-1, 1, 2).astype(np.float32), H)
        warped = cv2.warpPerspective(kf.gray, H, (w, h))
        # from the warped keyframe, where the points now are, to the frame: what is left is parallax
        fwd, ok = lk_forward_backward(warped, gray, start, self._lk, p.fb_max_error_px, initial=start)
        start = start.reshape(-1, 2)
        if int(ok.sum()) < p.min_points:
            inside = int(((start[:, 0] >= 0) & (start[:, 0] <= w - 1) & (start[:, 1] >= 0) & (start[:, 1] <= h - 1)).sum())
            log.debug("frame %d from keyframe %d: %d ORB matches, %d homography inliers, %d of %d points tracked "
                      "(%d mapped inside the frame)", seq, kf.seq, len(good), int(mask.sum()), int(ok.sum()), len(ok), inside)
            return None
        corr = Correspondences(seq, fwd[ok].astype(np.float32), kf.points.points3d[ok], kf.points.point_ids[ok])
        pnp = motion_only_pnp(corr.points2d, corr.points3d, camera, kf.qvec, kf.tvec, p.max_error_px,
                              p.ransac_iterations, p.min_points)
        if pnp is None:
            log.debug("frame %d from keyframe %d: %d homography inliers, %d points tracked, PnP failed",
                      seq, kf.seq, int(mask.sum()), len(corr))
            return None
        q, t, inl = pnp
        return Relocalized(kf.seq, q, t, corr.subset(inl), int(mask.sum()))

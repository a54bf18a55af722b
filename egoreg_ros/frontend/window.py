"""The K+1-frame sliding window with pyramidal Lucas-Kanade tracks (the temporal term's input).

The window keeps the last K+1 accepted frames; the current frame's keypoints are tracked
back through it (forward-backward checked). Keypoints not tracked through the whole window
are marked invalid: the temporal matcher discards them, as the paper does.

Behaviour the paper leaves open, as this module decides it:

* **Fewer than K+1 frames** (stream start, after a reset): :meth:`WindowSnapshot.track`
  returns Tracks over the frames available; ``tracks.length`` says how many previous frames
  there are (0 when the window holds only the current frame, where every keypoint is
  trivially ``valid``). The temporal matcher needs ``tracks.length >= 1``.
* **Pruned frames** are never pushed: the window holds accepted frames only, so tracks
  bridge a pruned frame directly from the accepted frame after it to the one before it.
* **Tracking lost**: every push checks that the new frame still links to the previous
  window frame, by tracking a few corners (found at push time on a coarse copy, long side
  :data:`LINK_LONG_SIDE`) from the previous frame into the new one with a forward-backward
  check. If fewer than ``min_link_fraction`` of them survive (a large jump, e.g. after a run
  of pruned frames, a cut, an occluded lens), the link is *weak*: the window is **shortened**
  to the new frame and the previous one (the older frames go: tracks through a weak link and
  beyond are few), as long as at least ``restart_link_fraction`` of the corners still link
  (issues 9 and 13: a dark frame need not cost the temporal term); below that, or when the
  frame size changed, or the linked corners do not move as one (a similarity explains fewer
  than :data:`LINK_MIN_COHERENCE` of them: the chance links of an unrelated view), the window
  restarts from the new frame (an automatic reset). Measured: on kitti-snippet-1/images_night
  the frames that restarted the window had link fractions 0.19-0.29 with coherence 0.62-0.92
  (by day 0.50-0.77, no restart); unrelated real views (KITTI against castle/fountain, KITTI
  frames 25-50 apart) 0-0.085 with coherence 0, two unrelated synthetic street views 0.21 with
  coherence 0.30, procedural textures up to 0.15 / 0.43. ``restart_link_fraction`` 0.15 and
  coherence 0.55 separate the two: 8 restarts in 51 night frames become 1 (the first frame)
  and 7 shortenings (docs/BENCHMARKS.md, "Window restarts"). The temporal matcher then shortens further by survivor counts
  (``matchers.embedding.effective_window``). :meth:`SlidingWindow.push` returns whether the
  frame was linked (shortened included); ``last_event`` says which. A frame with too few
  corners to judge (< :data:`LINK_MIN_PROBES`) is linked. The caller may also decide a reset
  itself (:meth:`SlidingWindow.reset`).
* **Brightness changes**: LK assumes constant brightness, which night frames break
  (floodlights, auto-exposure, the simulated night of video/images_night changes from frame
  to frame). With ``normalize_contrast`` (default) frames are tracked after a local
  mean/std normalisation (:func:`local_contrast`); on kitti-snippet-1/images_night, of 4000
  keypoints of frame 10, plain LK keeps 449 / 9 / 0 through 1 / 2 / 3 previous frames, LK on
  normalised frames 1153 / 742 / 623 (222 through 5). The link check runs on the normalised
  coarse copy too: on raw coarse frames it linked only 7 % of the corners of consecutive
  night frames (median), so the window restarted at every night frame; normalised, 42 %
  (day: 71 % raw, 65 % normalised).
* **Threads**: the window's state is one immutable tuple of frames that every push replaces
  whole, so :meth:`SlidingWindow.snapshot` is O(1) and a worker thread may track against a
  snapshot while the camera thread keeps pushing.

OpenCV's Python binding of ``calcOpticalFlowPyrLK`` (5.1) accepts images only, not the
pyramids ``buildOpticalFlowPyramid`` returns, so a pushed frame keeps its grey image (made
read-only) and its coarse link level; the LK pyramid of each pair is built inside
``calcOpticalFlowPyrLK`` when tracks are asked for (~0.5 ms per call, against ~10 ms for
tracking 1000 points: the per-point iterations dominate).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

LINK_LONG_SIDE = 160   # coarse copy for the per-push link check
LINK_MAX_PROBES = 48
LINK_MIN_PROBES = 8
LINK_FB_MAX_ERROR = 0.5  # forward-backward error allowed in the link check, coarse pixels
LINK_MIN_COHERENT = 6    # a weak link shortens the window only with this many linked probes
LINK_COHERENCE_PX = 1.0  # ... moving as one similarity within this many coarse pixels
LINK_MIN_COHERENCE = 0.55  # ... for at least this fraction of them
LINK_CONTRAST_RADIUS = 3  # local-contrast box radius on the coarse copy (~15 px at full resolution)


@dataclass
class Tracks:
    """KLT tracks of the current frame's keypoints through the window.

    positions: (K+1, N, 2) float32; positions[0] are the keypoints in the current frame T,
               positions[p] their tracked location in frame T-p (OpenCV pixel convention);
               NaN from the frame where a keypoint's track was lost onwards
    valid:     (N,) bool; True where the keypoint was tracked through all K previous frames
    """
    positions: np.ndarray
    valid: np.ndarray

    @property
    def length(self) -> int:
        """K: number of previous frames."""
        return int(self.positions.shape[0]) - 1


def local_contrast(gray: np.ndarray, radius: int = 15) -> np.ndarray:
    """Local mean/std normalisation (31 x 31 box, after a sigma-1 blur), back to 8 bits."""
    x = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    k = (2 * radius + 1, 2 * radius + 1)
    m = cv2.blur(x, k)
    s = np.sqrt(np.maximum(cv2.blur(x * x, k) - m * m, 0.0)) + 2.0
    return np.clip((x - m) / s * 40.0 + 128.0, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class WindowFrame:
    """One accepted frame as the window keeps it (arrays are read-only).

    gray: the image the tracks are computed in (the frame, or its local-contrast
    normalisation when the window normalises)."""
    gray: np.ndarray
    coarse: np.ndarray       # the frame downscaled to long side LINK_LONG_SIDE
    probes: np.ndarray       # (P, 1, 2) float32 corners in ``coarse`` for the link check
    stamp: float | None
    sequence: int            # push counter of the window (increases by one per accepted frame)


@dataclass(frozen=True)
class LKParams:
    win_size: int = 21
    max_level: int = 3
    fb_max_error_px: float = 1.0
    max_iterations: int = 30
    epsilon: float = 0.01


class WindowSnapshot:
    """An immutable view of the window: frames newest first (frames[0] = the current frame T)."""

    def __init__(self, frames: tuple, params: LKParams):
        self.frames = frames
        self.params = params

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def newest(self) -> WindowFrame | None:
        return self.frames[0] if self.frames else None

    def track(self, keypoints) -> Tracks:
        """Track the newest frame's ``keypoints`` (N, 2) back through the older frames.

        Step p tracks from frame T-p+1 to T-p (pyramidal LK) and back again; a point survives
        the step when both directions converge, the round trip returns within
        ``fb_max_error_px`` and the tracked point lies inside the image. Lost points are not
        tracked further (NaN positions from there, valid False).
        """
        kp = np.asarray(keypoints, dtype=np.float32).reshape(-1, 2)
        if not self.frames:
            raise RuntimeError("the window is empty: push a frame before tracking")
        n_frames, n = len(self.frames), kp.shape[0]
        positions = np.full((n_frames, n, 2), np.nan, np.float32)
        positions[0] = kp
        h, w = self.frames[0].gray.shape
        alive = np.all(np.isfinite(kp), axis=1) & _inside(kp, w, h)
        p = self.params
        lk = dict(winSize=(p.win_size, p.win_size), maxLevel=p.max_level,
                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, p.max_iterations, p.epsilon))
        for step in range(1, n_frames):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            src, dst = self.frames[step - 1].gray, self.frames[step].gray
            start = positions[step - 1, idx].reshape(-1, 1, 2)
            fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(src, dst, start, None, **lk)
            back, st_b, _ = cv2.calcOpticalFlowPyrLK(dst, src, fwd, None, **lk)
            fwd, back = fwd.reshape(-1, 2), back.reshape(-1, 2)
            fb = np.linalg.norm(back - start.reshape(-1, 2), axis=1)
            ok = ((st_f.ravel() == 1) & (st_b.ravel() == 1) & (fb <= p.fb_max_error_px)
                  & _inside(fwd, w, h))
            positions[step, idx[ok]] = fwd[ok]
            alive[idx[~ok]] = False
        return Tracks(positions=positions, valid=alive)


class SlidingWindow:
    """The last ``length + 1`` accepted frames (K = ``length`` previous frames + the current one)."""

    def __init__(self, length: int = 5, win_size: int = 21, max_level: int = 3,
                 fb_max_error_px: float = 1.0, min_link_fraction: float = 0.3,
                 normalize_contrast: bool = True, restart_link_fraction: float | None = None):
        if length < 1:
            raise ValueError("window length K must be >= 1")
        if not 0.0 <= min_link_fraction <= 1.0:
            raise ValueError("min_link_fraction must be in [0, 1]")
        # None: no shortening (a weak link restarts, the behaviour before issue 13)
        restart = min_link_fraction if restart_link_fraction is None else float(restart_link_fraction)
        if not 0.0 <= restart <= min_link_fraction:
            raise ValueError("restart_link_fraction must be in [0, min_link_fraction]")
        self.length = int(length)
        self.params = LKParams(win_size=int(win_size), max_level=int(max_level),
                               fb_max_error_px=float(fb_max_error_px))
        self.min_link_fraction = float(min_link_fraction)
        self.restart_link_fraction = restart
        self.last_event = ""   # of the last push: started, linked, shortened or restarted
        self.normalize_contrast = bool(normalize_contrast)
        self._frames: tuple = ()
        self._sequence = 0
        self.last_link_fraction = float("nan")  # of the last push (NaN: nothing to link to)
        self._last_coherence = 0.0

    def __len__(self) -> int:
        return len(self._frames)

    def reset(self) -> None:
        """Drop every frame (tracking lost): the next push starts a new window."""
        self._frames = ()

    def prepare(self, gray: np.ndarray) -> np.ndarray:
        """The image the tracks are computed in (read-only): the frame's local-contrast
        normalisation when the window normalises, else a copy. Pass it to :meth:`push` as
        ``prepared`` to reuse it (the continuous tracker tracks in the same image)."""
        out = local_contrast(gray) if self.normalize_contrast else np.array(gray, copy=True)
        out.setflags(write=False)
        return out

    def push(self, gray: np.ndarray, stamp: float | None = None, prepared: np.ndarray | None = None) -> bool:
        """Add an accepted frame; returns True if it linked to the previous frame, False if the
        window (re)started with it (empty window, size change or tracking lost).
        ``prepared``: :meth:`prepare` of this frame, if the caller has it already."""
        gray = np.asarray(gray)
        if gray.ndim != 2 or gray.dtype != np.uint8 or gray.size == 0:
            raise ValueError(f"push expects an 8-bit grey image, got {gray.dtype} {gray.shape}")
        coarse = _downscale(gray, LINK_LONG_SIDE)
        if self.normalize_contrast:   # the link check must see what the tracks see
            coarse = local_contrast(coarse, radius=LINK_CONTRAST_RADIUS)
        gray = self.prepare(gray) if prepared is None else prepared
        gray.setflags(write=False)
        probes = cv2.goodFeaturesToTrack(coarse, LINK_MAX_PROBES, 0.01, max(2.0, max(coarse.shape) / 16))
        probes = np.zeros((0, 1, 2), np.float32) if probes is None else probes.astype(np.float32)
        coarse.setflags(write=False)
        probes.setflags(write=False)
        frame = WindowFrame(gray, coarse, probes, stamp, self._sequence)
        self._sequence += 1
        frames = self._frames
        if not frames:
            self._frames, self.last_event = (frame,), "started"
            return False
        link = self._link_fraction(frames[0], frame) if frames[0].gray.shape == gray.shape else -1.0
        if link >= self.min_link_fraction or np.isnan(link):
            self._frames, self.last_event = (frame,) + frames[:self.length], "linked"
        elif (link >= self.restart_link_fraction and link > 0.0
              and self._last_coherence >= LINK_MIN_COHERENCE):
            self._frames, self.last_event = (frame, frames[0]), "shortened"
        else:
            self._frames, self.last_event = (frame,), "restarted"
        return self.last_event != "restarted"

    def _link_fraction(self, prev: WindowFrame, cur: WindowFrame) -> float:
        """Fraction of the previous frame's probe corners that track into ``cur`` (NaN: too
        few corners to judge)."""
        n = prev.probes.shape[0]
        if n < LINK_MIN_PROBES:
            self.last_link_fraction = float("nan")
            return float("nan")
        lk = dict(winSize=(9, 9), maxLevel=2,
                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03))
        fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(prev.coarse, cur.coarse, prev.probes, None, **lk)
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(cur.coarse, prev.coarse, fwd, None, **lk)
        fb = np.linalg.norm((back - prev.probes).reshape(-1, 2), axis=1)
        h, w = cur.coarse.shape
        ok = (st_f.ravel() == 1) & (st_b.ravel() == 1) & (fb <= LINK_FB_MAX_ERROR) & _inside(fwd.reshape(-1, 2), w, h)
        self.last_link_fraction = float(ok.mean())
        self._last_coherence = _motion_coherence(prev.probes.reshape(-1, 2)[ok], fwd.reshape(-1, 2)[ok])
        return self.last_link_fraction

    def snapshot(self) -> WindowSnapshot:
        """The window as it is now, immutable; safe to track against from another thread."""
        return WindowSnapshot(self._frames, self.params)

    def track(self, keypoints) -> Tracks:
        """Tracks of the newest pushed frame's keypoints (see :meth:`WindowSnapshot.track`)."""
        return self.snapshot().track(keypoints)


def track_strongest(window, keypoints, scores, cap: int, first_factor: int = 2) -> Tracks:
    """Tracks of ``keypoints`` for a consumer that keeps only the ``cap`` highest-scoring
    keypoints that track through the window (the embedding matcher's graph cap).

    Tracking is per point, so tracking the ``first_factor * cap`` strongest first is enough
    when at least ``cap`` of them survive: every weaker keypoint would lose to them. Those
    come back tracked, the rest invalid (NaN). Otherwise every keypoint is tracked. The
    consumer's choice (strongest ``cap`` valid, ties by index) is then exactly the one full
    tracking gives; the node saves most of the KLT time (4000 keypoints, cap 512: 1024 tracked).
    ``window``: a SlidingWindow or WindowSnapshot."""
    kp = np.asarray(keypoints, dtype=np.float32).reshape(-1, 2)
    n = kp.shape[0]
    if cap <= 0 or n <= first_factor * cap:
        return window.track(kp)
    first = np.argsort(-np.asarray(scores), kind="stable")[:first_factor * cap]
    part = window.track(kp[first])
    if int(part.valid.sum()) < cap:
        return window.track(kp)
    positions = np.full((part.positions.shape[0], n, 2), np.nan, np.float32)
    positions[:, first] = part.positions
    valid = np.zeros(n, bool)
    valid[first] = part.valid
    return Tracks(positions, valid)


def tracks_through(frames: list, keypoints, **window_options) -> Tracks:
    """Tracks of ``keypoints`` of the last of ``frames`` (oldest first) back through the others:
    a SlidingWindow over exactly these frames (no link check: the caller says they are one
    sequence), for ``egoreg match --sequence`` and the matching benchmarks."""
    if len(frames) < 1:
        raise ValueError("tracks_through needs at least the current frame")
    win = SlidingWindow(length=max(1, len(frames) - 1), min_link_fraction=0.0, **window_options)
    for f in frames:
        win.push(f)
    return win.track(keypoints)


def _motion_coherence(src: np.ndarray, dst: np.ndarray) -> float:
    """Fraction of the linked probes whose motion one similarity transform explains (RANSAC,
    :data:`LINK_COHERENCE_PX` coarse pixels); 0 with fewer than :data:`LINK_MIN_COHERENT`.
    A weak link between consecutive frames is one motion; the few probes that "link" an
    unrelated view (a cut) by chance are not."""
    if len(src) < LINK_MIN_COHERENT:
        return 0.0
    _, inl = cv2.estimateAffinePartial2D(src.astype(np.float32), dst.astype(np.float32), method=cv2.RANSAC,
                                         ransacReprojThreshold=LINK_COHERENCE_PX, maxIters=200, confidence=0.99,
                                         refineIters=0)
    return 0.0 if inl is None else float(inl.mean())


def _inside(pts: np.ndarray, w: int, h: int) -> np.ndarray:
    return (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)


def _downscale(gray: np.ndarray, long_side: int) -> np.ndarray:
    h, w = gray.shape
    s = long_side / max(h, w)
    if s >= 1.0:
        return gray.copy()
    return cv2.resize(gray, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)

"""The egocentric front end: frame pruning + the K+1-frame KLT window over a frame stream.

This is what runs at camera rate, per frame, in ``egoreg register`` on sequences and in the
ROS node's camera callback: :meth:`FrontEnd.push` decides keep/prune
(:class:`~egoreg_ros.frontend.pruning.FramePruner`) and pushes kept frames into the
:class:`~egoreg_ros.frontend.window.SlidingWindow`. Registration runs at its own pace on a worker:
it takes the :class:`FrameState` of a kept frame (or :meth:`FrontEnd.snapshot`) and tracks
that frame's keypoints back through the snapshot, while the camera thread keeps pushing.

Window restarts: when more than ``window_max_gap`` consecutive frames were pruned, and
whenever the window itself finds the new frame does not link to the previous accepted one
(see :mod:`egoreg_ros.frontend.window`).

Pruning never starves the localizer: when every frame has been judged unstable for longer
than ``pruning_fallback_s`` (a night stream whose noise looks like motion, a long head turn),
the frame that scores best of the run so far is kept anyway (at the latest at twice that
time, the current one), with the reason ``kept: pruning fallback``.

With ``prepare_all`` (the continuous localizer's tracker needs every frame), every frame's
contrast-normalised image is computed once and returned in :attr:`FrameState.tracking_gray`;
a kept frame's is the very array the window tracks in.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..config import LocalizerConfig
from .pruning import FramePruner, PruneDecision, to_gray
from .window import SlidingWindow, WindowSnapshot

_KEPT_UNCLASSIFIED = PruneDecision(True, 0.0, "pruning disabled")


@dataclass(frozen=True)
class FrameState:
    """The front end's verdict on one frame.

    index:     0-based position of the frame in the stream (pruned frames count)
    stamp:     the stamp given to push (seconds, or None)
    decision:  the pruning decision (``keep``, ``score`` = P(unstable), ``reason``)
    reset:     the window restarted at this frame (first frame, tracking lost, long gap)
    snapshot:  the window right after this frame was pushed, newest = this frame; None if pruned
    tracking_gray: the frame as the tracks see it (contrast-normalised), with ``prepare_all``
    """
    index: int
    stamp: float | None
    decision: PruneDecision
    reset: bool
    snapshot: WindowSnapshot | None
    tracking_gray: np.ndarray | None = None

    @property
    def keep(self) -> bool:
        return self.decision.keep

    @property
    def window_size(self) -> int:
        """Frames in the window with this one (0 when pruned); tracks.length = window_size - 1."""
        return len(self.snapshot) if self.snapshot is not None else 0


class FrontEnd:
    """Pruning + sliding window for one frame stream (one camera)."""

    def __init__(self, config: LocalizerConfig, prepare_all: bool = False):
        self.config = config
        self.prepare_all = bool(prepare_all)
        self.pruner = (FramePruner(config.pruning_model or None, config.pruning_threshold or None)
                       if config.pruning_enabled else None)
        self.window = SlidingWindow(length=config.window_length, win_size=config.klt_win_size,
                                    max_level=config.klt_max_level,
                                    fb_max_error_px=config.klt_fb_max_error_px,
                                    normalize_contrast=config.klt_normalize_contrast,
                                    min_link_fraction=config.window_min_link_fraction,
                                    restart_link_fraction=config.window_restart_link_fraction)
        self.frames = 0   # frames pushed
        self.pruned = 0   # of which pruned
        self.resets = 0   # window restarts, the first frame's included
        self.shortened = 0  # weak links that shortened the window instead of restarting it
        self._gap = 0     # consecutive pruned frames just before the next push
        self.fallbacks = 0   # frames kept by the pruning fallback
        self._run_start: float | None = None   # stamp of the first frame of the current pruned run
        self._run_best = float("inf")          # lowest P(unstable) in the current pruned run

    def push(self, gray: np.ndarray, stamp: float | None = None) -> FrameState:
        """Process one camera frame (8-bit grey; BGR is converted)."""
        gray = to_gray(gray)
        index = self.frames
        self.frames += 1
        decision = self.pruner.update(gray, stamp) if self.pruner is not None else _KEPT_UNCLASSIFIED
        if not decision.keep:
            decision = self._fallback(decision, index if stamp is None else stamp, stamp is None)
        prepared = self.window.prepare(gray) if (self.prepare_all or decision.keep) else None
        if not decision.keep:
            self.pruned += 1
            self._gap += 1
            return FrameState(index, stamp, decision, False, None, prepared)
        self._run_start, self._run_best = None, float("inf")
        if self._gap > self.config.window_max_gap:
            self.window.reset()
        self._gap = 0
        linked = self.window.push(gray, stamp, prepared=prepared)
        if not linked:
            self.resets += 1
        self.shortened += self.window.last_event == "shortened"
        return FrameState(index, stamp, decision, not linked, self.window.snapshot(), prepared)

    def _fallback(self, decision: PruneDecision, now: float, in_frames: bool) -> PruneDecision:
        """Keep a pruned frame when the run of pruned frames has lasted ``pruning_fallback_s``
        and this frame is the best of the run (or the run has lasted twice as long)."""
        limit = float(getattr(self.config, "pruning_fallback_s", 0.0) or 0.0)
        if limit <= 0:
            return decision
        if in_frames:
            limit *= 30.0   # no stamps: frame counts at 30 Hz
        if self._run_start is None:
            self._run_start, self._run_best = now, float("inf")
        elapsed = now - self._run_start
        best = decision.score <= self._run_best
        self._run_best = min(self._run_best, decision.score)
        if elapsed >= limit and (best or elapsed >= 2 * limit):
            self.fallbacks += 1
            return replace(decision, keep=True,
                           reason=f"kept: pruning fallback (every frame pruned for {elapsed:.2f}"
                                  f"{' frames' if in_frames else ' s'}; {decision.reason})")
        return decision

    def snapshot(self) -> WindowSnapshot:
        """The window now (newest = the last kept frame), for a worker thread."""
        return self.window.snapshot()

    def reset(self) -> None:
        """Forget the stream (e.g. a new camera or a jump in a bag): pruner and window restart."""
        if self.pruner is not None:
            self.pruner.reset()
        self.window.reset()
        self._gap = 0
        self._run_start, self._run_best = None, float("inf")

    @property
    def kept(self) -> int:
        return self.frames - self.pruned

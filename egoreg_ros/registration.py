"""Offline registration of a stream of query frames (what ``egoreg register`` and the
benchmarks run): intrinsics per frame (the node's :class:`~egoreg_ros.io.intake.FrameIntake`:
a cameras file as fixed intrinsics, else the bag's CameraInfo, else a guess), the egocentric
front end for sequences (pruning + K+1 window), the Localizer, one poses.csv row per frame.
"""
from __future__ import annotations

import logging
import time
from typing import Callable, Iterable

from .geometry import CameraPose
from .io.intake import SKIPPED, WAITING, FrameIntake, guess_intrinsics, intrinsics_lookup  # noqa: F401
from .localizer import Localizer, PoseResult
from .matchers import SequenceRequiredError
from .io.poses import PoseLogWriter, PoseRow
from .io.sources import Frame

log = logging.getLogger(__name__)


def register_frames(localizer: Localizer, frames: Iterable[Frame],
                    intrinsics: Callable[[str], CameraPose | None] | None = None,
                    sequence: bool = False, writer: PoseLogWriter | None = None,
                    on_row: Callable[[PoseRow, PoseResult | None], None] | None = None,
                    register_only: set[str] | None = None) -> list[PoseRow]:
    """Register every frame; returns the rows (also written to ``writer`` as they come).

    intrinsics: name -> intrinsics (``intrinsics_lookup``), fixed intrinsics as the node's
    ``camera_fx`` parameters are (a bag's CameraInfo is then ignored and frames are not
    undistorted); None: the frame's CameraInfo (undistorted, size-checked), else a guess
    that PnP refines.
    sequence: the frames are consecutive video frames: the front end prunes unstable ones
    and keeps the K+1 window that the temporal matcher (sp_temp) tracks through. Otherwise
    they are independent photos (no pruning, no window; sp_temp is refused).
    register_only: register (and give a row to) only the frames of these names; in a sequence
    the others still pass through the front end, as a camera's frames between two scored ones
    do (the benchmark protocol scores every second video frame, the window sees them all).
    """
    cfg = localizer.config
    if localizer.needs_tracks and not sequence:
        raise SequenceRequiredError(
            f"method {cfg.method!r} needs a sequence of consecutive frames (its temporal term tracks "
            "keypoints through the previous frames): give a video, a bag, or --sequence for an image folder")
    frontend = None
    if sequence:
        from .frontend.front_end import FrontEnd
        frontend = FrontEnd(cfg)
    intake = FrameIntake.from_lookup(intrinsics)
    rows = []
    n_ok = 0
    t_start = time.perf_counter()
    for i, fr in enumerate(frames):
        if fr.camera_info is not None:
            intake.camera_info(fr.camera_info)
        if register_only is not None and fr.name not in register_only:
            if frontend is not None:
                if fr.image is None:
                    frontend.reset()
                else:
                    got = intake.take(fr.image, fr.name, camera=fr.camera)
                    if got.ok:
                        frontend.push(got.gray, fr.stamp)
            continue
        row, res = _register_one(localizer, fr, intake, frontend)
        rows.append(row)
        n_ok += row.registered
        if writer is not None:
            writer.write(row)
        if on_row is not None:
            on_row(row, res)
        level = logging.INFO if (i + 1) % 10 == 0 or i < 3 else logging.DEBUG
        log.log(level, "frame %d %s: %s%s (%.2f s) - %d registered so far, %.1f s elapsed", i + 1, fr.name,
                row.status, f", {row.inliers} inliers" if row.registered else "", row.time_s, n_ok,
                time.perf_counter() - t_start)
    return rows


def _register_one(localizer: Localizer, fr: Frame, intake: FrameIntake,
                  frontend) -> tuple[PoseRow, PoseResult | None]:
    if fr.image is None:
        log.warning("skipping frame %s: %s", fr.name, fr.error)
        if frontend is not None:
            frontend.reset()
        return PoseRow(fr.name, None, False, status=f"skipped: {fr.error}"), None
    got = intake.take(fr.image, fr.name, camera=fr.camera)
    if got.status in (SKIPPED, WAITING):       # WAITING cannot happen: offline intake guesses
        return PoseRow(fr.name, None, False, status=f"skipped: {got.reason}"), None
    cam, known, image = got.camera, got.known, got.gray
    window = None
    if frontend is not None:
        state = frontend.push(image, fr.stamp)
        if not state.keep:
            return PoseRow(fr.name, cam, False, status=f"pruned: {state.decision.reason}"), None
        if localizer.needs_tracks:
            window = state.snapshot
    res = localizer.localize(image, cam, window=window, name=fr.name, intrinsics_known=known)
    if not res.success:
        return PoseRow(fr.name, cam, False, res.num_inliers, res.time_s, None, res.num_matches,
                       f"failed: {res.reason}"), res
    est_cam = (res.camera or cam).with_pose(res.qvec, res.tvec)
    return PoseRow(fr.name, est_cam, True, res.num_inliers, res.time_s, res.covariance, res.num_matches, "ok"), res

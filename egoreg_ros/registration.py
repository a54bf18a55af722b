"""Offline registration of a stream of query frames (what ``egoreg register`` and the
benchmarks run): intrinsics per frame (the node's :class:`~egoreg_ros.io.intake.FrameIntake`:
a cameras file as fixed intrinsics, else the bag's CameraInfo, else a guess), the egocentric
front end for sequences (pruning + K+1 window), the Localizer, one poses.csv row per frame.

:func:`register_frames_tracked` (``egoreg register --track``) runs the continuous localizer
of the node (:class:`~egoreg_ros.continuous.ContinuousLocalizer`) instead: a row for every
frame with its ``source``, registrations taking effect ``latency_s`` after their frame (by
default the registration's measured CPU time: what it takes in the node with a core to itself,
so that a run does not depend on how loaded the machine is),
one registration in flight at a time and at most ``max_registration_rate`` per second of
stream time, as in the node's worker.
"""
from __future__ import annotations

import logging
import time
from dataclasses import replace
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


def _tracked_row(out, time_s: float) -> PoseRow:
    from .pose.covariance import pycolmap_covariance_from_published
    if out.has_pose:
        cam = out.camera.with_pose(out.qvec, out.tvec)
        cov = pycolmap_covariance_from_published(out.qvec, out.tvec, out.covariance)
        return PoseRow(out.name, cam, True, out.tracked_points, time_s, cov, 0, "ok", out.source)
    status = {"pruned": f"pruned: {out.prune_reason}", "gated": f"gated: {out.reason}"}.get(
        out.source, f"lost: {out.reason or 'no pose'}")
    return PoseRow(out.name, out.camera, False, 0, time_s, None, 0, status, out.source)


def register_frames_tracked(localizer: Localizer, frames: Iterable[Frame],
                            intrinsics: Callable[[str], CameraPose | None] | None = None,
                            writer: PoseLogWriter | None = None,
                            on_row: Callable[[PoseRow, object], None] | None = None,
                            latency_s: float | None = None, continuous=None,
                            on_registration: Callable[[object], None] | None = None) -> list[PoseRow]:
    """The continuous localizer over a frame sequence: one row per frame (see module doc).

    latency_s: seconds of stream time between a registration's frame and the frame at which its
    result is applied; None: the registration's measured CPU time, with one BLAS thread as in the
    node (:func:`~egoreg_ros.blas_threads.limit_blas_threads`: OpenBLAS's spinning threads
    would count as registration time). ``on_row(row, FramePose)``.
    ``continuous``: a ContinuousLocalizer to use (default: a new one over ``localizer``);
    ``on_registration(JobResult)`` after each registration was judged."""
    from .continuous import ContinuousLocalizer
    cfg = localizer.config
    cl = continuous or ContinuousLocalizer(localizer, replace(cfg, track=True))
    if latency_s is None:
        from .blas_threads import limit_blas_threads
        limit_blas_threads(1)
    if hasattr(localizer, "warm_up"):
        localizer.warm_up()      # as the node does at start-up: the first registration is not slower
    min_period = 1.0 / cfg.max_registration_rate if cfg.max_registration_rate > 0 else 0.0
    inflight = None          # (due stamp, JobResult)
    last_start = -float("inf")
    rows = []
    intake = FrameIntake.from_lookup(intrinsics)
    for i, fr in enumerate(frames):
        out = None
        if fr.camera_info is not None:
            intake.camera_info(fr.camera_info)
        if fr.image is None:
            log.warning("skipping frame %s: %s", fr.name, fr.error)
            cl.reset()
            row = PoseRow(fr.name, None, False, status=f"skipped: {fr.error}", source="lost")
        else:
            got = intake.take(fr.image, fr.name, camera=fr.camera)
            if not got.ok:
                row = PoseRow(fr.name, None, False, status=f"skipped: {got.reason}", source="lost")
            else:
                if inflight is not None and fr.stamp >= inflight[0]:
                    _apply(cl, inflight[1], on_registration)
                    inflight = None
                t0 = time.perf_counter()
                out = cl.on_frame(got.gray, fr.stamp, got.camera, name=fr.name, intrinsics_known=got.known)
                row = _tracked_row(out, time.perf_counter() - t0)
                if out.job is not None and inflight is None and fr.stamp - last_start >= min_period:
                    last_start = fr.stamp
                    jr = cl.register(out.job)
                    due = fr.stamp + (jr.cpu_seconds if latency_s is None else float(latency_s))
                    if due <= fr.stamp:
                        _apply(cl, jr, on_registration)
                    else:
                        inflight = (due, jr)
        rows.append(row)
        if writer is not None:
            writer.write(row)
        if on_row is not None:
            on_row(row, out)
        level = logging.INFO if (i + 1) % 30 == 0 or i < 3 else logging.DEBUG
        log.log(level, "frame %d %s: %s (%s)", i + 1, fr.name, row.source, row.status)
    if inflight is not None:
        _apply(cl, inflight[1], on_registration)   # counted, though no frame is left to carry it to
    return rows


def _apply(cl, jr, on_registration) -> None:
    cl.apply(jr)
    log.debug("registration of %s (%s): %s %s", jr.job.name, jr.kind, jr.verdict, jr.reason)
    if on_registration is not None:
        on_registration(jr)


# ---------------------------------------------------------------- many recordings
def recording_name(path) -> str:
    """The output name of a recording: its folder's name, or a file's stem (x.mcap -> x)."""
    from pathlib import Path
    p = Path(path)
    return p.name if p.is_dir() else p.stem


def find_recordings(paths: list) -> list:
    """The rosbag2 recordings given: each path is a recording (a folder with metadata.yaml, or
    an .mcap / .db3 file) or a folder of recordings (its sub-folders with metadata.yaml and
    its .mcap files, sorted by name)."""
    from pathlib import Path

    from .io.files import InputError
    out = []
    for p in map(Path, paths):
        if p.is_file() or (p / "metadata.yaml").is_file():
            out.append(p)
        elif p.is_dir():
            found = sorted([q for q in p.iterdir() if q.is_dir() and (q / "metadata.yaml").is_file()]
                           + [q for q in p.iterdir() if q.is_file() and q.suffix in (".mcap", ".db3")])
            if not found:
                raise InputError(f"not a rosbag2 recording (no metadata.yaml in the folder) nor a folder of "
                                 f"recordings: {p}")
            out.extend(found)
        else:
            raise InputError(f"recording not found: {p}")
    names = [recording_name(p) for p in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"recordings with the same name would write the same poses file: {', '.join(dup)}")
    return out


def register_recording_task(cfg, bag: str, topic: str | None, cameras: dict | None, track: bool = False,
                            track_latency: float | None = None) -> list[PoseRow]:
    """One recording registered as a sequence with a Localizer of its own (a Ray task or an
    in-process call; the same rows as ``egoreg register --bag``, with ``track`` as ``--track``)."""
    from .io.bag import bag_frames
    localizer = Localizer(cfg)
    if track:
        return register_frames_tracked(localizer, bag_frames(bag, topic), intrinsics_lookup(cameras),
                                       latency_s=track_latency)
    return register_frames(localizer, bag_frames(bag, topic), intrinsics_lookup(cameras), sequence=True)


def register_recordings(cfg, bags: list, out_dir, executor, topic: str | None = None,
                        cameras: dict | None = None, overwrite: bool = False, track: bool = False,
                        track_latency: float | None = None) -> dict:
    """Register many recordings as tasks on ``executor`` (egoreg_ros.parallel); each one's
    poses go to ``out_dir/<name>.csv`` as soon as it is done (written whole, renamed into
    place). Returns name -> (registered, frames)."""
    import os
    from pathlib import Path

    from .io.files import InputError
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    targets = [out_dir / f"{recording_name(b)}.csv" for b in bags]
    if not overwrite:
        exists = [str(t) for t in targets if t.exists()]
        if exists:
            raise InputError(f"{', '.join(exists)} exist(s) (use --overwrite to replace)")
    log.info("registering %d recordings (%s)", len(bags), executor.describe())
    summary = {}
    jobs = [(cfg, str(b), topic, cameras, track, track_latency) for b in bags]
    for k, rows in executor.map_unordered(register_recording_task, jobs):
        tmp = targets[k].with_name(f".{targets[k].name}.tmp")
        with PoseLogWriter(tmp, overwrite=True) as w:
            for r in rows:
                w.write(r)
        os.replace(tmp, targets[k])
        n = sum(r.registered for r in rows)
        summary[recording_name(bags[k])] = (n, len(rows))
        log.info("%s: registered %d/%d frames -> %s", recording_name(bags[k]), n, len(rows), targets[k])
    return summary

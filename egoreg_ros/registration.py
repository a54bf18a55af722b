"""Offline registration of a stream of query frames (what ``egoreg register`` and the
benchmarks run): intrinsics per frame, the egocentric front end for sequences (pruning +
K+1 window), the Localizer, one poses.csv row per frame.
"""
from __future__ import annotations

import logging
import time
from dataclasses import replace
from typing import Callable, Iterable

from .geometry import CameraPose
from .localizer import Localizer, PoseResult
from .matchers import SequenceRequiredError
from .io.poses import PoseLogWriter, PoseRow
from .io.sources import Frame

log = logging.getLogger(__name__)


def guess_intrinsics(name: str, width: int, height: int) -> CameraPose:
    """A pinhole guess (focal 1.2 x the longer side, centred) for frames without calibration;
    PnP then estimates the focal length."""
    f = 1.2 * max(width, height)
    return CameraPose(name, width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def intrinsics_lookup(cameras: dict | None) -> Callable[[str], CameraPose | None] | None:
    """name -> intrinsics from a cameras file; a file with a single row (a calibrated rig)
    applies to every frame."""
    if cameras is None:
        return None
    if len(cameras) == 1:
        only = next(iter(cameras.values()))
        return lambda name: replace(only, name=name)
    return cameras.get


def register_frames(localizer: Localizer, frames: Iterable[Frame],
                    intrinsics: Callable[[str], CameraPose | None] | None = None,
                    sequence: bool = False, writer: PoseLogWriter | None = None,
                    on_row: Callable[[PoseRow, PoseResult | None], None] | None = None,
                    register_only: set[str] | None = None) -> list[PoseRow]:
    """Register every frame; returns the rows (also written to ``writer`` as they come).

    intrinsics: name -> intrinsics (``intrinsics_lookup``); None: the frame's own (a bag's
    CameraInfo) or a guess that PnP refines.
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
    rows = []
    n_ok = 0
    t_start = time.perf_counter()
    for i, fr in enumerate(frames):
        if register_only is not None and fr.name not in register_only:
            if frontend is not None:
                if fr.image is None:
                    frontend.reset()
                else:
                    frontend.push(fr.image, fr.stamp)
            continue
        row, res = _register_one(localizer, fr, intrinsics, frontend)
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


def _register_one(localizer: Localizer, fr: Frame, intrinsics, frontend) -> tuple[PoseRow, PoseResult | None]:
    if fr.image is None:
        log.warning("skipping frame %s: %s", fr.name, fr.error)
        if frontend is not None:
            frontend.reset()
        return PoseRow(fr.name, None, False, status=f"skipped: {fr.error}"), None
    h, w = fr.image.shape[:2]
    known = True
    if intrinsics is not None:
        cam = intrinsics(fr.name)
        if cam is None:
            return PoseRow(fr.name, None, False, status="skipped: no intrinsics for this frame in the cameras file"), None
    elif fr.camera is not None:
        cam = fr.camera
    else:
        cam, known = guess_intrinsics(fr.name, w, h), False
    if (cam.width, cam.height) != (w, h):
        return PoseRow(fr.name, None, False, status=f"skipped: image is {w}x{h}, intrinsics are for "
                                                    f"{cam.width}x{cam.height}"), None
    window = None
    if frontend is not None:
        state = frontend.push(fr.image, fr.stamp)
        if not state.keep:
            return PoseRow(fr.name, cam, False, status=f"pruned: {state.decision.reason}"), None
        if localizer.needs_tracks:
            window = state.snapshot
    res = localizer.localize(fr.image, cam, window=window, name=fr.name, intrinsics_known=known)
    if not res.success:
        return PoseRow(fr.name, cam, False, res.num_inliers, res.time_s, None, res.num_matches,
                       f"failed: {res.reason}"), res
    est_cam = (res.camera or cam).with_pose(res.qvec, res.tvec)
    return PoseRow(fr.name, est_cam, True, res.num_inliers, res.time_s, res.covariance, res.num_matches, "ok"), res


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
                raise InputError(f"{p}: neither a rosbag2 recording nor a folder of recordings")
            out.extend(found)
        else:
            raise InputError(f"recording not found: {p}")
    names = [recording_name(p) for p in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"recordings with the same name would write the same poses file: {', '.join(dup)}")
    return out


def register_recording_task(cfg, bag: str, topic: str | None, cameras: dict | None) -> list[PoseRow]:
    """One recording registered as a sequence with a Localizer of its own (a Ray task or an
    in-process call; the same rows as ``egoreg register --bag``)."""
    from .io.sources import bag_frames
    localizer = Localizer(cfg)
    return register_frames(localizer, bag_frames(bag, topic), intrinsics_lookup(cameras), sequence=True)


def register_recordings(cfg, bags: list, out_dir, executor, topic: str | None = None,
                        cameras: dict | None = None, overwrite: bool = False) -> dict:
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
    jobs = [(cfg, str(b), topic, cameras) for b in bags]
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

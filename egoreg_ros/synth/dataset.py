"""Writing the synthetic data set: photos, egocentric sequences, ground truth and labels.

Layout (the registration/ and video/ folders of the shared data use the same one)::

    DIR/scene.json                         provenance: version, seed, options, planes, lights
    DIR/images/photo_0000.jpg ...          daytime photo collection (mapping)
    DIR/images_night/photo_0000.jpg ...    the same views at night
    DIR/cameras.csv                        GT of the photos (egoreg_ros.geometry format)
    DIR/sequences/<name>/images/000000.png ...        30 Hz egocentric frames by day
    DIR/sequences/<name>/images_night/000000.png ...  the same trajectory at night
    DIR/sequences/<name>/cameras.csv                  GT per frame (pose at mid-exposure)
    DIR/sequences/<name>/labels.csv        name,unstable,angular_speed_deg_s,blur_px,landmark_fraction

Labels, from the ground-truth motion only: ``angular_speed_deg_s`` is the head's
instantaneous angular speed at mid-exposure; ``blur_px`` is the largest image-space path
length, over a grid of image points (every 4th pixel), of the scene point seen there
at mid-exposure, while the shutter is open (``MotionParams.exposure_time_s``, the same by
day and by night); ``unstable`` is 1 when ``blur_px > MotionParams.unstable_blur_px``
(8 px by default): such a frame is smeared beyond the scale of the finest local
features (``egoreg bench synth --blur-curve`` measures SIFT matches against blur_px).
``landmark_fraction`` is the fraction of the frame (at mid-exposure) covered by the
landmark's facades (not ground, not sky): after a head turn the wearer may look away from
the landmark, and such a frame cannot be registered whatever the matcher.
Frames with motion blur are the average of sub-frame images about ``subframe_step_px``
apart (at most ``max_subframes``; see :meth:`Renderer.render_blurred`); steady walking
gives a few pixels, fast head turns tens.

Deterministic: every random draw comes from a numpy Generator seeded by (seed, stream,
index...), nothing depends on time or on the order work is done in.
"""
from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import shutil
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..geometry import CameraPose
from ..io.cameras import write_cameras_csv
from ..io.files import InputError, atomic_write_text
from ..io.labels import FrameLabel, write_labels_csv
from . import params as P
from .render import Renderer, develop
from .scene import build_scene
from .trajectory import head_trajectory, photo_cameras

log = logging.getLogger(__name__)

# seed streams
_SCENE, _PHOTOS, _PHOTO_NOISE, _SEQ, _SEQ_NOISE = range(5)
BLUR_GRID_STEP = 4         # image points every this many pixels for blur_px
BLUR_TIME_STEPS = 8        # exposure split into this many segments for the path length


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *map(int, stream)])


def sequence_name(index: int) -> str:
    return f"walk_{chr(ord('a') + index)}" if index < 26 else f"walk_{index:03d}"


def unstable_rule(motion: P.MotionParams) -> str:
    return (f"unstable = 1 if blur_px > {motion.unstable_blur_px:g}, where blur_px is the largest "
            f"image-space path length (pixels, over a grid of every {BLUR_GRID_STEP}th pixel) of the "
            f"scene point seen at mid-exposure during the {motion.exposure_time_s * 1000:.1f} ms exposure, "
            f"from the ground-truth trajectory")


# ---------------------------------------------------------------- labels from GT motion
def image_motion(renderer: Renderer, cam: CameraPose, exposure_cams: list) -> tuple[float, float]:
    """(blur_px, max displacement from the mid-exposure position) of the frame ``cam``.

    The scene point of every grid pixel at mid-exposure (depth from a ray cast; sky points
    at infinity) is projected with each of ``exposure_cams`` (the poses at successive
    instants of the exposure); its path length is summed."""
    s = 1.0 / BLUR_GRID_STEP
    coarse = cam.scaled(s)
    depth = renderer.depth(coarse).ravel().astype(np.float64)
    xs, ys = np.meshgrid(np.arange(coarse.width), np.arange(coarse.height))
    x = (xs.ravel() + 0.5) / s - 0.5
    y = (ys.ravel() + 0.5) / s - 0.5
    rays = (cam.R.T @ np.linalg.inv(cam.K) @ np.stack([x, y, np.ones_like(x)])).T   # unit camera depth
    finite = np.isfinite(depth)
    X = cam.center + np.where(finite, depth, 0.0)[:, None] * rays
    prev = None
    path = np.zeros(len(x))
    disp = np.zeros(len(x))
    ok = np.ones(len(x), bool)
    ref = np.stack([x, y], 1)
    for cj in exposure_cams:
        Xc = np.where(finite[:, None], (X @ cj.R.T) + cj.tvec, rays @ cj.R.T)
        ok &= Xc[:, 2] > 1e-3
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([cj.fx * Xc[:, 0] / Xc[:, 2] + cj.cx, cj.fy * Xc[:, 1] / Xc[:, 2] + cj.cy], 1)
        if prev is not None:
            path += np.linalg.norm(uv - prev, axis=1)
        disp = np.maximum(disp, np.linalg.norm(uv - ref, axis=1))
        prev = uv
    if not ok.any():
        return 0.0, 0.0
    return float(path[ok].max()), float(disp[ok].max())


# ---------------------------------------------------------------- jobs (run in worker processes)
@dataclass
class _Sequence:
    name: str
    folder: Path
    traj: object
    exposure_day: float
    exposure_night: float
    intrinsics: tuple       # width, height, fx, fy, cx, cy


@dataclass
class _Jobs:
    """Everything a job needs; workers inherit it by fork (the textures are not copied)."""
    root: Path
    opts: P.SynthOptions
    renderer: Renderer
    photos: list
    sequences: list
    photo_times: list | None = None    # the site: time-of-day index of each photo


_JOBS: _Jobs | None = None


def _write_image(path: Path, img: np.ndarray, jpeg_quality: int | None = None) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if jpeg_quality else []
    ok, buf = cv2.imencode(path.suffix, img, params)
    if not ok:
        raise RuntimeError(f"cannot encode {path}")
    path.write_bytes(buf.tobytes())


def _exposure(rng, look: P.SensorLook) -> float:
    return float(look.exposure * math.exp(rng.normal(0.0, look.exposure_jitter)))


def _photo_job(i: int) -> None:
    J = _JOBS
    cam = J.photos[i]
    day_index = None if J.photo_times is None else J.photo_times[i]
    r = J.renderer.render(cam, day_index)
    rng = _rng(J.opts.seed, _PHOTO_NOISE, i)
    q = J.opts.photo.jpeg_quality
    exp_day = _exposure(rng, P.DAY)
    if day_index is not None:
        exp_day *= J.opts.site.times_of_day[day_index].exposure_factor
    _write_image(J.root / "images" / cam.name, develop(r.day, P.DAY, exp_day, rng), q)
    _write_image(J.root / "images_night" / cam.name, develop(r.night, P.NIGHT, _exposure(rng, P.NIGHT), rng), q)


def _frame_job(j: int, i: int) -> tuple[CameraPose, FrameLabel]:
    """Render frame i of sequence j by day and night; return its GT camera and label row."""
    J = _JOBS
    seq = J.sequences[j]
    m = J.opts.motion
    fname = f"{i:06d}.png"
    t = (i + 0.5) / m.fps                      # mid-exposure time of frame i
    instants = t + (np.arange(BLUR_TIME_STEPS + 1) / BLUR_TIME_STEPS - 0.5) * m.exposure_time_s
    cam = seq.traj.cameras([t], *seq.intrinsics)[0]
    cam.name = fname
    blur, disp = image_motion(J.renderer, cam, seq.traj.cameras(instants, *seq.intrinsics))
    n_sub = int(min(m.max_subframes, max(1, math.ceil(blur / m.subframe_step_px))))
    if n_sub == 1:
        r = J.renderer.render(cam)
    else:
        subs = seq.traj.cameras(t + ((np.arange(n_sub) + 0.5) / n_sub - 0.5) * m.exposure_time_s, *seq.intrinsics)
        r = J.renderer.render_blurred(cam, subs, pad_px=int(math.ceil(disp)) + 3)
    rng = _rng(J.opts.seed, _SEQ_NOISE, j, i)
    _write_image(seq.folder / "images" / fname, develop(r.day, P.DAY, seq.exposure_day, rng))
    _write_image(seq.folder / "images_night" / fname, develop(r.night, P.NIGHT, seq.exposure_night, rng))
    speed = seq.traj.angular_speed_deg_s(t)
    frac = landmark_fraction(J.renderer, cam)
    return cam, FrameLabel(fname, int(blur > m.unstable_blur_px), speed, blur, frac)


def landmark_fraction(renderer: Renderer, cam: CameraPose, scale: float = 1 / 16) -> float:
    """Fraction of the view covered by the landmark's facades (the last plane is the ground),
    from a ``scale`` (1/16) ray cast."""
    idx = renderer.geometry(cam.scaled(scale))[1]
    ground = len(renderer.scene.planes) - 1
    return float(((idx >= 0) & (idx != ground)).mean())


def _run_job(job: tuple):
    return _photo_job(job[1]) if job[0] == "photo" else _frame_job(job[1], job[2])


def _run_all(jobs: list, workers: int):
    """Results of every job, in order (a fork pool of ``workers`` processes, or in-process).

    OpenCV's thread pool does not survive fork (a child touching it can hang), so it is
    stopped before forking (one thread per process, one process per core) and restored.
    Forking while other Python threads run (a ROS executor, say) could copy a held lock
    into the children: then the jobs run in-process instead. Native threads that Python does
    not see (a DDS participant, OpenMP) can still make a forked worker die; the pool then
    reports itself broken (a multiprocessing.Pool would wait forever for the lost job) and the
    remaining jobs run in-process, with a warning. The output is the same either way."""
    done = 0
    if workers > 1 and "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
                for result in pool.map(_run_job, jobs, chunksize=1):
                    yield result
                    done += 1
        except BrokenProcessPool as exc:
            log.warning("a rendering process died (%s); rendering the remaining %d job(s) in this process",
                        exc, len(jobs) - done)
        finally:
            cv2.setNumThreads(threads)
    yield from map(_run_job, jobs[done:])


# ---------------------------------------------------------------- the data set
def _plan_sequence(root: Path, opts: P.SynthOptions, scene, index: int) -> _Sequence:
    m = opts.motion
    rng = _rng(opts.seed, _SEQ, index)
    traj = head_trajectory(rng, scene, index, opts.frames / m.fps, m)
    if len(traj.turns) < m.turns_per_sequence[0]:
        log.warning("%s: %d frames leave room for %d of the %d fast head turn(s) asked for",
                    sequence_name(index), opts.frames, len(traj.turns), m.turns_per_sequence[0])
    exp_day, exp_night = _exposure(rng, P.DAY), _exposure(rng, P.NIGHT)
    f = m.focal_factor * opts.width
    intr = (opts.width, opts.height, f, f, (opts.width - 1) / 2, (opts.height - 1) / 2)
    name = sequence_name(index)
    return _Sequence(name, root / "sequences" / name, traj, exp_day, exp_night, intr)


def _build(root: Path, opts: P.SynthOptions, workers: int) -> None:
    global _JOBS
    t0 = time.perf_counter()
    times = None
    if opts.site is None:
        scene = build_scene(_rng(opts.seed, _SCENE), opts.texture_scale, P.DAY, P.NIGHT)
    else:
        from .site import build_site_scene
        scene = build_site_scene(opts.seed, opts.texture_scale, P.DAY, P.NIGHT, opts.site, workers)
    log.info("scene built (%.1f s)", time.perf_counter() - t0)
    renderer = Renderer(scene, P.DAY, P.NIGHT)
    if opts.site is None:
        photos = photo_cameras(_rng(opts.seed, _PHOTOS), scene, opts.photos, opts.photo_sizes, opts.photo,
                               lambda cam: landmark_fraction(renderer, cam))
    else:
        from .site import site_photo_cameras
        photos, times = site_photo_cameras(_rng(opts.seed, _PHOTOS), scene, opts.photos, opts.photo_sizes,
                                           opts.site, lambda cam: landmark_fraction(renderer, cam, 1 / 32))
        log.info("placed %d photos (%.1f s)", len(photos), time.perf_counter() - t0)
    sequences = [_plan_sequence(root, opts, scene, j) for j in range(opts.sequences)]
    for d in ["images", "images_night"] + [f"sequences/{s.name}/{k}" for s in sequences
                                           for k in ("images", "images_night")]:
        (root / d).mkdir(parents=True)
    jobs = [("photo", i) for i in range(len(photos))]
    jobs += [("frame", j, i) for j in range(len(sequences)) for i in range(opts.frames)]
    _JOBS = _Jobs(root, opts, renderer, photos, sequences, times)
    rows = {j: [] for j in range(len(sequences))}
    cams = {j: [] for j in range(len(sequences))}
    t1 = time.perf_counter()
    try:
        for k, (job, result) in enumerate(zip(jobs, _run_all(jobs, workers)), start=1):
            if job[0] == "frame":
                cams[job[1]].append(result[0])
                rows[job[1]].append(result[1])
            if k == len(photos) or k % 50 == 0 or k == len(jobs):
                log.info("rendered %d/%d images (%d photos, then %d sequence frames) (%.1f s)",
                         k, len(jobs), len(photos), len(jobs) - len(photos), time.perf_counter() - t1)
    finally:
        _JOBS = None
    write_cameras_csv(root / "cameras.csv", photos)
    seq_info = []
    for j, seq in enumerate(sequences):
        write_cameras_csv(seq.folder / "cameras.csv", cams[j])
        write_labels_csv(seq.folder / "labels.csv", rows[j])
        n_unstable = sum(r.unstable for r in rows[j])
        log.info("%s: %d frames, %d unstable, %d fast head turns", seq.name, len(rows[j]), n_unstable,
                 len(seq.traj.turns))
        seq_info.append({"name": seq.name, "frames": opts.frames, "fps": opts.motion.fps,
                         "unstable_frames": n_unstable, "exposure_day": seq.exposure_day,
                         "exposure_night": seq.exposure_night,
                         "intrinsics": dict(zip(("width", "height", "fx", "fy", "cx", "cy"), seq.intrinsics)),
                         "trajectory": seq.traj.describe()})
    info = {
        "generator": "egoreg_ros.synth", "version": P.GENERATOR_VERSION, "seed": opts.seed,
        "options": opts.to_dict(), "day": asdict(P.DAY), "night": asdict(P.NIGHT),
        "unstable_rule": unstable_rule(opts.motion),
        "photos": {"count": len(photos), "names": [c.name for c in photos]},
        **({} if times is None else {"photo_time_of_day": [opts.site.times_of_day[t].name for t in times],
                                     "buildings": [asdict(b) for b in scene.buildings]}),
        "sequences": seq_info, **scene.describe(),
    }
    atomic_write_text(root / "scene.json", json.dumps(info, indent=1) + "\n")
    log.info("data set written (%.1f s)", time.perf_counter() - t0)


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def generate(out_dir, seed: int = 0, preset: str = "default", overwrite: bool = False,
             workers: int | None = None, **options) -> Path:
    """Write the synthetic data set to ``out_dir`` and return its path.

    ``preset``: "default" (36 photos, 2 sequences of 120 frames at 640x480) or "small"
    (tests: a few seconds). ``options`` override fields of :class:`SynthOptions`
    (photos, frames, sequences, width, height, texture_scale...). The data set is built in
    a temporary folder beside ``out_dir`` and renamed into place; an existing non-empty
    ``out_dir`` is an error unless ``overwrite``. ``workers``: rendering processes (default:
    up to 2); the output does not depend on it.
    """
    try:
        opts = P.make_options(preset, seed=seed, **options)
    except (TypeError, ValueError) as exc:
        raise InputError(str(exc)) from None
    out = Path(out_dir).expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise InputError(f"output exists and is not a folder: {out}")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"output folder is not empty: {out} (use --overwrite to replace it)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    except OSError as exc:
        raise InputError(f"cannot create the output folder beside {out}: {exc.strerror or exc}") from None
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)                 # mkdtemp makes it private (0700)
        _build(tmp, opts, default_workers() if workers is None else max(1, int(workers)))
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out

"""Writing the synthetic data set: photos, egocentric sequences, ground truth and labels.

Layout (the registration/ and video/ folders of the shared data use the same one)::

    DIR/scene.json                         provenance: version, seed, options, planes, lights
    DIR/images/photo_0000.jpg ...          daytime photo collection (mapping)
    DIR/images_night/photo_0000.jpg ...    the same views at night
    DIR/cameras.csv                        GT of the photos (egoreg_ros.cameras format)
    DIR/sequences/<name>/images/000000.png ...        30 Hz egocentric frames by day
    DIR/sequences/<name>/images_night/000000.png ...  the same trajectory at night
    DIR/sequences/<name>/cameras.csv                  GT per frame (pose at mid-exposure)
    DIR/sequences/<name>/labels.csv        name,unstable,angular_speed_deg_s,blur_px

Labels, from the ground-truth motion only: ``angular_speed_deg_s`` is the head's
instantaneous angular speed at mid-exposure; ``blur_px`` is the largest image-space path
length, over a grid of image points (every 4th pixel), of the scene point seen there
at mid-exposure, while the shutter is open (``MotionParams.exposure_time_s``, the same by
day and by night); ``unstable`` is 1 when ``blur_px > MotionParams.unstable_blur_px``
(8 px by default): such a frame is smeared beyond the scale of the finest local
features. Frames with motion blur are the average of sub-frame images spaced at most
``subframe_step_px`` apart (see :meth:`Renderer.render_blurred`).

Deterministic: every random draw comes from a numpy Generator seeded by (seed, stream,
index...), nothing depends on time or on the order work is done in.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from ..cameras import write_cameras_csv
from ..io_utils import InputError, atomic_write_text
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
def image_motion(renderer: Renderer, cam_at, t_mid: float, exposure_s: float) -> tuple[float, float]:
    """(blur_px, max displacement from the mid-exposure position) for the frame at ``t_mid``.

    ``cam_at(t)`` gives the CameraPose at time t. The scene point of every grid pixel at
    mid-exposure (depth from a ray cast; sky points at infinity) is projected at
    ``BLUR_TIME_STEPS + 1`` instants of the exposure; its path length is summed."""
    cam = cam_at(t_mid)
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
    for j in range(BLUR_TIME_STEPS + 1):
        cj = cam_at(t_mid + (j / BLUR_TIME_STEPS - 0.5) * exposure_s)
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


# ---------------------------------------------------------------- writing
def _write_image(path: Path, img: np.ndarray, jpeg_quality: int | None = None) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if jpeg_quality else []
    ok, buf = cv2.imencode(path.suffix, img, params)
    if not ok:
        raise RuntimeError(f"cannot encode {path}")
    path.write_bytes(buf.tobytes())


def _exposure(rng, look: P.SensorLook) -> float:
    return float(look.exposure * math.exp(rng.normal(0.0, look.exposure_jitter)))


def _write_photos(root: Path, renderer: Renderer, opts: P.SynthOptions, scene) -> list:
    def building_fraction(cam):
        idx = renderer.geometry(cam.scaled(1 / 16))[1]
        ground = len(scene.planes) - 1
        return float(((idx >= 0) & (idx != ground)).mean())

    cams = photo_cameras(_rng(opts.seed, _PHOTOS), scene, opts.photos, opts.photo_sizes, opts.photo,
                         building_fraction)
    (root / "images").mkdir()
    (root / "images_night").mkdir()
    t0 = time.perf_counter()
    for i, cam in enumerate(cams):
        r = renderer.render(cam)
        rng = _rng(opts.seed, _PHOTO_NOISE, i)
        _write_image(root / "images" / cam.name, develop(r.day, P.DAY, _exposure(rng, P.DAY), rng),
                     opts.photo.jpeg_quality)
        _write_image(root / "images_night" / cam.name, develop(r.night, P.NIGHT, _exposure(rng, P.NIGHT), rng),
                     opts.photo.jpeg_quality)
        if (i + 1) % 10 == 0 or i + 1 == len(cams):
            log.info("photos: %d/%d rendered (%.1f s)", i + 1, len(cams), time.perf_counter() - t0)
    write_cameras_csv(root / "cameras.csv", cams)
    return cams


def _write_sequence(root: Path, renderer: Renderer, opts: P.SynthOptions, scene, index: int) -> dict:
    m = opts.motion
    name = sequence_name(index)
    seq = root / "sequences" / name
    (seq / "images").mkdir(parents=True)
    (seq / "images_night").mkdir()
    rng = _rng(opts.seed, _SEQ, index)
    duration = opts.frames / m.fps
    traj = head_trajectory(rng, scene, index, duration, m)
    exp_day, exp_night = _exposure(rng, P.DAY), _exposure(rng, P.NIGHT)
    W, H = opts.width, opts.height
    f = m.focal_factor * W
    intr = (W, H, f, f, (W - 1) / 2, (H - 1) / 2)

    def cam_at(t, frame_name="x"):
        return traj.camera(frame_name, t, *intr)

    cams, label_rows, n_blurred = [], ["name,unstable,angular_speed_deg_s,blur_px"], 0
    t0 = time.perf_counter()
    for i in range(opts.frames):
        fname = f"{i:06d}.png"
        t = (i + 0.5) / m.fps           # mid-exposure time of frame i
        cam = cam_at(t, fname)
        blur, disp = image_motion(renderer, cam_at, t, m.exposure_time_s)
        n_sub = int(min(m.max_subframes, max(1, math.ceil(blur / m.subframe_step_px))))
        if n_sub == 1:
            r = renderer.render(cam)
        else:
            n_blurred += 1
            subs = [cam_at(t + ((k + 0.5) / n_sub - 0.5) * m.exposure_time_s) for k in range(n_sub)]
            r = renderer.render_blurred(cam, subs, pad_px=int(math.ceil(disp)) + 3)
        nrng = _rng(opts.seed, _SEQ_NOISE, index, i)
        _write_image(seq / "images" / fname, develop(r.day, P.DAY, exp_day, nrng))
        _write_image(seq / "images_night" / fname, develop(r.night, P.NIGHT, exp_night, nrng))
        cams.append(cam)
        speed = traj.angular_speed_deg_s(t)
        label_rows.append(f"{fname},{int(blur > m.unstable_blur_px)},{speed:.3f},{blur:.3f}")
        if (i + 1) % 50 == 0 or i + 1 == opts.frames:
            log.info("%s: %d/%d frames (%.1f s)", name, i + 1, opts.frames, time.perf_counter() - t0)
    write_cameras_csv(seq / "cameras.csv", cams)
    atomic_write_text(seq / "labels.csv", "\n".join(label_rows) + "\n")
    n_unstable = sum(int(r.split(",")[1]) for r in label_rows[1:])
    log.info("%s: %d unstable frames, %d with motion blur, %d head turns", name, n_unstable, n_blurred,
             len(traj.turns))
    return {"name": name, "frames": opts.frames, "fps": m.fps, "unstable_frames": n_unstable,
            "exposure_day": exp_day, "exposure_night": exp_night,
            "intrinsics": dict(zip(("width", "height", "fx", "fy", "cx", "cy"), intr)),
            "trajectory": traj.describe()}


def _build(root: Path, opts: P.SynthOptions) -> None:
    t0 = time.perf_counter()
    scene = build_scene(_rng(opts.seed, _SCENE), opts.texture_scale, P.DAY, P.NIGHT)
    log.info("scene built (%.1f s)", time.perf_counter() - t0)
    renderer = Renderer(scene, P.DAY, P.NIGHT)
    cams = _write_photos(root, renderer, opts, scene)
    sequences = [_write_sequence(root, renderer, opts, scene, j) for j in range(opts.sequences)]
    info = {
        "generator": "egoreg_ros.synth", "version": P.GENERATOR_VERSION, "seed": opts.seed,
        "options": opts.to_dict(), "day": asdict(P.DAY), "night": asdict(P.NIGHT),
        "unstable_rule": unstable_rule(opts.motion),
        "photos": {"count": len(cams), "names": [c.name for c in cams]},
        "sequences": sequences, **scene.describe(),
    }
    atomic_write_text(root / "scene.json", json.dumps(info, indent=1) + "\n")
    log.info("data set written (%.1f s)", time.perf_counter() - t0)


def generate(out_dir, seed: int = 0, preset: str = "default", overwrite: bool = False, **options) -> Path:
    """Write the synthetic data set to ``out_dir`` and return its path.

    ``preset``: "default" (36 photos, 2 sequences of 150 frames at 640x480) or "small"
    (tests: a few seconds). ``options`` override fields of :class:`SynthOptions`
    (photos, frames, sequences, width, height, texture_scale...). The data set is built in
    a temporary folder beside ``out_dir`` and renamed into place; an existing non-empty
    ``out_dir`` is an error unless ``overwrite``.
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
        _build(tmp, opts)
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

"""A second, lightweight renderer: labelled head-motion sequences in a textured street.

Where ``egoreg synth`` renders the landmark (:mod:`egoreg_ros.synth.dataset`), this renders a
cheap scene whose camera motion is given exactly (a chosen yaw-rate profile, standing, walking
or riding), for the front-end tests and ``egoreg pruning make-training-data``. Its labels
follow the same rule as ``egoreg synth`` (``blur_px`` above
``MotionParams.unstable_blur_px``), so data from either trains the same classifier.

A head-mounted pinhole camera in a street: two textured walls, a textured ground plane and,
above the walls, a 360-degree cylindrical panorama at infinity as the sky. Textures are a
real photograph (mirror-tiled for the panorama: its seams are mirror lines) or procedural.
Every frame is an exact ray-cast view (``cv2.remap``) and its motion is known. The camera
stands, walks (0.8-2 m/s) or rides (4-15 m/s) along the street, looking ahead; the head
motion on top is a chain of segments: steady (slow pan with jitter), fast head turn (sin^2
speed profile, 100-350 deg/s peak) and walking shake (oscillating pitch/yaw). Motion blur is
rendered physically: a frame is the mean of sub-frame views over its exposure time
(log-uniform in 1/1000..1/50 s per sequence). Each frame is labelled by construction:

* ``angular_speed_deg_s``: rotation angle from the previous frame x frame rate (30 Hz);
* ``blur_px``: the largest (over a grid of the frame) image path a scene point sweeps during
  the exposure, as ``egoreg synth`` defines it;
* ``unstable`` = 1 when blur_px > :data:`UNSTABLE_BLUR_PX` (``egoreg synth``'s threshold).

So a sharp frame of a fast ride (parallax flow, little rotation) is stable, a fast head
turn is not. ``images_night/`` holds the same frames darkened with sensor noise (same
labels). Output layout, as ``egoreg synth`` writes it: ``<seq>/images/``, ``images_night/``,
``cameras.csv`` (world-to-camera poses) and ``labels.csv``. Deterministic for a given seed
and source image.
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..geometry import CameraPose, rotmat_to_quat
from ..io.cameras import write_cameras_csv
from ..io.images import read_gray
from ..io.labels import FrameLabel, write_labels_csv
from .params import MotionParams

FPS = 30.0
UNSTABLE_BLUR_PX = MotionParams().unstable_blur_px   # one rule for every generator
SUBSTEPS_PER_FRAME = 16  # motion is integrated at 480 Hz


# ---------------------------------------------------------------- textures
def procedural_texture(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A structured 8-bit texture: multi-scale value noise plus random rectangles, discs and
    lines (corners and edges for the flow and for KLT)."""
    img = np.zeros((height, width), np.float32)
    for cell, amp in ((256, 0.35), (64, 0.25), (16, 0.2), (4, 0.12)):
        small = rng.random((max(2, height // cell + 2), max(2, width // cell + 2))).astype(np.float32)
        img += amp * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    img = (img - img.min()) / max(float(np.ptp(img)), 1e-6) * 160 + 40
    n_shapes = int(height * width / 6000)
    for _ in range(n_shapes):
        kind = rng.integers(3)
        c = (int(rng.integers(width)), int(rng.integers(height)))
        val = float(rng.integers(0, 256))
        if kind == 0:
            s = rng.integers(6, 60, size=2)
            cv2.rectangle(img, c, (c[0] + int(s[0]), c[1] + int(s[1])), val, -1)
        elif kind == 1:
            cv2.circle(img, c, int(rng.integers(4, 40)), val, -1)
        else:
            d = rng.integers(-80, 80, size=2)
            cv2.line(img, c, (c[0] + int(d[0]), c[1] + int(d[1])), val, int(rng.integers(1, 5)))
    return np.clip(img, 0, 255).astype(np.uint8)


def cylinder_panorama(tile: np.ndarray) -> np.ndarray:
    """A 360-degree strip from one image: [tile | mirrored] x 2 across, extended up
    and down by mirrored halves so the camera may pitch (the tile itself at mid-height)."""
    pair = np.concatenate([tile, tile[:, ::-1]], axis=1)
    strip = np.concatenate([pair, pair], axis=1)
    h2 = strip.shape[0] // 2
    return np.ascontiguousarray(np.concatenate([strip[:h2][::-1], strip, strip[h2:][::-1]], axis=0))


# ---------------------------------------------------------------- head motion
def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def camera_to_world(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R_cw = Ry(yaw) Rx(pitch) Rz(roll): yaw turns about the vertical (image y) axis."""
    return _rot("y", yaw) @ _rot("x", pitch) @ _rot("z", roll)


def head_motion(n_frames: int, rng: np.random.Generator, max_pitch_deg: float = 15.0) -> np.ndarray:
    """(n_frames * SUBSTEPS_PER_FRAME + 1, 3) yaw, pitch, roll (radians) at sub-frame rate."""
    dt = 1.0 / (FPS * SUBSTEPS_PER_FRAME)
    n = n_frames * SUBSTEPS_PER_FRAME + 1
    rates = np.zeros((n, 3))  # deg/s
    t = 0
    first = True
    while t < n:
        kind = "steady" if first else rng.choice(["steady", "turn", "shake"], p=[0.4, 0.35, 0.25])
        first = False
        if kind == "steady":
            m = int(rng.uniform(0.5, 1.5) / dt)
            base = np.array([rng.uniform(-20, 20), rng.uniform(-5, 5), 0.0])
            jitter = _smooth_noise(m, rng, 3.0, dt)
            seg = base + jitter
        elif kind == "turn":
            m = int(rng.uniform(0.25, 0.7) / dt)
            peak = rng.uniform(100, 350) * rng.choice([-1, 1])
            prof = np.sin(np.linspace(0, np.pi, m)) ** 2
            seg = np.stack([peak * prof, rng.uniform(-0.3, 0.3) * peak * prof,
                            rng.uniform(-0.1, 0.1) * peak * prof], axis=1)
            seg += _smooth_noise(m, rng, 3.0, dt)
        else:  # walking shake
            m = int(rng.uniform(0.5, 1.5) / dt)
            tt = np.arange(m) * dt
            freq, amp = rng.uniform(2.0, 4.0), rng.uniform(40, 120)
            ph = rng.uniform(0, 2 * np.pi)
            seg = np.stack([0.4 * amp * np.sin(np.pi * freq * tt + ph),
                            amp * np.sin(2 * np.pi * freq * tt),
                            0.2 * amp * np.sin(2 * np.pi * freq * tt)], axis=1)
            seg += np.array([rng.uniform(-10, 10), 0.0, 0.0])
        rates[t:t + m] = seg[:n - t]
        t += m
    angles = np.cumsum(np.radians(rates) * dt, axis=0)
    angles -= angles[0]
    # keep the pitch inside the panorama: fold it back at the limit
    lim = math.radians(max_pitch_deg)
    angles[:, 1] = lim * (2 / np.pi) * np.arcsin(np.sin(angles[:, 1] * np.pi / (2 * lim)))
    angles[:, 2] = np.clip(angles[:, 2], -math.radians(10), math.radians(10))
    return angles


def _smooth_noise(m: int, rng: np.random.Generator, amp: float, dt: float) -> np.ndarray:
    knots = max(2, int(m * dt * 4) + 2)
    k = rng.normal(0, amp, size=(knots, 3))
    x = np.linspace(0, knots - 1, m)
    return np.stack([np.interp(x, np.arange(knots), k[:, i]) for i in range(3)], axis=1)


# ---------------------------------------------------------------- rendering
def travel_speed(n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """(n_frames * SUBSTEPS_PER_FRAME + 1,) forward speed (m/s) at sub-frame rate: segments of
    standing, walking (0.8-2 m/s) and riding (4-15 m/s), with 0.3 s ramps between them."""
    dt = 1.0 / (FPS * SUBSTEPS_PER_FRAME)
    n = n_frames * SUBSTEPS_PER_FRAME + 1
    v = np.zeros(n)
    t = 0
    while t < n:
        m = int(rng.uniform(1.0, 3.0) / dt)
        kind = rng.choice(["stand", "walk", "ride"], p=[0.35, 0.35, 0.3])
        v[t:t + m] = 0.0 if kind == "stand" else rng.uniform(0.8, 2.0) if kind == "walk" else rng.uniform(4, 15)
        t += m
    k = int(0.3 / dt)
    return np.convolve(np.pad(v, (k // 2, k - k // 2 - 1), mode="edge"), np.ones(k) / k, mode="valid")


class StreetCamera:
    """Views of a street from a pinhole camera: two textured walls at x = +-half_width, a
    textured ground plane ``cam_height`` below the start position (y points down), and beyond
    the walls' top the cylindrical panorama at infinity. A very wide street is a plaza, and a
    standing camera sees (nearly) pure rotation."""

    def __init__(self, wall: np.ndarray, ground: np.ndarray, sky: np.ndarray, width: int,
                 height: int, focal: float, half_width: float, cam_height: float,
                 wall_height: float, px_per_m: float):
        self.wall, self.ground, self.sky = wall, ground, sky
        self.width, self.height, self.focal = width, height, focal
        self.half_width, self.cam_height, self.wall_height = half_width, cam_height, wall_height
        self.px_per_m = px_per_m
        self.f_cyl = sky.shape[1] / (2 * np.pi)
        self.sky_cy = (sky.shape[0] - 1) / 2.0
        u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
        self.rays = (np.stack([(u - (width - 1) / 2) / focal, (v - (height - 1) / 2) / focal,
                               np.ones_like(u)], axis=-1).reshape(-1, 3))
        self._ray_xyz = tuple(np.ascontiguousarray(self.rays[:, i].reshape(height, width)) for i in range(3))
        sy, sx = np.linspace(0, height - 1, 9).round().astype(int), np.linspace(0, width - 1, 9).round().astype(int)
        self.samples = self.rays.reshape(height, width, 3)[sy][:, sx].reshape(-1, 3).astype(np.float64)

    def _hit(self, dx, dy, dz, pos):
        """Ray parameter of the first surface hit (inf: sky) and which surface (0 wall, 1 ground, 2 sky)."""
        inf = np.float32(np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            wall_x = np.where(dx > 0, self.half_width, -self.half_width)
            t_wall = np.where(np.abs(dx) > 1e-9, (wall_x - pos[0]) / dx, inf)
            y_wall = pos[1] + t_wall * dy
            t_wall = np.where((t_wall > 0) & (y_wall >= self.cam_height - self.wall_height), t_wall, inf)
            t_ground = np.where(dy > 1e-9, (self.cam_height - pos[1]) / dy, inf)
        t = np.minimum(t_wall, t_ground)
        kind = np.where(np.isinf(t), 2, np.where(t_ground < t_wall, 1, 0))
        return t, kind

    def view(self, R_cw: np.ndarray, pos: np.ndarray) -> np.ndarray:
        rx, ry, rz = self._ray_xyz
        R = R_cw.astype(np.float32)
        # world direction d = R_cw ray, written out (numpy's (N,3)@(3,3) float32 is slow here)
        dx = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
        dy = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
        dz = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
        pos = np.asarray(pos, dtype=np.float32)
        t, kind = self._hit(dx, dy, dz, pos)
        t = np.where(np.isinf(t), 0, t).astype(np.float32)
        px, py, pz = pos[0] + t * dx, pos[1] + t * dy, pos[2] + t * dz
        s = np.float32(self.px_per_m)
        # walls: texture (along the street, height); ground: (across, along)
        wall = cv2.remap(self.wall, pz * s + np.where(px > 0, 5000, 0).astype(np.float32),
                         (py - self.cam_height) * s + self.wall.shape[0], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_WRAP)
        ground = cv2.remap(self.ground, px * s, pz * s, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        map_x = np.mod(np.arctan2(dx, dz), np.float32(2 * np.pi)) * np.float32(self.f_cyl)
        map_y = dy / np.sqrt(dx * dx + dz * dz) * np.float32(self.f_cyl) + np.float32(self.sky_cy)
        sky = cv2.remap(self.sky, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return np.where(kind == 0, wall, np.where(kind == 1, ground, sky))

    def sample_paths(self, poses) -> tuple[float, float]:
        """Motion-blur length of a frame, (median, max) over a 9x9 grid of sample pixels of the
        last pose of the image path (pixels) that the scene point seen there sweeps over the
        poses (R_cw, pos) of one exposure."""
        R_end, p_end = poses[-1]
        d = self.samples @ R_end.T
        t, kind = self._hit(d[:, 0], d[:, 1], d[:, 2], p_end)
        far = np.isinf(t)
        X = p_end + np.where(far, 0, t)[:, None] * d
        path, prev = np.zeros(len(d)), None
        for R, p in poses:
            c = np.where(far[:, None], d, X - p) @ R   # camera coordinates (R_wc = R_cw^T)
            uv = self.focal * c[:, :2] / c[:, 2:3]
            if prev is not None:
                path += np.linalg.norm(uv - prev, axis=1)
            prev = uv
        return float(np.median(path)), float(path.max())


def render_frames(cam: StreetCamera, angles: np.ndarray, positions: np.ndarray, exposure: float):
    """Yield (frame, R_cw, position, angular_speed_deg_s, blur_px) per frame for sub-frame-rate
    head angles (yaw, pitch, roll) and positions; frame i is exposed until sub-step
    (i + 1) * SUBSTEPS_PER_FRAME, over ``exposure`` seconds. blur_px: the longest streak
    (``egoreg synth``'s definition)."""
    sub_dt = 1.0 / (FPS * SUBSTEPS_PER_FRAME)
    n_frames = (len(angles) - 1) // SUBSTEPS_PER_FRAME
    n_exp = max(1, int(round(exposure / sub_dt)))
    for i in range(n_frames):
        k_end = (i + 1) * SUBSTEPS_PER_FRAME
        poses = [(camera_to_world(*angles[k]), positions[k]) for k in range(max(0, k_end - n_exp), k_end + 1)]
        _, blur_max = cam.sample_paths(poses)
        # render about one sub-view per pixel of the longest streak (at least the exposure's end)
        n_views = int(np.clip(math.ceil(blur_max), 1, len(poses)))
        pick = np.unique(np.linspace(0, len(poses) - 1, n_views).round().astype(int))
        acc = np.zeros((cam.height, cam.width), np.float32)
        for j in pick:
            acc += cam.view(*poses[j])
        frame = np.clip(acc / len(pick) + 0.5, 0, 255).astype(np.uint8)
        R_now, p_now = poses[-1]
        R_prev = camera_to_world(*angles[k_end - SUBSTEPS_PER_FRAME])
        cosang = (np.trace(R_prev.T @ R_now) - 1) / 2
        speed = math.degrees(math.acos(float(np.clip(cosang, -1, 1)))) * FPS if i > 0 else 0.0
        yield frame, R_now, p_now, speed, blur_max


def random_street(rng: np.random.Generator, size=(640, 480), focal: float = 450.0, source=None) -> StreetCamera:
    """A street with random proportions, textured from ``source`` (an image path) or procedurally."""
    if source is not None:
        tile = read_gray(source)
        scale = 1024 / max(tile.shape)
        if scale < 1:
            tile = cv2.resize(tile, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        sky, wall, ground = cylinder_panorama(tile), tile, np.ascontiguousarray(tile.T[::-1])
    else:
        sky = procedural_texture(1536, 4096, rng)
        wall, ground = procedural_texture(768, 1024, rng), procedural_texture(1024, 1024, rng)
    return StreetCamera(wall, ground, sky, size[0], size[1], focal,
                        half_width=rng.choice([rng.uniform(3, 8), rng.uniform(8, 40)]),
                        cam_height=rng.uniform(1.4, 1.8), wall_height=rng.uniform(5, 25),
                        px_per_m=rng.uniform(60, 160))


def make_sequence(out_dir, seed: int, n_frames: int = 150, size=(640, 480), focal: float | None = None,
                  source=None, night: bool = True) -> list[FrameLabel]:
    """Render one labelled sequence into ``out_dir`` (see the module docstring); ``focal``
    defaults to 450 px per 640 px of width (a 70-degree horizontal field of view)."""
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    focal = 450.0 * size[0] / 640 if focal is None else focal
    cam = random_street(rng, size, focal, source)
    angles = head_motion(n_frames, rng)
    heading = rng.choice([0.0, np.pi])                # walk up or down the street, looking ahead
    angles[:, 0] += heading + rng.uniform(-0.3, 0.3)
    sub_dt = 1.0 / (FPS * SUBSTEPS_PER_FRAME)
    z = np.cos(heading) * np.cumsum(travel_speed(n_frames, rng)) * sub_dt
    x0 = rng.uniform(-0.6, 0.6) * cam.half_width
    positions = np.stack([np.full_like(z, x0), np.zeros_like(z), z], axis=1)
    exposure = float(np.exp(rng.uniform(np.log(1 / 1000), np.log(1 / 50))))
    night_gain, night_noise = rng.uniform(0.2, 0.4), rng.uniform(2.0, 5.0)
    (out / "images").mkdir(parents=True, exist_ok=True)
    if night:
        (out / "images_night").mkdir(parents=True, exist_ok=True)
    labels, cameras = [], []
    cx, cy = (size[0] - 1) / 2, (size[1] - 1) / 2
    for i, (frame, R_cw, pos, speed, blur_px) in enumerate(render_frames(cam, angles, positions, exposure)):
        name = f"{i:06d}.jpg"
        _write_jpeg(out / "images" / name, frame)
        if night:
            _write_jpeg(out / "images_night" / name, _night(frame, night_gain, night_noise, rng))
        unstable = int(blur_px > UNSTABLE_BLUR_PX)
        labels.append(FrameLabel(name, unstable, speed, blur_px))
        R_wc = R_cw.T
        cameras.append(CameraPose(name, size[0], size[1], focal, focal, cx, cy,
                                  rotmat_to_quat(R_wc), -R_wc @ pos))
    write_cameras_csv(out / "cameras.csv", cameras)
    write_labels_csv(out / "labels.csv", labels)
    return labels


def _night(frame: np.ndarray, gain: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    x = frame.astype(np.float32) / 255.0
    dark = 255.0 * (0.02 + gain * x ** 1.8)
    dark = cv2.GaussianBlur(dark, (0, 0), 0.7)
    dark += rng.normal(0, noise, size=dark.shape).astype(np.float32)
    return np.clip(dark + 0.5, 0, 255).astype(np.uint8)


def _write_jpeg(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    if not ok:
        raise RuntimeError(f"cannot encode {path}")
    path.write_bytes(buf.tobytes())

"""Camera poses: the photo collection's viewpoints and the egocentric head trajectories.

Orientation convention: ``look_rotation(yaw, pitch, roll)`` is the world-to-camera rotation
of an OpenCV camera (x right, y down, z forward) whose forward axis has heading ``yaw``
(0 = +y, towards the building; positive turns towards +x) and elevation ``pitch``
(positive up), rolled by ``roll`` about the forward axis.

A :class:`HeadTrajectory` is a continuous function of time: a walk along a smooth path at
constant speed, with vertical head bob at the step frequency and lateral sway at half of
it, a gaze that drifts between two points of the landmark, rotation jitter (sums of
sinusoids in a frequency band) and fast head turns (out and back, minimum-jerk yaw
profiles). Ground truth, angular speed and image motion are all computed from it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import CameraPose, rotation_angle_deg, rotmat_to_quat
from . import scene as scene_mod
from .params import MotionParams, PhotoParams

UP = np.array([0.0, 0.0, 1.0])


def look_rotation(yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """World-to-camera rotation (radians in), rows = camera x (right), y (down), z (forward)."""
    return look_rotations(np.array([yaw]), np.array([pitch]), np.array([roll]))[0]


def look_rotations(yaw, pitch, roll) -> np.ndarray:
    """Vectorised :func:`look_rotation`: (N,) angles -> (N, 3, 3)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    f = np.stack([sy * cp, cy * cp, sp], 1)
    r = np.stack([cy, -sy, np.zeros_like(cy)], 1)          # f x up, normalised (|f x up| = cos pitch)
    d = np.cross(f, r)
    R = np.stack([r, d, f], 1)
    c, s = np.cos(roll), np.sin(roll)
    Rr = np.zeros((len(c), 3, 3))
    Rr[:, 0, 0], Rr[:, 0, 1], Rr[:, 1, 0], Rr[:, 1, 1], Rr[:, 2, 2] = c, s, -s, c, 1.0
    return Rr @ R


def yaw_pitch_towards(src: np.ndarray, dst: np.ndarray) -> tuple[float, float]:
    d = np.asarray(dst, np.float64) - np.asarray(src, np.float64)
    return math.atan2(d[0], d[1]), math.atan2(d[2], math.hypot(d[0], d[1]))


def make_camera(name, width, height, fx, fy, cx, cy, R, center) -> CameraPose:
    return CameraPose(name, int(width), int(height), float(fx), float(fy), float(cx), float(cy),
                      rotmat_to_quat(R), -R @ np.asarray(center, np.float64))


# ---------------------------------------------------------------- photo collection
def photo_cameras(rng: np.random.Generator, scene, n: int, sizes, params: PhotoParams,
                  building_fraction) -> list[CameraPose]:
    """``n`` daytime viewpoints sorted by azimuth around the building (so that consecutive
    names overlap). ``building_fraction(cam)`` returns the image fraction covered by the
    landmark; viewpoints below ``params.min_building_fraction`` are redrawn."""
    lo, hi = np.radians(params.azimuth_range_deg)
    x0, y0, x1, y1 = scene_mod.GROUND_EXTENT
    cams = []
    for i in range(n):
        for attempt in range(200):
            az = lo + (i + rng.uniform(0.0, 1.0)) / n * (hi - lo)        # stratified azimuth
            r = rng.uniform(*params.distance_range_m)
            xy = scene_mod.BUILDING_CENTER + r * np.array([math.sin(az), -math.cos(az)])
            if not (x0 + 4 < xy[0] < x1 - 4 and y0 + 4 < xy[1] < y1 - 4):
                continue
            if scene_mod.free_space_clearance(scene, xy)[0] < params.min_clearance_m:
                continue
            C = np.array([xy[0], xy[1], rng.uniform(*params.height_range_m)])
            target = np.array([rng.uniform(-9, 9), scene_mod.BUILDING_CENTER[1] + rng.uniform(-4, 3),
                               rng.uniform(3.0, 11.0)])
            yaw, pitch = yaw_pitch_towards(C, target)
            pitch = float(np.clip(pitch, *np.radians(params.pitch_range_deg)))
            roll = math.radians(rng.normal(0.0, params.roll_sigma_deg))
            w, h = sizes[int(rng.integers(len(sizes)))]
            f = rng.uniform(*params.focal_range) * w
            cx = (w - 1) / 2 + rng.uniform(-0.01, 0.01) * w
            cy = (h - 1) / 2 + rng.uniform(-0.01, 0.01) * h
            cam = make_camera(f"photo_{i:04d}.jpg", w, h, f, f, cx, cy, look_rotation(yaw, pitch, roll), C)
            if building_fraction(cam) >= params.min_building_fraction:
                cams.append(cam)
                break
        else:
            raise RuntimeError(f"could not place photo {i} (scene too small for the photo options?)")
    return cams


# ---------------------------------------------------------------- egocentric head motion
def min_jerk(x):
    """Minimum-jerk profile 0 -> 1 on x in [0, 1] (clamped)."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10 - 15 * x + 6 * x * x)


@dataclass
class HeadTurn:
    start_s: float
    out_s: float          # duration of the turn away
    hold_s: float
    back_s: float         # duration of the turn back
    yaw_deg: float        # signed amplitude
    pitch_deg: float

    @property
    def end_s(self) -> float:
        return self.start_s + self.out_s + self.hold_s + self.back_s

    def profile(self, t):
        t = np.asarray(t, np.float64) - self.start_s
        up = min_jerk(t / self.out_s)
        down = min_jerk((t - self.out_s - self.hold_s) / self.back_s)
        return up - down

    def describe(self) -> dict:
        return {"start_s": self.start_s, "end_s": self.end_s, "out_s": self.out_s, "hold_s": self.hold_s,
                "back_s": self.back_s, "yaw_deg": self.yaw_deg, "pitch_deg": self.pitch_deg,
                "peak_yaw_speed_deg_s": 1.875 * abs(self.yaw_deg) / min(self.out_s, self.back_s)}


@dataclass
class HeadTrajectory:
    path_xy: np.ndarray               # (P, 2) dense polyline of the walk
    path_s: np.ndarray                # (P,) arc length along it
    duration_s: float
    params: MotionParams
    gaze: tuple                       # two world points the gaze drifts between
    jitter: np.ndarray                # (3, K, 3): per axis (yaw, pitch, roll), K x (amp rad, Hz, phase)
    bob_phase: float
    sway_phase: float
    turns: list = field(default_factory=list)

    def position(self, t):
        t = np.atleast_1d(np.asarray(t, np.float64))
        p = self.params
        s = np.clip(p.walk_speed_m_s * t, 0, self.path_s[-1])
        x = np.interp(s, self.path_s, self.path_xy[:, 0])
        y = np.interp(s, self.path_s, self.path_xy[:, 1])
        ds = 0.05
        dx = np.interp(s + ds, self.path_s, self.path_xy[:, 0]) - np.interp(s - ds, self.path_s, self.path_xy[:, 0])
        dy = np.interp(s + ds, self.path_s, self.path_xy[:, 1]) - np.interp(s - ds, self.path_s, self.path_xy[:, 1])
        nrm = np.hypot(dx, dy) + 1e-12
        left = np.stack([-dy / nrm, dx / nrm], 1)
        sway = p.sway_amplitude_m * np.sin(math.pi * p.step_hz * t + self.sway_phase)
        bob = p.bob_amplitude_m * np.cos(2 * math.pi * p.step_hz * t + self.bob_phase)
        xy = np.stack([x, y], 1) + sway[:, None] * left
        return np.column_stack([xy, p.head_height_m + bob])

    def angles(self, t):
        """(yaw, pitch, roll) in radians at times t (arrays)."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        C = self.position(t)
        w = np.clip(t / max(self.duration_s, 1e-9), 0, 1)[:, None]
        g = (1 - w) * self.gaze[0] + w * self.gaze[1]
        d = g - C
        yaw = np.arctan2(d[:, 0], d[:, 1])
        pitch = np.clip(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])), math.radians(-8), math.radians(15))
        roll = np.zeros_like(t)
        out = [yaw, pitch, roll]
        for axis in range(3):
            for amp, hz, ph in self.jitter[axis]:
                out[axis] = out[axis] + amp * np.sin(2 * math.pi * hz * t + ph)
        for turn in self.turns:
            prof = turn.profile(t)
            out[0] = out[0] + math.radians(turn.yaw_deg) * prof
            out[1] = out[1] + math.radians(turn.pitch_deg) * prof
        return out

    def rotation(self, t: float) -> np.ndarray:
        return look_rotations(*self.angles(t))[0]

    def cameras(self, times, width, height, fx, fy, cx, cy) -> list[CameraPose]:
        """Cameras at several instants (vectorised), named by index."""
        Rs = look_rotations(*self.angles(times))
        Cs = self.position(times)
        return [make_camera(str(k), width, height, fx, fy, cx, cy, R, C) for k, (R, C) in enumerate(zip(Rs, Cs))]

    def angular_speed_deg_s(self, t: float, dt: float = 5e-4) -> float:
        """Instantaneous angular speed of the head (from the GT rotation, central difference)."""
        return rotation_angle_deg(self.rotation(t - dt), self.rotation(t + dt)) / (2 * dt)

    def describe(self) -> dict:
        return {"duration_s": self.duration_s, "path_length_m": float(self.path_s[-1]),
                "path_start": self.path_xy[0].tolist(), "path_end": self.path_xy[-1].tolist(),
                "gaze_points": [g.tolist() for g in self.gaze],
                "turns": [tr.describe() for tr in self.turns]}


def _catmull_rom(points: np.ndarray, samples_per_segment: int = 200) -> np.ndarray:
    P = np.vstack([2 * points[0] - points[1], points, 2 * points[-1] - points[-2]])
    out = []
    u = np.linspace(0, 1, samples_per_segment, endpoint=False)[:, None]
    for i in range(1, len(P) - 2):
        p0, p1, p2, p3 = P[i - 1], P[i], P[i + 1], P[i + 2]
        out.append(0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u ** 2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * u ** 3))
    out.append(points[-1][None])
    return np.vstack(out)


# Walking area in front of the landmark (inside the photos' coverage): x0, y0, x1, y1.
WALK_AREA = (-14.0, -15.0, 14.0, -4.0)


def head_trajectory(rng: np.random.Generator, scene, index: int, duration_s: float,
                    params: MotionParams) -> HeadTrajectory:
    """A walk of ``duration_s`` seconds. Even sequences cross the square from left to right,
    odd ones walk diagonally towards the building from the right."""
    length = params.walk_speed_m_s * duration_s + 0.5
    x0, y0, x1, y1 = WALK_AREA
    for attempt in range(500):
        if index % 2 == 0:
            start = np.array([rng.uniform(x0, x0 + 8), rng.uniform(y0 + 2, y1 - 2)])
            heading = math.radians(rng.uniform(-20, 20))            # towards +x
        else:
            start = np.array([rng.uniform(x1 - 8, x1), rng.uniform(y0, y0 + 5)])
            heading = math.radians(rng.uniform(115, 150))           # towards -x, +y
        pts = [start]
        for k in range(3):
            heading += math.radians(rng.uniform(-15, 15))
            pts.append(pts[-1] + length / 3 * np.array([math.cos(heading), math.sin(heading)]))
        dense = _catmull_rom(np.array(pts))
        inside = ((dense[:, 0] > x0) & (dense[:, 0] < x1) & (dense[:, 1] > y0) & (dense[:, 1] < y1)).all()
        if inside and scene_mod.free_space_clearance(scene, dense).min() > 1.5:
            break
    else:
        raise RuntimeError("could not place a walking path in the walk area")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    gaze = tuple(np.array([rng.uniform(-10, 10), 10.0, rng.uniform(3.0, 8.0)]) for _ in range(2))
    lo, hi = params.jitter_hz
    jitter = np.zeros((3, 3, 3))
    for axis, amp_deg in enumerate(params.jitter_deg):
        w = rng.dirichlet(np.ones(3))
        jitter[axis, :, 0] = np.radians(amp_deg) * w
        jitter[axis, :, 1] = rng.uniform(lo, hi, 3)
        jitter[axis, :, 2] = rng.uniform(0, 2 * math.pi, 3)
    traj = HeadTrajectory(dense, s, duration_s, params, gaze, jitter,
                          float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi)))
    traj.turns = _head_turns(rng, duration_s, params)
    return traj


def _head_turns(rng, duration_s: float, params: MotionParams) -> list:
    """1..3 fast turns (as many as fit) at random times with steady walking between them."""
    n = int(rng.integers(params.turns_per_sequence[0], params.turns_per_sequence[1] + 1))
    while n > 0:
        shapes = []
        for _ in range(n):
            shapes.append((rng.uniform(*params.turn_duration_s), rng.uniform(*params.turn_hold_s),
                           rng.uniform(*params.turn_duration_s)))
        busy = sum(sum(sh) for sh in shapes)
        slack = duration_s - busy - (n + 1) * params.turn_min_gap_s
        if slack >= 0:
            break
        n -= 1
    if n == 0:
        return []
    gaps = params.turn_min_gap_s + slack * rng.dirichlet(np.ones(n + 1))
    turns, t = [], 0.0
    for k, (out_s, hold_s, back_s) in enumerate(shapes):
        t += gaps[k]
        amp = rng.uniform(*params.turn_amplitude_deg) * (1 if rng.random() < 0.5 else -1)
        turns.append(HeadTurn(float(t), float(out_s), float(hold_s), float(back_s), float(amp),
                              float(rng.uniform(-12, 6))))
        t += out_s + hold_s + back_s
    return turns

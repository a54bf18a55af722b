"""Labelled synthetic frames for the front-end tests: a street rendered by
egoreg_ros.synth.street with a chosen yaw-rate profile (labels by construction)."""
from __future__ import annotations

import numpy as np

from egoreg_ros.frontend import pruning as P
from egoreg_ros.synth.street import SUBSTEPS_PER_FRAME, StreetCamera, procedural_texture, render_frames


def street(seed: int, width: int = 320, height: int = 240) -> StreetCamera:
    rng = np.random.default_rng(seed)
    return StreetCamera(procedural_texture(384, 512, rng), procedural_texture(512, 512, rng),
                        procedural_texture(768, 2048, rng), width, height, 225.0 * width / 320,
                        half_width=6.0, cam_height=1.6, wall_height=10.0, px_per_m=80.0)


def yaw_frames(seed: int, yaw_rates_deg_s, exposure: float = 1 / 100):
    """Frames of a standing camera whose yaw rate is yaw_rates_deg_s[i] during frame i:
    list of (frame, angular_speed_deg_s, blur_px)."""
    rates = np.repeat(np.radians(np.asarray(yaw_rates_deg_s, float)), SUBSTEPS_PER_FRAME)
    yaw = np.concatenate([[0.0], np.cumsum(rates) / (30.0 * SUBSTEPS_PER_FRAME)])
    n = yaw.size
    angles = np.stack([yaw, np.zeros(n), np.zeros(n)], axis=1)
    return [(f, v, b) for f, _, _, v, b in render_frames(street(seed), angles, np.zeros((n, 3)), exposure)]


def synthetic_features(seed: int, yaw_rate_deg_s: float, n_frames: int = 10):
    """Features of a constant-yaw-rate sequence (first frame dropped) and the angular speeds."""
    frames = yaw_frames(seed, [yaw_rate_deg_s] * n_frames)
    X = np.array([P.pruning_features(a[0], b[0]) for a, b in zip(frames[:-1], frames[1:])])
    return X, np.array([f[1] for f in frames[1:]])


def still_vs_fast_model(seed: int = 30) -> P.LinearClassifier:
    """A classifier fitted on a still and a 250 deg/s sequence."""
    X_still, _ = synthetic_features(seed, 0.0)
    X_fast, _ = synthetic_features(seed + 1, 250.0)
    model = P.LinearClassifier().fit(np.concatenate([X_still, X_fast]),
                                     np.r_[np.zeros(len(X_still)), np.ones(len(X_fast))])
    model.note = "test: still vs 250 deg/s synthetic street"
    return model

"""Continuous localization, the pieces: the tracker's PnP Jacobian and covariance, the gates,
guided matching, the covariance round trip, the pruning fallback. No map, no DDS."""
from __future__ import annotations

import numpy as np
import pytest

from egoreg_ros.config import LocalizerConfig
from egoreg_ros.frontend.tracker import motion_only_pnp, pose_covariance, pose_jacobian
from egoreg_ros.geometry import CameraPose, quat_to_rotmat, rotmat_to_quat
from egoreg_ros.pose.covariance import (published_pose_covariance, pycolmap_covariance_from_published,
                                        rotvec_to_matrix)
from egoreg_ros.pose.gating import GateParams, WorldPose, agrees, within_reach


def _camera(seed=0):
    rng = np.random.default_rng(seed)
    R_cw = rotvec_to_matrix(rng.normal(size=3) * 0.3)
    t = rng.normal(size=3)
    return CameraPose("c", 640, 480, 500.0, 510.0, 319.5, 239.5, rotmat_to_quat(R_cw), t)


def _points_in_view(cam, n, seed=1):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([20, 20], [620, 460], size=(n, 2))
    z = rng.uniform(4, 15, size=n)
    xc = np.stack([(uv[:, 0] - cam.cx) / cam.fx * z, (uv[:, 1] - cam.cy) / cam.fy * z, z], axis=1)
    return (xc - cam.tvec) @ cam.R   # world = R^T (xc - t)


def _perturbed(cam, dp, dtheta):
    """The camera moved by the published error convention: c' = c + dp, R_wc' = Exp(dtheta) R_wc."""
    R_wc = rotvec_to_matrix(dtheta) @ cam.R.T
    c = cam.center + dp
    R_cw = R_wc.T
    return cam.with_pose(rotmat_to_quat(R_cw), -R_cw @ c)


def test_pose_jacobian_matches_finite_differences():
    cam = _camera()
    X = _points_in_view(cam, 20)
    J = pose_jacobian(cam.R, np.asarray(cam.tvec, float), X, cam.K)
    eps = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        plus, _ = _perturbed(cam, d[:3], d[3:]).project(X)
        minus, _ = _perturbed(cam, -d[:3], -d[3:]).project(X)
        num = ((plus - minus) / (2 * eps)).reshape(-1)
        np.testing.assert_allclose(J[:, k], num, rtol=1e-4, atol=1e-3)


def test_tracking_covariance_matches_monte_carlo():
    """(J^T J)^-1 for unit noise against the spread of motion-only PnP under 1 px noise."""
    cam = _camera(3)
    X = _points_in_view(cam, 80, seed=4)
    uv, _ = cam.project(X)
    rng = np.random.default_rng(5)
    centers = []
    for _ in range(300):
        res = motion_only_pnp(uv + rng.normal(size=uv.shape), X, cam, cam.qvec, cam.tvec, max_error_px=6.0)
        assert res is not None
        q, t, _ = res
        centers.append(-quat_to_rotmat(q).T @ t)
    emp = np.cov(np.array(centers).T)
    pred = pose_covariance(cam.R, np.asarray(cam.tvec, float), X, cam.K)[:3, :3]
    ratio = np.trace(emp) / np.trace(pred)
    assert 0.75 < ratio < 1.33, ratio


def test_published_covariance_round_trip():
    cam = _camera(7)
    A = np.random.default_rng(8).normal(size=(6, 6))
    C = A @ A.T * 1e-4 + np.eye(6) * 1e-6
    pub = published_pose_covariance(cam.qvec, cam.tvec, C, keypoint_noise_px=1.5)
    back = pycolmap_covariance_from_published(cam.qvec, cam.tvec, pub, keypoint_noise_px=1.5)
    np.testing.assert_allclose(back, C, rtol=1e-8, atol=1e-12)


def _wp(stamp, c, yaw_deg=0.0, sigma=0.05):
    return WorldPose(stamp, np.asarray(c, float), rotvec_to_matrix([0, 0, np.radians(yaw_deg)]), np.eye(3) * sigma ** 2)


def test_gates():
    p = GateParams()
    ok, _ = agrees(_wp(0, [0, 0, 0]), _wp(0, [0.1, 0, 0]), p)
    assert ok                                   # below the absolute floor
    ok, why = agrees(_wp(0, [0, 0, 0]), _wp(0, [0.5, 0, 0]), p)
    assert not ok and "Mahalanobis" in why      # 0.5 m at 5 cm sigma each
    ok, _ = agrees(_wp(0, [0, 0, 0], sigma=0.3), _wp(0, [0.5, 0, 0], sigma=0.3), p)
    assert ok                                   # same offset, honest uncertainty
    ok, why = agrees(_wp(0, [0, 0, 0], sigma=10), _wp(0, [3, 0, 0], sigma=10), p)
    assert not ok and "m from the tracked pose" in why   # absolute bound whatever the covariances
    ok, why = agrees(_wp(0, [0, 0, 0], 0), _wp(0, [0, 0, 0], 30), p)
    assert not ok and "deg" in why
    assert within_reach(_wp(0, [0, 0, 0]), _wp(1 / 30, [0.05, 0, 0]), p)[0]
    assert not within_reach(_wp(0, [0, 0, 0]), _wp(1 / 30, [1.0, 0, 0]), p)[0]    # 30 m/s
    assert not within_reach(_wp(0, [0, 0, 0], 0), _wp(1 / 30, [0, 0, 0], 40), p)[0]  # 1200 deg/s
    assert within_reach(_wp(0, [0, 0, 0]), _wp(2.0, [4.0, 0, 0]), p)[0]            # 2 m/s over 2 s


def test_guided_matching_picks_the_keypoint_near_the_projection():
    from egoreg_ros.matchers.guided import match_projected
    cam = _camera(11)
    X = _points_in_view(cam, 50, seed=12)
    uv, _ = cam.project(X)
    rng = np.random.default_rng(13)
    desc = rng.normal(size=(50, 32)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    # keypoints: the true ones (1 px off, same descriptor + noise) in shuffled order, plus a
    # distractor with the *same* descriptor 40 px away (outside the radius)
    perm = rng.permutation(50)
    kp = np.concatenate([uv[perm] + rng.normal(size=(50, 2)), uv[:10] + [40.0, 0.0]])
    kd = np.concatenate([desc[perm] + 0.05 * rng.normal(size=(50, 32)), desc[:10]]).astype(np.float32)
    kd /= np.linalg.norm(kd, axis=1, keepdims=True)
    q, m = match_projected(kp, kd, X, desc, cam, radius_px=12.0, ratio=0.9)
    assert len(q) >= 45
    assert np.all(perm[q] == m)   # each keypoint matched to its own map point


def test_pruning_fallback_keeps_a_frame_when_every_frame_looks_unstable():
    """A threshold that prunes everything: the front end still keeps a frame every ~fallback_s."""
    from egoreg_ros.frontend.front_end import FrontEnd
    rng = np.random.default_rng(0)
    base = (rng.random((120, 160)) * 255).astype(np.uint8)
    cfg = LocalizerConfig(pruning_threshold=1e-9, pruning_fallback_s=0.5)
    fe = FrontEnd(cfg)
    kept = []
    for i in range(60):                       # 2 s at 30 Hz
        st = fe.push(np.roll(base, i, axis=1), i / 30.0)
        if st.keep and i > 0:
            kept.append((i, st.decision.reason))
    assert kept, "the fallback never kept a frame"
    assert all("pruning fallback" in r for _, r in kept)
    gaps = np.diff([0] + [i for i, _ in kept])
    assert gaps.max() <= 31                   # at most 2 x 0.5 s between kept frames
    assert len(kept) <= 4                     # and not every frame
    off = FrontEnd(LocalizerConfig(pruning_threshold=1e-9, pruning_fallback_s=0.0))
    states = [off.push(np.roll(base, i, axis=1), i / 30.0) for i in range(60)]
    assert not any(st.keep for st in states[1:])   # without the fallback: starved


@pytest.mark.parametrize("bad", [dict(track_min_points=2), dict(track_noise_px=0.0), dict(gate_mahalanobis=0.0),
                                 dict(replenish_below=1.5), dict(pruning_fallback_s=-1.0)])
def test_continuous_parameters_are_validated(bad):
    with pytest.raises(ValueError):
        LocalizerConfig(**bad).validate()


def test_nees_calibration_grid_finds_the_true_noise_and_drift():
    """Errors drawn with covariance 1.5^2 C + 0.05^2 dt I: the grid's mean NEES is ~3 there,
    above 3 for smaller scales, below for larger ones."""
    from egoreg_ros.benchmarks.continuous import calibration_grid
    rng = np.random.default_rng(0)
    parts = []
    for _ in range(3000):
        A = rng.normal(size=(3, 3)) * 0.01
        C = A @ A.T + np.eye(3) * 1e-5
        dt = rng.uniform(0, 2)
        S = 1.5 ** 2 * C + 0.05 ** 2 * dt * np.eye(3)
        parts.append((rng.multivariate_normal(np.zeros(3), S), C, dt))
    grid = calibration_grid(parts, noises=(1.0, 1.5, 2.0), drifts=(0.02, 0.05, 0.1))
    assert abs(grid[(1.5, 0.05)] - 3.0) < 0.25
    assert grid[(1.0, 0.02)] > 3.5 and grid[(2.0, 0.1)] < 2.5

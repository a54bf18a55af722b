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
    # a tracked pose under test does not widen its own gate with its covariance (the 20 s night
    # walk: 2.7 m off at sigma 0.95 m after a 0.04 m one)
    good = WorldPose(0.0, np.zeros(3), np.eye(3), np.eye(3) * 0.04 ** 2)
    bad = WorldPose(1 / 30, np.array([2.6, 0, 0]), np.eye(3), np.eye(3) * 0.95 ** 2)
    assert within_reach(good, bad, p)[0]                       # two-sided: 3 x ~0.95 m of slack
    ok, why = within_reach(good, bad, p, reference_only=True)
    assert not ok and "moved 2.60 m" in why
    assert within_reach(good, WorldPose(1 / 30, np.array([0.2, 0, 0]), np.eye(3), np.eye(3) * 0.95 ** 2), p,
                        reference_only=True)[0]                 # night jitter of 0.2 m per frame still passes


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
        parts.append((rng.multivariate_normal(np.zeros(3), S), C, dt, float("nan")))
    grid = calibration_grid(parts, noises=(1.0, 1.5, 2.0), drifts=(0.02, 0.05, 0.1))
    assert abs(grid[(1.5, 0.05)] - 3.0) < 0.25
    assert grid[(1.0, 0.02)] > 3.5 and grid[(2.0, 0.1)] < 2.5


def test_nees_calibration_grid_with_the_residual_sigma_as_the_noise():
    """Errors drawn with each pose's own pixel noise (0.5-3 px, what its PnP residuals say) above
    a 1 px floor: the residual model is consistent at floor 1, the fixed model is not at any
    single noise (it is over-confident on the noisy half, under on the rest)."""
    from egoreg_ros.benchmarks.continuous import calibration_grid
    from egoreg_ros.frontend.tracker import residual_sigma_px
    from egoreg_ros.geometry import CameraPose
    rng = np.random.default_rng(1)
    parts = []
    for _ in range(3000):
        A = rng.normal(size=(3, 3)) * 0.01
        C = A @ A.T + np.eye(3) * 1e-5
        sig = rng.choice([0.5, 3.0])
        S = max(1.0, sig) ** 2 * C
        parts.append((rng.multivariate_normal(np.zeros(3), S), C, 0.0, sig))
    res = calibration_grid(parts, noises=(1.0, 2.0), drifts=(0.0,), residual=True)
    fixed = calibration_grid(parts, noises=(1.0, 2.0), drifts=(0.0,))
    assert abs(res[(1.0, 0.0)] - 3.0) < 0.25
    assert fixed[(1.0, 0.0)] > 10 and res[(2.0, 0.0)] < 2.0
    # the residual sigma of a fit: 1 px Gaussian noise on 200 points gives ~1 px
    cam = CameraPose("c", 640, 480, 500.0, 500.0, 320.0, 240.0)
    X = np.column_stack([rng.uniform(-2, 2, 200), rng.uniform(-2, 2, 200), rng.uniform(4, 8, 200)])
    uv = X[:, :2] / X[:, 2:] * 500.0 + [320.0, 240.0] + rng.normal(0, 1.0, (200, 2))
    assert abs(residual_sigma_px(uv, X, cam, np.array([1.0, 0, 0, 0]), np.zeros(3)) - 1.0) < 0.1


def test_blas_threads_are_limited_at_run_time_unless_the_user_chose():
    """numpy's (and scipy's) OpenBLAS set to one thread after numpy was loaded, checked through
    OpenBLAS's own getter; a user's OPENBLAS_NUM_THREADS wins (run in subprocesses: the count
    is process-wide)."""
    import subprocess
    import sys
    code = ("import numpy, scipy.linalg, json\n"
            "from egoreg_ros.blas_threads import blas_threads, limit_blas_threads\n"
            "print(json.dumps([blas_threads(), limit_blas_threads(1)]))\n")
    import json
    import os
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    before, after = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                              text=True, check=True).stdout)
    if not before:
        pytest.skip("no OpenBLAS mapped into the process (not Linux, or another BLAS)")
    assert after and set(after.values()) == {1} and set(before) == set(after)
    _, kept = json.loads(subprocess.run([sys.executable, "-c", code], env={**env, "OPENBLAS_NUM_THREADS": "2"},
                                        capture_output=True, text=True, check=True).stdout)
    assert set(kept.values()) == {2}


def _texture(h=120, w=160, seed=3):
    import cv2
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.uint8), (0, 0), 1.5)


def test_carry_forward_catches_up_with_frames_pushed_while_it_runs():
    """The worker's carry reaches the newest frame even when the camera thread pushed frames
    during it, so the camera thread is left at most one frame to carry (it once carried 10-20
    frames of 800 points itself: 0.1-0.6 s per re-seed on the camera callback). Frames are a
    texture shifted 1 px right per frame: the carried points move with it."""
    from egoreg_ros.frontend.tracker import Correspondences, PoseTracker
    tex = _texture(160, 220)
    frame = lambda k: np.ascontiguousarray(tex[20:140, 30 - k:190 - k])   # noqa: E731  (content moves +k px)
    tr = PoseTracker()
    for k in range(3):
        tr._history.append((k, frame(k)))
    pts = np.array([[50.0, 40.0], [80.0, 60.0], [110.0, 80.0], [60.0, 90.0]], np.float32)
    corr = Correspondences(0, pts, np.zeros((4, 3)), np.arange(4))
    track = tr._track_points
    pushed = []

    def track_while_frames_arrive(src, dst, c, seq):
        if len(pushed) < 4:              # the camera thread pushes frames 3..6 meanwhile
            k = 3 + len(pushed)
            tr._history.append((k, frame(k)))
            pushed.append(k)
        return track(src, dst, c, seq)
    tr._track_points = track_while_frames_arrive
    out = tr.carry_forward(corr)
    assert out.seq == 6 == tr.newest_seq
    np.testing.assert_allclose(out.points2d, pts + [6.0, 0.0], atol=0.2)
    # with until_seq it stops there, whatever arrives
    out2 = tr.carry_forward(corr, until_seq=2)
    assert out2.seq == 2
    np.testing.assert_allclose(out2.points2d, pts + [2.0, 0.0], atol=0.2)


def _least_squares_center(cam, points2d, points3d, qvec, tvec):
    """The camera centre that minimises the squared reprojection error of the points, by OpenCV's
    LM run to convergence from (qvec, tvec): an independent check of the tracker's PnP."""
    import cv2
    rv, _ = cv2.Rodrigues(quat_to_rotmat(qvec))
    tv = np.asarray(tvec, np.float64).reshape(3, 1).copy()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rv, tv = cv2.solvePnPRefineLM(np.asarray(points3d, np.float64).reshape(-1, 1, 3),
                                  np.asarray(points2d, np.float64).reshape(-1, 1, 2), cam.K, None, rv, tv,
                                  criteria=crit)
    return -cv2.Rodrigues(rv)[0].T @ tv.ravel()


def test_motion_only_pnp_returns_the_least_squares_pose_of_its_inliers():
    """With 1 px noise and the 3 px threshold, RANSAC's inliers (those of a minimal sample's pose)
    differ from the refined pose's; refined once on RANSAC's, the pose was several mm (sigma 6 mm
    here; 4-13 cm on the 20 s night walk) from the least-squares pose of the inliers it returned,
    a jitter its covariance does not describe. Now it is that pose, and consistent with its
    covariance against the ground truth (mean position NEES near 3)."""
    cam = _camera(7)
    X = _points_in_view(cam, 150, seed=8)
    uv, _ = cam.project(X)
    rng = np.random.default_rng(9)
    gaps, sigmas, nees = [], [], []
    for _ in range(60):
        p2 = (uv + rng.normal(size=uv.shape)).astype(np.float32)
        start = _perturbed(cam, rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.005)   # a frame of motion
        res = motion_only_pnp(p2, X, cam, start.qvec, start.tvec, max_error_px=3.0, min_inliers=12)
        assert res is not None
        q, t, mask = res
        c = cam.with_pose(q, t).center
        gaps.append(np.linalg.norm(c - _least_squares_center(cam, p2[mask], X[mask], q, t)))
        C = pose_covariance(quat_to_rotmat(q), t, X[mask], cam.K)[:3, :3]
        sigmas.append(np.sqrt(np.trace(C)))
        d = c - cam.center
        nees.append(d @ np.linalg.solve(C, d))
    assert np.median(gaps) < 0.05 * np.median(sigmas), (np.median(gaps), np.median(sigmas))
    assert 1.5 < np.mean(nees) < 4.5, np.mean(nees)


def test_a_reseed_keeps_the_inliers_that_fit_the_registration_best():
    """A registration's pose rests on all its inliers and is far more precise than any one of
    them (XFeat at night: 1000-2000 inliers of 2.5 px median error, the pose 3-8 cm off): the
    2 x track_max_points it hands to tracking are the best-fitting ones (here: those with the
    smallest error against the ground truth), and the tracked pose from them is more accurate
    than from an even sample. Against ground truth: two thirds of the inliers carry 3 px of
    noise, one third 0.3 px."""
    from egoreg_ros.continuous import ContinuousLocalizer, Job, JobResult
    from egoreg_ros.localizer import PoseResult
    from egoreg_ros.pose.pnp import estimate_absolute_pose

    cam = _camera(11)
    n = 900
    X = _points_in_view(cam, n, seed=12)
    uv, _ = cam.project(X)
    rng = np.random.default_rng(13)
    sigma = np.where(np.arange(n) % 3 == 0, 0.3, 3.0)
    p2 = (uv + rng.normal(size=uv.shape) * sigma[:, None]).astype(np.float32)
    est = estimate_absolute_pose(p2, X, cam, max_error_px=12.0)    # the registration: every point
    assert est is not None and est.num_inliers > 0.95 * n

    class _Map:
        def xyz(self, ids):
            return X[np.asarray(ids)]

    class _Localizer:
        config = LocalizerConfig(track_max_points=50)
        map = _Map()

    cl = ContinuousLocalizer(_Localizer(), _Localizer.config, frontend=object())
    cl.tracker._history.append((0, np.zeros((480, 640), np.uint8)))      # the registered frame is the newest
    ids = np.arange(n)
    res = PoseResult(True, "", est.qvec, est.tvec, est.covariance, n, n, cam, ["db"],
                     inlier_points2d=p2, inlier_point_ids=ids)
    jr = cl.apply(JobResult(Job(0, 0.0, np.zeros((480, 640), np.uint8), cam), "register", res))
    assert jr.verdict == "provisional", (jr.verdict, jr.reason)
    seeded, q, t, _, origin = cl.tracker._pending
    assert origin.provisional and origin.kind == "register"
    assert len(seeded) == 100
    err_all = np.linalg.norm(p2 - uv, axis=1)
    err_kept = err_all[seeded.point_ids]
    assert np.median(err_kept) < 0.5 * np.median(err_all), (np.median(err_kept), np.median(err_all))
    # the tracked pose from the kept ones against the ground truth, and one from an even sample
    kept = motion_only_pnp(seeded.points2d, seeded.points3d, cam, est.qvec, est.tvec, 3.0)
    even = np.unique(np.linspace(0, n - 1, 100).round().astype(int))
    sample = motion_only_pnp(p2[even], X[even], cam, est.qvec, est.tvec, 3.0)
    e_kept = np.linalg.norm(cam.with_pose(kept[0], kept[1]).center - cam.center)
    e_even = np.linalg.norm(cam.with_pose(sample[0], sample[1]).center - cam.center)
    assert e_kept < 0.6 * e_even, (e_kept, e_even)

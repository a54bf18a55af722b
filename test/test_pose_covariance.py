"""The published pose covariance against Monte Carlo, and pycolmap's covariance convention.

The Monte-Carlo test is the issue's: a synthetic PnP problem with a known pose; its 2D
observations perturbed with Gaussian noise many times; each run's pose estimated by
pycolmap.estimate_and_refine_absolute_pose and turned into the node's PoseWithCovarianceStamped
(camera pose in the map, ROS order, rotation error about the map axes); the sample covariance
of the published poses compared with the published covariance. The same samples are also scored against the wrong
conventions (right-multiplicative rotation, full-angle tangent, no Cauchy correction,
body-axis rotation error), which must fail the same thresholds: the test tells them apart.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from egoreg_ros.geometry import quat_to_rotmat, rotmat_to_quat
from egoreg_ros.pose.covariance import (PYCOLMAP_LOSS_SCALE_PX, apply_pycolmap_perturbation,
    cauchy_covariance_factor, world_pose, world_pose_covariance)

pycolmap = pytest.importorskip("pycolmap")

RUNS = 400
# Thresholds set from measurement (problem seeds 0-5, sigma 0.5 and 1, 400 runs each): the
# published convention gives relative Frobenius errors 0.05-0.14 and sample/published diagonal
# ratios 0.87-1.17; each wrong convention has some diagonal ratio <= 0.72 or >= 1.49.
MAX_REL_FROBENIUS = 0.25
DIAG_RATIO = (0.75, 1.33)


def _problem(seed=0):
    rng = np.random.default_rng(seed)
    W, H, f = 640, 480, 600.0
    cam = pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[f, f, W / 2, H / 2])
    R_cw = Rotation.from_rotvec([1.0, -1.5, 0.7]).as_matrix()   # a large rotation mixes the axes
    t_cw = np.array([0.5, -0.2, 3.0])
    uv = rng.uniform([20, 20], [W - 20, H - 20], (50, 2))
    depth = rng.uniform(3, 7, 50)
    X_cam = np.c_[(uv[:, 0] - W / 2) / f * depth, (uv[:, 1] - H / 2) / f * depth, depth]
    X_world = (X_cam - t_cw) @ R_cw
    return rng, cam, R_cw, t_cw, uv, X_world


def _published(q, t, cov, sigma):
    """The message the node publishes for this pose: (camera centre, world_from_cam rotation, 6x6 covariance)."""
    from types import SimpleNamespace

    from egoreg_ros.ros.conversions import pose_msg
    msg = pose_msg(SimpleNamespace(qvec=q, tvec=t, covariance=cov), 0, "map", keypoint_noise_px=sigma)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    return (np.array([p.x, p.y, p.z]), Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(),
            np.array(msg.pose.covariance).reshape(6, 6))


def _monte_carlo(sigma, seed=0):
    pytest.importorskip("geometry_msgs")
    rng, cam, R_cw, t_cw, uv, X = _problem(seed)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = 12.0
    ref = pycolmap.AbsolutePoseRefinementOptions()
    R_wc_true, c_true = R_cw.T, -R_cw.T @ t_cw
    samples = {"map": [], "body": [], "pyc_left": [], "pyc_right": []}
    published, raw = [], []
    for _ in range(RUNS):
        r = pycolmap.estimate_and_refine_absolute_pose(uv + rng.normal(0, sigma, uv.shape), X, cam, est, ref,
                                                       return_covariance=True)
        R = r["cam_from_world"].rotation.matrix()
        t = r["cam_from_world"].translation
        q = rotmat_to_quat(R)
        c, R_wc, cov_published = _published(q, t, r["covariance"], sigma)
        dp = c - c_true
        samples["map"].append(np.r_[dp, Rotation.from_matrix(R_wc @ R_wc_true.T).as_rotvec()])
        samples["body"].append(np.r_[dp, Rotation.from_matrix(R_wc_true.T @ R_wc).as_rotvec()])
        samples["pyc_left"].append(np.r_[Rotation.from_matrix(R @ R_cw.T).as_rotvec(), t - t_cw])
        samples["pyc_right"].append(np.r_[Rotation.from_matrix(R_cw.T @ R).as_rotvec(), t - t_cw])
        published.append(cov_published)
        raw.append((q, t, r["covariance"]))
    return {k: np.cov(np.array(v).T) for k, v in samples.items()}, np.mean(published, axis=0), raw


def _score(sample, predicted):
    rel = np.linalg.norm(sample - predicted) / np.linalg.norm(predicted)
    ratios = np.diag(sample) / np.diag(predicted)
    return rel, ratios


def _passes(sample, predicted):
    rel, ratios = _score(sample, predicted)
    return rel < MAX_REL_FROBENIUS and np.all((ratios > DIAG_RATIO[0]) & (ratios < DIAG_RATIO[1]))


@pytest.fixture(scope="module", params=[0.5, 1.0], ids=["sigma0.5", "sigma1.0"])
def monte_carlo(request):
    return request.param, _monte_carlo(request.param)


def test_published_covariance_matches_monte_carlo(monte_carlo):
    sigma, (cov, published, _) = monte_carlo
    rel, ratios = _score(cov["map"], published)
    assert rel < MAX_REL_FROBENIUS, f"sigma {sigma}: relative Frobenius error {rel:.3f}"
    assert np.all((ratios > DIAG_RATIO[0]) & (ratios < DIAG_RATIO[1])), f"diagonal ratios {ratios}"
    # the cross terms matter: position/rotation correlations of the sample are reproduced
    corr = lambda C: C / np.sqrt(np.outer(np.diag(C), np.diag(C)))   # noqa: E731
    assert np.abs(corr(cov["map"]) - corr(published)).max() < 0.2


def test_wrong_conventions_fail_the_same_thresholds(monte_carlo):
    sigma, (cov, published, raw) = monte_carlo
    # rotation error about the camera (body) axes instead of the map axes
    assert not _passes(cov["body"], published)
    # pycolmap's raw covariance (x sigma^2 and the Cauchy factor) is left-multiplicative, half-angle:
    k = sigma ** 2 * cauchy_covariance_factor(sigma)
    C_pyc = k * np.mean([c for _, _, c in raw], axis=0)
    half = np.diag([0.5, 0.5, 0.5, 1, 1, 1])
    assert _passes(half @ cov["pyc_left"] @ half, C_pyc)
    assert not _passes(half @ cov["pyc_right"] @ half, C_pyc)      # right-multiplicative
    assert not _passes(cov["pyc_left"], C_pyc)                     # full-angle tangent
    if sigma >= 1.0:                                               # without the Cauchy correction
        assert not _passes(cov["map"], published / cauchy_covariance_factor(sigma))


@pytest.mark.slow
def test_transform_is_the_linearisation_of_the_pose_inversion():
    """Sample pycolmap tangent vectors from a known covariance, invert each pose exactly, compare."""
    rng = np.random.default_rng(5)
    R_cw = Rotation.from_rotvec([0.4, 2.0, -0.8]).as_matrix()
    t_cw = np.array([2.0, -1.0, 4.0])
    A = rng.normal(size=(6, 6))
    C = (A @ A.T + 6 * np.eye(6)) * 1e-7          # a full, correlated pycolmap covariance
    q = rotmat_to_quat(R_cw)
    errs = []
    for d in rng.multivariate_normal(np.zeros(6), C, size=20000):
        R, t = apply_pycolmap_perturbation(R_cw, t_cw, d)
        c = -R.T @ t
        errs.append(np.r_[c - (-R_cw.T @ t_cw), Rotation.from_matrix(R.T @ R_cw).as_rotvec()])
    S = np.cov(np.array(errs).T)
    P = world_pose_covariance(q, t_cw, C)
    assert np.linalg.norm(S - P) / np.linalg.norm(P) < 0.05
    np.testing.assert_allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_cauchy_factor_matches_numerical_integration():
    for sigma, a in [(0.3, 1.0), (1.0, 1.0), (2.0, 1.0), (1.0, 3.0)]:
        # independent evaluation of the sandwich ratio by quadrature over s = |r|^2 ~ sigma^2 chi2(2)
        p = lambda s: np.exp(-s / (2 * sigma ** 2)) / (2 * sigma ** 2)      # noqa: E731
        w = lambda s: 1 / (1 + s / a ** 2)                                  # noqa: E731
        dw = lambda s: -1 / a ** 2 / (1 + s / a ** 2) ** 2                  # noqa: E731
        Ew = quad(lambda s: w(s) * p(s), 0, np.inf)[0]
        A = Ew + quad(lambda s: dw(s) * s * p(s), 0, np.inf)[0]
        B = quad(lambda s: w(s) ** 2 * s / 2 * p(s), 0, np.inf)[0]
        assert cauchy_covariance_factor(sigma, a) == pytest.approx(B * Ew / A ** 2 / sigma ** 2, rel=1e-6)
    assert cauchy_covariance_factor(1e-3) == pytest.approx(1.0, abs=1e-4)   # least squares in the limit
    assert cauchy_covariance_factor(1.0, float("inf")) == 1.0


def test_loss_scale_constant_is_pycolmaps_default():
    assert pycolmap.AbsolutePoseRefinementOptions().loss_function_scale == PYCOLMAP_LOSS_SCALE_PX


def test_world_pose_is_the_inverse():
    q = rotmat_to_quat(Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix())
    t = np.array([1.0, 2.0, -3.0])
    c, q_wc = world_pose(q, t)
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = quat_to_rotmat(q), t
    T_wc = np.linalg.inv(T_cw)
    np.testing.assert_allclose(c, T_wc[:3, 3], atol=1e-12)
    np.testing.assert_allclose(quat_to_rotmat(q_wc), T_wc[:3, :3], atol=1e-12)

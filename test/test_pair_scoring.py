"""Pair scoring: F_gt, the inlier rule, F success, the oracle figure."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from egoreg_ros.eval import pairs as ps
from egoreg_ros.geometry import CameraPose, rotmat_to_quat
from egoreg_ros.io.files import InputError
from conftest import require_data


def _two_cameras():
    K = dict(width=800, height=600, fx=700.0, fy=700.0, cx=399.5, cy=299.5)
    c1 = CameraPose("a", **K)
    R = cv2.Rodrigues(np.array([0.05, -0.2, 0.03]))[0]
    c2 = CameraPose("b", **K).with_pose(rotmat_to_quat(R), np.array([-1.0, 0.1, 0.2]))
    return c1, c2


def _scene(rng, n=60):
    c1, c2 = _two_cameras()
    X = np.c_[rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(6, 12, n)]
    x1, _ = c1.project(X)
    x2, _ = c2.project(X)
    return c1, c2, x1, x2


def test_fundamental_from_cameras_and_8point_agree_on_exact_points():
    rng = np.random.default_rng(0)
    c1, c2, x1, x2 = _scene(rng)
    F = ps.fundamental_from_cameras(c1, c2)
    d2, d1 = ps.epipolar_distances(F, x1, x2)
    assert max(d1.max(), d2.max()) < 1e-6
    F8 = ps.fundamental_8point(x1, x2)
    d2, d1 = ps.epipolar_distances(F8, x1, x2)
    assert max(d1.max(), d2.max()) < 1e-4


def test_epipolar_distance_by_hand():
    # F of a pure x-translation with identity intrinsics: epipolar lines are horizontal, y2 = y1
    F = np.array([[0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    d2, d1 = ps.epipolar_distances(F, np.array([[5.0, 2.0]]), np.array([[9.0, 5.0]]))
    np.testing.assert_allclose([d2[0], d1[0]], [3.0, 3.0])


def test_inlier_rule_and_f_success():
    rng = np.random.default_rng(1)
    c1, c2, x1, x2 = _scene(rng, 200)
    F = ps.fundamental_from_cameras(c1, c2)
    good = np.hstack([x1[:120], x2[:120] + rng.normal(0, 0.3, (120, 2))])
    # wrong partners: shuffled second points, far from their epipolar lines
    wrong = np.hstack([x1[120:], x2[120:][rng.permutation(80)]])
    m = np.vstack([good, wrong])
    mask = ps.inlier_mask(F, m)
    assert mask[:120].all()
    d2, d1 = ps.epipolar_distances(F, wrong[:, :2], wrong[:, 2:])
    np.testing.assert_array_equal(mask[120:], np.maximum(d1, d2) < ps.INLIER_PX)
    corrs = np.hstack([x1, x2])
    s = ps.score_matches(F, m, corrs)
    assert s.matches == 200 and s.inliers == int(mask.sum()) and s.f_success and s.f_error < 2.0
    bad = ps.score_matches(F, wrong, corrs)
    assert not bad.f_success
    assert ps.score_matches(F, good[:5], corrs).f_error == np.inf       # too few for MAGSAC


def test_random_inlier_ratio_matches_band_area():
    # horizontal epipolar lines (pure x-translation): a random pair is an inlier when
    # |y1 - y2| < 4; for y uniform on [0, 100) that has probability 1 - (1 - 0.04)^2 = 0.0784
    F = np.array([[0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    rng = np.random.default_rng(3)
    kp = rng.uniform(0, 100, (5000, 2))
    assert abs(ps.random_inlier_ratio(F, kp, kp, samples=50000) - 0.0784) < 0.005


def test_oracle_count_by_hand():
    corrs = np.array([[10.0, 10, 50, 50], [100, 100, 200, 200], [30, 30, 70, 70]])
    kp1 = np.array([[11.0, 12.0], [100, 103.5], [300, 300]])
    kp2 = np.array([[50.0, 52.0], [205, 200], [70, 70]])
    # pair 0: both within 4 px; pair 1: image 2 is 5 px off; pair 2: no keypoint in image 1
    assert ps.oracle_count(corrs, kp1, kp2) == 1


def test_load_pair_and_errors(tmp_path):
    d = tmp_path / "WGLBS_test"
    d.mkdir()
    img = np.zeros((20, 30), np.uint8)
    cv2.imwrite(str(d / "01.png"), img)
    cv2.imwrite(str(d / "02.jpg"), img)
    np.savetxt(d / "corrs.txt", np.arange(40).reshape(10, 4))
    p = ps.load_pair(d)
    assert p.category == "WGLBS" and p.corrs.shape == (10, 4) and p.image2.shape == (20, 30)
    assert ps.list_pairs(tmp_path) == [d]
    (d / "corrs.txt").write_text("1 2 3 4\n")
    with pytest.raises(InputError):
        ps.load_pair(d)
    with pytest.raises(InputError):
        ps.list_pairs(tmp_path / "nope")


def test_wxbs_ground_truth_is_self_consistent(shared_data):
    """F_gt from corrs.txt leaves its own points within a few pixels (alupka excepted, see README)."""
    for d in ps.list_pairs(require_data(shared_data / "pairs")):
        pr = ps.load_pair(d)
        F = ps.fundamental_8point(pr.corrs[:, :2], pr.corrs[:, 2:])
        d2, d1 = ps.epipolar_distances(F, pr.corrs[:, :2], pr.corrs[:, 2:])
        if pr.name != "WGLBS_alupka":
            assert np.median(np.maximum(d1, d2)) < ps.INLIER_PX, pr.name

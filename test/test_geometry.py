"""Rotations, cameras.csv, PnP and the similarity alignment against independent computations."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egoreg_ros.pose.alignment import alignment_residuals, estimate_similarity
from egoreg_ros.geometry import CameraPose, quat_to_rotmat, rotmat_to_quat
from egoreg_ros.io.cameras import CamerasFileError, read_cameras_csv, write_cameras_csv
from egoreg_ros.pose.pnp import estimate_absolute_pose


def test_quaternions_match_scipy():
    for q_xyzw in Rotation.random(50, random_state=3).as_quat():
        R = Rotation.from_quat(q_xyzw).as_matrix()
        q = np.array([q_xyzw[3], *q_xyzw[:3]])
        assert np.allclose(quat_to_rotmat(q), R, atol=1e-12)
        q2 = rotmat_to_quat(R)
        assert np.allclose(quat_to_rotmat(q2), R, atol=1e-10) and q2[0] >= 0
    # a non-unit quaternion is the same rotation; -q is the same rotation (and comes back with qw >= 0)
    q = np.array([0.3, -0.5, 0.1, 0.8])
    R = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    assert np.allclose(quat_to_rotmat(3.0 * q), R, atol=1e-12)
    assert np.allclose(rotmat_to_quat(quat_to_rotmat(-q)), q / np.linalg.norm(q), atol=1e-10)


def test_cameras_csv_round_trip_and_errors(tmp_path):
    cams = [CameraPose(f"im{i}.jpg", 640, 480, 500.0 + i, 501.0, 319.5, 239.5,
                       rotmat_to_quat(Rotation.random(random_state=i).as_matrix()), np.array([i, -1.0, 2.5]))
            for i in range(3)]
    write_cameras_csv(tmp_path / "c.csv", cams)
    back = read_cameras_csv(tmp_path / "c.csv")
    assert list(back) == [c.name for c in cams]
    for c in cams:
        b = back[c.name]
        assert np.allclose(b.R, c.R) and np.allclose(b.tvec, c.tvec) and b.fx == c.fx
        assert np.allclose(b.center, -c.R.T @ c.tvec)
    (tmp_path / "bad.csv").write_text("name,width,height,fx\nA,1,2,3\n")
    with pytest.raises(CamerasFileError, match="missing columns"):
        read_cameras_csv(tmp_path / "bad.csv")
    with pytest.raises(CamerasFileError, match="not found"):
        read_cameras_csv(tmp_path / "nope.csv")


def _random_pose(rng):
    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    return R, rng.normal(size=3)


def test_pnp_recovers_known_pose_with_outliers():
    rng = np.random.default_rng(0)
    cam = CameraPose("q", 640, 480, 520.0, 520.0, 319.5, 239.5)
    R = Rotation.from_euler("xyz", [5, -20, 3], degrees=True).as_matrix()
    t = np.array([0.3, -0.2, 6.0])
    cam_gt = cam.with_pose(rotmat_to_quat(R), t)
    X = rng.uniform([-3, -2, -2], [3, 2, 2], (300, 3))
    uv, z = cam_gt.project(X)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    X, uv = X[ok], uv[ok] + rng.normal(0, 0.5, (ok.sum(), 2))
    n_out = len(X) // 3
    uv[:n_out] = rng.uniform([0, 0], [640, 480], (n_out, 2))   # a third are outliers
    est = estimate_absolute_pose(uv, X, cam, max_error_px=4.0)
    assert est is not None
    assert np.degrees(np.arccos(np.clip((np.trace(est.camera.with_pose(est.qvec, est.tvec).R.T @ R) - 1) / 2, -1, 1))) < 0.2
    assert np.linalg.norm(cam.with_pose(est.qvec, est.tvec).center - cam_gt.center) < 0.03
    assert est.inlier_mask[n_out:].mean() > 0.95 and est.inlier_mask[:n_out].mean() < 0.1
    assert est.covariance.shape == (6, 6) and np.all(np.linalg.eigvalsh(est.covariance) > 0)


def test_pnp_pixel_convention_is_exact():
    """Noise-free points projected in the OpenCV convention give back the pose exactly
    (a missing half-pixel shift would bias it)."""
    rng = np.random.default_rng(5)
    cam = CameraPose("q", 200, 100, 150.0, 150.0, 99.5, 49.5)
    cam_gt = cam.with_pose(rotmat_to_quat(np.eye(3)), np.array([0.0, 0.0, 2.0]))
    X = rng.uniform([-0.5, -0.3, -0.5], [0.5, 0.3, 0.5], (100, 3))
    uv, _ = cam_gt.project(X)
    est = estimate_absolute_pose(uv, X, cam, max_error_px=1.0)
    assert np.abs(est.tvec - cam_gt.tvec).max() < 1e-6


def test_similarity_recovers_known_transform():
    rng = np.random.default_rng(2)
    R = Rotation.random(random_state=7).as_matrix()
    s, t = 3.7, np.array([10.0, -4.0, 2.0])
    c_src = rng.normal(size=(12, 3)) * 5
    R_src = np.array([_random_pose(rng)[0] for _ in range(12)])
    c_dst = s * c_src @ R.T + t
    R_dst = R_src @ R.T
    sim = estimate_similarity(c_src, c_dst, R_src, R_dst)
    assert np.isclose(sim.scale, s) and np.allclose(sim.R, R, atol=1e-9) and np.allclose(sim.t, t, atol=1e-8)
    res = alignment_residuals(sim, c_src, c_dst, R_src, R_dst)
    assert res["center_rms_m"] < 1e-8 and res["rotation_max_deg"] < 1e-5
    # a pose transformed with the similarity equals the destination pose
    Rn, tn = sim.transform_pose(R_src[0], -R_src[0] @ c_src[0])
    assert np.allclose(Rn, R_dst[0]) and np.allclose(-Rn.T @ tn, c_dst[0])


def test_orientations_fix_rotation_about_a_straight_drive():
    """Collinear centres leave the roll about their line free; orientations determine it."""
    rng = np.random.default_rng(3)
    R = Rotation.from_euler("zyx", [30, 10, 70], degrees=True).as_matrix()
    s, t = 0.5, np.array([1.0, 2.0, 3.0])
    c_src = np.outer(np.linspace(0, 20, 15), [1.0, 0.2, 0.0])
    R_src = np.array([Rotation.from_euler("y", a, degrees=True).as_matrix() for a in np.linspace(-5, 5, 15)])
    c_dst = s * c_src @ R.T + t + rng.normal(0, 0.01, (15, 3))  # GPS-like noise on the true centres
    R_dst = R_src @ R.T
    sim = estimate_similarity(c_src, c_dst, R_src, R_dst)
    assert np.degrees(Rotation.from_matrix(sim.R.T @ R).magnitude()) < 0.05
    only_centres = estimate_similarity(c_src, c_dst)
    assert alignment_residuals(only_centres, c_src, c_dst)["center_rms_m"] < 0.03  # centres fit (noise level)...
    assert np.degrees(Rotation.from_matrix(only_centres.R.T @ R).magnitude()) > 1.0  # ...orientation does not


def test_permutation_test_separates_real_poses_from_chance():
    """Random 2D-3D pairs: RANSAC still finds a pose that a few agree with, at the chance
    ratio; real correspondences diluted by 90 % random ones beat chance many times over."""
    from egoreg_ros.pose.chance import chance_inlier_ratio
    rng = np.random.default_rng(11)
    cam = CameraPose("q", 640, 480, 500.0, 500.0, 319.5, 239.5)
    cam_gt = cam.with_pose(rotmat_to_quat(Rotation.from_euler("y", 10, degrees=True).as_matrix()),
                           np.array([0.0, 0.0, 8.0]))
    X = rng.uniform([-4, -3, -1], [4, 3, 1], (1500, 3))
    uv, _ = cam_gt.project(X)
    uv += rng.normal(0, 0.7, uv.shape)
    real = np.zeros(len(X), bool)
    real[:150] = True
    uv[~real] = rng.uniform([0, 0], [640, 480], ((~real).sum(), 2))   # 90 % wrong matches
    est = estimate_absolute_pose(uv, X, cam, max_error_px=8.0)
    chance = chance_inlier_ratio(uv, X, cam, 8.0)
    assert est.num_inliers / len(X) > 4 * chance
    assert np.linalg.norm(cam.with_pose(est.qvec, est.tvec).center - cam_gt.center) < 0.2
    # all wrong: the best pose is at chance level
    uv_rand = rng.uniform([0, 0], [640, 480], (1500, 2))
    est_rand = estimate_absolute_pose(uv_rand, X, cam, max_error_px=8.0)
    chance_rand = chance_inlier_ratio(uv_rand, X, cam, 8.0)
    assert est_rand is None or est_rand.num_inliers / 1500 < 2.0 * chance_rand


def test_ransac_trial_count_is_colmaps_rule():
    from egoreg_ros.pose.chance import ransac_trials_for
    # by hand: 3 x log(1 - 0.99999) / log(1 - 0.4^3) = 3 x 174.07 -> 523
    assert ransac_trials_for(0.4) == 523
    assert ransac_trials_for(0.5) == int(np.ceil(3 * np.log(1e-5) / np.log(1 - 0.125)))
    assert ransac_trials_for(0.05) == 10000 and ransac_trials_for(0.0) == 10000   # capped
    assert ransac_trials_for(1.0) == 1


def test_permutation_test_with_bounded_trials_takes_the_same_decision():
    """The localizer asks only whether chance reaches ratio / margin: with the trials that
    suffice for that (fewer), the decision is the one the full 10,000 trials give."""
    from egoreg_ros.pose.chance import chance_inlier_ratio
    rng = np.random.default_rng(5)
    cam = CameraPose("q", 640, 480, 500.0, 500.0, 319.5, 239.5)
    cam_gt = cam.with_pose(np.array([1.0, 0, 0, 0]), np.array([0.0, 0.0, 8.0]))
    X = rng.uniform([-4, -3, -1], [4, 3, 1], (1500, 3))
    uv_true, _ = cam_gt.project(X)
    margin = 2.0
    for real_fraction in (0.6, 0.2, 0.0):
        uv = uv_true + rng.normal(0, 0.7, uv_true.shape)
        wrong = rng.random(len(X)) >= real_fraction
        uv[wrong] = rng.uniform([0, 0], [640, 480], (wrong.sum(), 2))
        est = estimate_absolute_pose(uv, X, cam, max_error_px=8.0)
        ratio = est.num_inliers / len(X) if est is not None else 0.0
        full = chance_inlier_ratio(uv, X, cam, 8.0)
        bounded = chance_inlier_ratio(uv, X, cam, 8.0, decide_at=ratio / margin)
        assert (ratio >= margin * full) == (ratio >= margin * bounded), (real_fraction, ratio, full, bounded)
        assert (ratio >= margin * full) == (real_fraction > 0)

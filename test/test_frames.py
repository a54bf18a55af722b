"""pose/frames.py: the base-frame pose through a known extrinsic, its covariance, map -> odom;
checked against ground truth built independently (scipy rotations, Monte Carlo)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egoreg_ros.pose import frames as F


def _rig(seed=0):
    rng = np.random.default_rng(seed)
    # ground truth: base_link in the map, and the head camera on the rig (optical frame: z forward)
    R_mb = Rotation.from_euler("z", rng.uniform(-3, 3))
    p_mb = rng.normal(size=3) * 5
    R_bc = Rotation.from_euler("zyx", [-90, 0, -90], degrees=True) * Rotation.from_rotvec(rng.normal(size=3) * 0.1)
    t_bc = np.array([0.12, -0.03, 1.65])
    return R_mb, p_mb, R_bc, t_bc


def test_base_pose_from_the_camera_pose_matches_ground_truth():
    R_mb, p_mb, R_bc, t_bc = _rig()
    # the camera pose a localizer would publish: map_from_camera = map_from_base * base_from_camera
    R_mc = R_mb * R_bc
    c = p_mb + R_mb.apply(t_bc)
    qx, qy, qz, qw = R_bc.as_quat()
    base_to_camera = [*t_bc, qx, qy, qz, qw]
    q_mc = R_mc.as_quat()[[3, 0, 1, 2]]
    p, q, _ = F.base_pose(c, q_mc, np.eye(6) * 1e-4, F.from_xyz_xyzw(base_to_camera))
    np.testing.assert_allclose(p, p_mb, atol=1e-12)
    got = Rotation.from_quat(q[[1, 2, 3, 0]])
    assert (got.inv() * R_mb).magnitude() < 1e-12


@pytest.mark.slow
def test_base_covariance_matches_monte_carlo():
    R_mb, p_mb, R_bc, t_bc = _rig(1)
    R_mc = R_mb * R_bc
    c = p_mb + R_mb.apply(t_bc)
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6)) * 0.01
    cov = A @ A.T
    T_bc = F.matrix(R_bc.as_matrix(), t_bc)
    _, _, cov_b = F.base_pose(c, R_mc.as_quat()[[3, 0, 1, 2]], cov, T_bc)
    # sample the camera pose error in the published convention, carry each sample to the base
    errs = rng.multivariate_normal(np.zeros(6), cov, 20000)
    samples = []
    for e in errs:
        R = Rotation.from_rotvec(e[3:]) * R_mc
        T = F.map_from_base(F.matrix(R.as_matrix(), c + e[:3]), T_bc)
        dtheta = (Rotation.from_matrix(T[:3, :3]) * R_mb.inv()).as_rotvec()
        samples.append(np.concatenate([T[:3, 3] - p_mb, dtheta]))
    mc = np.cov(np.array(samples).T)
    assert np.abs(mc - cov_b).max() < 0.05 * np.abs(cov_b).max()
    assert np.abs(cov - cov_b).max() > 0.2 * np.abs(cov_b).max()      # the lever arm matters here


def test_map_to_odom_composes_back_to_the_base_pose():
    R_mb, p_mb, _, _ = _rig(3)
    T_mb = F.matrix(R_mb.as_matrix(), p_mb)
    T_ob = F.matrix(Rotation.from_euler("z", 0.3).as_matrix(), [2.0, -1.0, 0.0])   # drifting odometry
    T_mo = F.map_from_odom(T_mb, T_ob)
    np.testing.assert_allclose(T_mo @ T_ob, T_mb, atol=1e-12)


def test_node_messages_carry_the_base_pose_and_the_tf():
    """The node's message builders: ~/pose for base_frame_id and the map -> base / map -> odom
    TransformStamped, from a localizer result (cam_from_world), against the rig's ground truth."""
    import pytest
    pytest.importorskip("geometry_msgs")
    from types import SimpleNamespace
    from egoreg_ros.ros.conversions import pose_msg, time_msg, transform_matrix, transform_stamped
    R_mb, p_mb, R_bc, t_bc = _rig(4)
    R_mc = R_mb * R_bc
    c = p_mb + R_mb.apply(t_bc)
    R_cw = R_mc.inv()
    res = SimpleNamespace(qvec=R_cw.as_quat()[[3, 0, 1, 2]], tvec=-R_cw.apply(c), covariance=np.eye(6) * 1e-6)
    qx, qy, qz, qw = R_bc.as_quat()
    T_bc = F.from_xyz_xyzw([*t_bc, qx, qy, qz, qw])
    msg = pose_msg(res, 123, "map", base_from_camera=T_bc)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], p_mb, atol=1e-9)
    assert (Rotation.from_quat([o.x, o.y, o.z, o.w]).inv() * R_mb).magnitude() < 1e-9
    cam = pose_msg(res, 123, "map")
    np.testing.assert_allclose([cam.pose.pose.position.x, cam.pose.pose.position.y, cam.pose.pose.position.z], c,
                               atol=1e-9)
    # TF: map -> base_link, and map -> odom given a drifting odom -> base_link
    T_mb = F.from_pose([p.x, p.y, p.z], [o.w, o.x, o.y, o.z])
    tf = transform_stamped("map", "base_link", time_msg(123), T_mb)
    assert (tf.header.frame_id, tf.child_frame_id, tf.header.stamp.nanosec) == ("map", "base_link", 123)
    np.testing.assert_allclose(transform_matrix(tf.transform), F.matrix(R_mb.as_matrix(), p_mb), atol=1e-9)
    T_ob = F.matrix(Rotation.from_euler("z", -0.2).as_matrix(), [0.5, 1.5, 0.0])
    tf_odom = transform_stamped("map", "odom", time_msg(123), F.map_from_odom(T_mb, T_ob))
    np.testing.assert_allclose(transform_matrix(tf_odom.transform) @ T_ob, F.matrix(R_mb.as_matrix(), p_mb), atol=1e-9)

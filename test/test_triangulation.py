"""map.triangulation: points for a second feature set, triangulated with known poses held fixed.

A synthetic scene with ground truth: random 3D points seen by four cameras on an arc,
projected with noise; every image also has clutter keypoints that match nothing, and the
pairwise matches contain wrong pairings. The triangulated points are compared with the truth.
"""
from __future__ import annotations

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from egoreg_ros.geometry import CameraPose, rotmat_to_quat  # noqa: E402
from egoreg_ros.features.base import Features  # noqa: E402
from egoreg_ros.map.triangulation import (covisible_pairs, epipolar_errors_px,  # noqa: E402
                                          triangulate_features)

NOISE_PX = 0.5
W, H, F = 640, 480, 500.0


def look_at(center: np.ndarray, name: str) -> CameraPose:
    z = -center / np.linalg.norm(center)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return CameraPose(name, W, H, F, F, (W - 1) / 2, (H - 1) / 2, rotmat_to_quat(R), -R @ center)


def make_reconstruction(cams: list[CameraPose]):
    rec = pycolmap.Reconstruction()
    for i, c in enumerate(cams, start=1):
        cam = c.to_pycolmap()
        cam.camera_id = i
        rec.add_camera_with_trivial_rig(cam)
        image = pycolmap.Image(name=c.name, keypoints=np.zeros((0, 2)), camera_id=i, image_id=i)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.tvec))
    return rec


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    X = rng.uniform([-2.0, -1.5, -1.0], [2.0, 1.5, 1.0], (1500, 3))
    angles = np.deg2rad([-20.0, -7.0, 7.0, 20.0])
    cams = [look_at(np.array([6 * np.sin(a), 0.3 * i, -6 * np.cos(a)]), f"im{i}.jpg")
            for i, a in enumerate(angles)]
    feats, truth = {}, {}
    for c in cams:
        uv, z = c.project(X)
        vis = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1))
        clutter = rng.uniform([0, 0], [W - 1, H - 1], (len(vis) // 5, 2))
        kp = np.vstack([uv[vis] + rng.normal(0, NOISE_PX, (len(vis), 2)), clutter])
        gt = np.r_[vis, np.full(len(clutter), -1)]
        order = rng.permutation(len(kp))
        kp, gt = kp[order], gt[order]
        n = len(kp)
        feats[c.name] = Features(kp.astype(np.float32), np.ones(n, np.float32), np.zeros(n, np.float32),
                                 np.zeros((n, 64), np.float32), np.ones(n, np.float32), (W, H), "xfeat")
        truth[c.name] = gt
    matches = {}
    for a, b in [(a.name, b.name) for i, a in enumerate(cams) for b in cams[i + 1:]]:
        ga, gb = truth[a], truth[b]
        _, ia, ib = np.intersect1d(ga[ga >= 0], gb[gb >= 0], return_indices=True)
        ia, ib = np.flatnonzero(ga >= 0)[ia], np.flatnonzero(gb >= 0)[ib]
        good = np.stack([ia, ib], 1)
        # 10 % wrong pairings between real keypoints; clutter keypoints stay unmatched
        nb = len(good) // 10
        bad = np.stack([rng.choice(np.flatnonzero(ga >= 0), nb), rng.choice(np.flatnonzero(gb >= 0), nb)], 1)
        m = np.r_[good, bad]
        if rng.random() < 0.5:   # either key order is accepted
            matches[(b, a)] = m[:, ::-1]
        else:
            matches[(a, b)] = m
    rec = make_reconstruction(cams)
    return X, cams, feats, truth, matches, rec


@pytest.fixture(scope="module")
def result(scene):
    X, cams, feats, truth, matches, rec = scene
    return triangulate_features(rec, feats, matches)


def test_triangulated_points_match_ground_truth(scene, result):
    X, cams, feats, truth, matches, rec = scene
    errs, wrong = [], 0
    for name, ids in result.point3D_ids.items():
        has = ids >= 0
        gt = truth[name][has]
        assert np.all(gt >= 0), "a clutter keypoint (matched to nothing) got a 3D point"
        d = np.linalg.norm(result.xyz[ids[has]] - X[gt], axis=1)
        wrong += int(np.sum(d > 0.2))
        errs.append(d)
    errs = np.concatenate(errs)
    # depth uncertainty ~ Z^2 sigma / (f B) = 36 * 0.5 / (500 * 1.4) = 0.026 m for the closest pair
    assert np.median(errs) < 0.02
    assert np.percentile(errs, 95) < 0.06
    assert wrong <= 0.01 * len(errs), f"{wrong} of {len(errs)} observations on a wrong 3D point"


def test_coverage_and_merged_tracks(scene, result):
    X, cams, feats, truth, matches, rec = scene
    seen = np.zeros(len(X), int)
    for name in feats:
        g = truth[name]
        seen[g[g >= 0]] += 1
    # every true keypoint of a point seen twice or more has a 3D point, and all its
    # observations share one id (tracks were merged, not split into pairwise points)
    covered, ids_per_point = 0, {}
    total = 0
    for name, ids in result.point3D_ids.items():
        g = truth[name]
        sel = (g >= 0) & (seen[np.maximum(g, 0)] >= 2)
        total += int(sel.sum())
        covered += int(np.sum(ids[sel] >= 0))
        for p, i in zip(g[sel], ids[sel]):
            if i >= 0:
                ids_per_point.setdefault(int(p), set()).add(int(i))
    assert covered >= 0.95 * total
    single = np.mean([len(s) == 1 for s in ids_per_point.values()])
    assert single >= 0.97
    assert result.num_observations == covered
    assert np.all(result.track_lengths >= 2)
    assert np.all(result.reprojection_error < 4.0)


def test_reprojection_in_opencv_pixels(scene, result):
    """Reproject with CameraPose (OpenCV convention): the half-pixel shift is handled."""
    X, cams, feats, truth, matches, rec = scene
    for c in cams:
        ids = result.point3D_ids[c.name]
        has = ids >= 0
        uv, _ = c.project(result.xyz[ids[has]])
        r = np.linalg.norm(uv - feats[c.name].keypoints[has], axis=1)
        assert np.median(r) < 2 * NOISE_PX


def test_input_untouched_and_unknown_images(scene):
    X, cams, feats, truth, matches, rec = scene
    extra = dict(feats)
    extra["not_in_map.jpg"] = feats["im0.jpg"]
    m = dict(matches)
    m[("im0.jpg", "not_in_map.jpg")] = np.stack([np.arange(50), np.arange(50)], 1)
    res = triangulate_features(rec, extra, m, min_track_length=3)
    assert np.all(res.point3D_ids["not_in_map.jpg"] == -1)
    assert np.all(res.track_lengths >= 3)
    assert rec.num_points3D() == 0 and all(im.num_points2D() == 0 for im in rec.images.values())


def test_epipolar_errors(scene):
    X, cams, feats, truth, matches, rec = scene
    a, b = cams[0], cams[3]
    uv_a, _ = a.project(X[:50])
    uv_b, _ = b.project(X[:50])
    exact = epipolar_errors_px(rec, 1, 4, uv_a + 0.5, uv_b + 0.5)
    assert np.max(exact) < 1e-6
    wrong = epipolar_errors_px(rec, 1, 4, uv_a + 0.5, uv_b[::-1] + 0.5)
    assert np.median(wrong) > 10


def test_covisible_pairs():
    cams = [look_at(np.array([6 * np.sin(a), 0.0, -6 * np.cos(a)]), f"c{i}.jpg")
            for i, a in enumerate(np.deg2rad([-10.0, 0.0, 10.0]))]
    rec = make_reconstruction(cams)
    for image in rec.images.values():
        image.points2D = pycolmap.Point2DList([pycolmap.Point2D(np.array([1.0, 1.0])) for _ in range(40)])
    nxt = {1: 0, 2: 0, 3: 0}

    def add(images):
        track = pycolmap.Track()
        for i in images:
            track.add_element(i, nxt[i])
            nxt[i] += 1
        rec.add_point3D(np.zeros(3), track, np.zeros(3, np.uint8))

    for _ in range(20):
        add([1, 2])
    for _ in range(5):
        add([2, 3])
    for _ in range(10):
        add([1, 2, 3])
    assert covisible_pairs(rec, min_shared=1) == [("c0.jpg", "c1.jpg", 30), ("c1.jpg", "c2.jpg", 15),
                                                  ("c0.jpg", "c2.jpg", 10)]
    assert covisible_pairs(rec, min_shared=12) == [("c0.jpg", "c1.jpg", 30), ("c1.jpg", "c2.jpg", 15)]

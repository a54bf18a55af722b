"""Per-database-image verification before pooling (issue 13): a retrieved image whose 2D-3D
matches support no pose of their own contributes nothing; an overlapping one is kept."""
from dataclasses import replace

import numpy as np
import pytest

from egoreg_ros.config import LocalizerConfig
from egoreg_ros.localizer import ImageMatches, Localizer
from egoreg_ros.pose.verification import verify_image_matches

from mapfactory import Scene


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    scene = Scene(seed=1)
    map_dir = scene.write_map(tmp_path_factory.mktemp("maps") / "m")
    q = scene.query_camera(x=1.0, yaw_deg=5)
    f, pid = scene.observe(q, n_clutter=0)
    rng = np.random.default_rng(3)
    seen = np.flatnonzero(pid >= 0)
    # an overlapping image: 60 right 2D-3D matches and 40 wrong ones (its other keypoints)
    right = rng.choice(seen, 60, replace=False)
    wrong_q = rng.choice(np.setdiff1d(seen, right), 40, replace=False)
    overlap = ImageMatches("overlap.png", np.concatenate([right, wrong_q]),
                           np.concatenate([pid[right], rng.choice(scene.ids, 40)]))
    # an unrelated image: as many matches, every one to a 3D point the query does not see there
    uq = rng.choice(seen, 150, replace=False)
    unrelated = ImageMatches("unrelated.png", uq, rng.permutation(pid[uq]))
    return scene, map_dir, q, f, overlap, unrelated, right


def test_verification_keeps_the_overlapping_image_and_its_right_matches(setup):
    scene, map_dir, q, f, overlap, unrelated, right = setup
    loc = Localizer(LocalizerConfig(map_path=str(map_dir)))
    mask = verify_image_matches(f.keypoints[overlap.query_idx], loc.map.xyz(overlap.point3D_ids), q, 12)
    assert mask is not None and mask.shape == (100,)
    assert mask[:60].mean() > 0.9 and mask[60:].mean() < 0.2     # the right matches are the inliers
    assert verify_image_matches(f.keypoints[unrelated.query_idx], loc.map.xyz(unrelated.point3D_ids), q, 12) is None
    # an inlier ratio floor rejects the overlapping image once its right matches are too few a fraction
    assert verify_image_matches(f.keypoints[overlap.query_idx], loc.map.xyz(overlap.point3D_ids), q, 12,
                                min_inlier_ratio=0.8) is None


def test_pose_from_verified_images_pools_only_the_images_that_pass(setup):
    scene, map_dir, q, f, overlap, unrelated, right = setup
    cfg = LocalizerConfig(map_path=str(map_dir), verify_inliers_only=False)
    loc = Localizer(replace(cfg, verify_min_inliers=12))
    res = loc.pose_from_matches(f.keypoints, [unrelated, overlap], q)
    assert res.success, res.reason
    assert res.retrieved == ["unrelated.png", "overlap.png"] and res.verified == ["overlap.png"]
    assert res.num_matches == 100                               # the unrelated image's 150 are not pooled
    assert np.linalg.norm(q.with_pose(res.qvec, res.tvec).center - q.center) < 0.05
    # pooling the inliers only: the overlapping image's wrong matches go too
    only = loc.pose_from_matches(f.keypoints, [unrelated, overlap], q,
                                 config=replace(cfg, verify_min_inliers=12, verify_inliers_only=True))
    assert only.success and 55 <= only.num_matches <= 64, only.num_matches
    # without verification both images are pooled
    plain = loc.pose_from_matches(f.keypoints, [unrelated, overlap], q, config=replace(cfg, verify_min_inliers=0))
    assert plain.num_matches > 240 and plain.verified == []      # 250 less duplicate pairs
    # no image passes: a clear reason, no pose
    none = loc.pose_from_matches(f.keypoints, [unrelated], q)
    assert not none.success and "passed verification" in none.reason

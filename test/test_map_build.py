"""Map building options on the synthetic landmark: pair selection for large collections
(retrieval pairs, sequential), XFeat features triangulated at fixed SfM poses, and the
registration those give, against the exact ground truth.

Measured (small preset, XFeat at 640 px, mutual-NN pairs for triangulation): 22424 of 53270
XFeat keypoints got a 3D point; they reproject into the ground-truth cameras with median
1.14 px, 90th percentile 2.99 px; XFeat registers 26 of the 33 steady night frames that see
the landmark within 2 m (median 0.42 m). Asserted with margin: > 20 % with a point, median
< 2 px, p90 < 5 px, >= 60 % within 2 m."""
import numpy as np
import pytest

from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.cli import main
from egoreg_ros.config import LocalizerConfig
from egoreg_ros.eval.accuracy import evaluate
from egoreg_ros.localizer import Localizer
from egoreg_ros.map.format import LocalizationMap
from egoreg_ros.registration import intrinsics_lookup, register_frames
from egoreg_ros.io.sources import image_folder_frames

from conftest import registrable_frames


def _centres_ok(map_dir, gt, tol=0.1):
    m = LocalizationMap(map_dir)
    err = [np.linalg.norm(m.cameras[n].center - gt[n].center) for n in m.cameras]
    return m, max(err) < tol


@pytest.mark.parametrize("matching", ["retrieval", "sequential"])
def test_pair_selection_modes_reconstruct_the_landmark(synthetic_scene, tmp_path, matching):
    cams = synthetic_scene / "cameras.csv"
    out = tmp_path / "m"
    assert main(["-q", "map", "build", "--images", str(synthetic_scene / "images"), "--cameras", str(cams),
                 "--align", str(cams), "--matching", matching, "--out", str(out)]) == 0
    gt = read_cameras_csv(cams)
    m, ok = _centres_ok(out, gt)
    assert m.manifest["stats"]["matching"] == matching
    assert m.manifest["stats"]["registered_images"] >= 0.8 * len(gt) and ok


@pytest.fixture(scope="module")
def xfeat_map(synthetic_xfeat_map):
    return synthetic_xfeat_map


def test_xfeat_keypoints_get_3d_points_on_the_landmark(xfeat_map, synthetic_scene):
    m = LocalizationMap(xfeat_map)
    info = m.summary()["features"]["xfeat"]
    assert info["with 3D point"] > 0.2 * info["keypoints"]
    # the triangulated XFeat points reproject onto their keypoints in the ground-truth cameras
    gt = read_cameras_csv(synthetic_scene / "cameras.csv")
    errs = []
    for name in m.db_names:
        db = m.db_image(name, "xfeat")
        ok = db.point3D_ids >= 0
        uv, z = gt[name].project(m.xyz(db.point3D_ids[ok]))
        assert np.all(z > 0)
        errs.append(np.linalg.norm(uv - db.features.keypoints[ok], axis=1))
    e = np.concatenate(errs)
    assert np.median(e) < 2.0 and np.percentile(e, 90) < 5.0


def test_xfeat_registers_the_night_sequence(xfeat_map, synthetic_scene):
    seq = synthetic_scene / "sequences" / "walk_a"
    gt = read_cameras_csv(seq / "cameras.csv")
    loc = Localizer(LocalizerConfig(map_path=str(xfeat_map), method="xfeat"))
    rows = {r.name: r for r in register_frames(loc, image_folder_frames(seq / "images_night"),
                                                intrinsics_lookup(gt), sequence=True)}
    steady = registrable_frames(seq)
    ev = evaluate(gt, rows, steady)
    within = sum(p < 2.0 for p, _ in ev.registered.values())
    assert within >= 0.6 * len(steady), ev.stats()


def test_one_sfm_thread_builds_the_same_map_every_time(synthetic_scene, synthetic_xfeat_map, tmp_path):
    """``--sfm-threads 1`` (the suite's fixtures use it): a second build of the same photos gives
    the same map, 3D points and XFeat points included (with all threads the bundle adjustments'
    results depend on the threads' timing: two builds on this machine, one of them beside a busy
    core, differed, and a night registration of the synthetic walk was 0.1 m off on one map and
    2.4 m on the other)."""
    cams = synthetic_scene / "cameras.csv"
    out = tmp_path / "again"
    assert main(["-q", "map", "build", "--images", str(synthetic_scene / "images"), "--cameras", str(cams),
                 "--align", str(cams), "--features", "sift,xfeat", "--xfeat-matcher", "xfeat",
                 "--xfeat-max-size", "640", "--sfm-threads", "1", "--out", str(out)]) == 0
    for rel in ("points3D.npz", "features/sift/point3D_ids.npy", "features/xfeat/point3D_ids.npy",
                "reconstruction/frames.bin", "reconstruction/points3D.bin"):
        assert (out / rel).read_bytes() == (synthetic_xfeat_map / rel).read_bytes(), rel

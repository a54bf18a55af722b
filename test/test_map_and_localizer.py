"""The map format (round trip, partial/damaged/old maps, atomic writes), retrieval, and the
localizer on a map made from known geometry."""
import json
import shutil

import numpy as np
import pytest

from egoreg_ros.config import LocalizerConfig
from egoreg_ros.localizer import Localizer
from egoreg_ros.map.format import LocalizationMap, MapError, MapWriter

from mapfactory import Scene


@pytest.fixture(scope="module")
def scene():
    return Scene(seed=0)


@pytest.fixture(scope="module")
def map_dir(scene, tmp_path_factory):
    return scene.write_map(tmp_path_factory.mktemp("maps") / "m")


def test_map_round_trip(scene, map_dir):
    m = LocalizationMap(map_dir)
    assert m.db_names == [c.name for c in scene.db]
    db = m.db_image("db_03.png")
    assert db.features.descriptors.dtype == np.float32 and db.features.keypoints.shape[1] == 2
    valid = db.point3D_ids >= 0
    # every stored 3D id resolves to the point it was made from
    rows = np.searchsorted(scene.ids, db.point3D_ids[valid])
    assert np.allclose(m.xyz(db.point3D_ids[valid]), scene.points[rows])
    assert np.allclose(m.cameras["db_03.png"].R, scene.db[3].R)
    s = m.summary()
    assert s["features"]["sift"]["with 3D point"] < s["features"]["sift"]["keypoints"]


def test_missing_partial_damaged_and_old_maps(map_dir, tmp_path):
    with pytest.raises(MapError, match="map not found"):
        LocalizationMap(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MapError, match="no manifest.json"):
        LocalizationMap(tmp_path / "empty")
    partial = tmp_path / "partial"
    shutil.copytree(map_dir, partial)
    (partial / "features" / "sift" / "descriptors.npy").unlink()
    with pytest.raises(MapError, match="partial map, missing features/sift/descriptors.npy"):
        LocalizationMap(partial)
    damaged = tmp_path / "damaged"
    shutil.copytree(map_dir, damaged)
    p = damaged / "points3D.npz"
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))
    with pytest.raises(MapError, match="checksum mismatch for points3D.npz"):
        LocalizationMap(damaged)
    old = tmp_path / "old"
    shutil.copytree(map_dir, old)
    mf = json.loads((old / "manifest.json").read_text())
    mf["version"] = 0
    (old / "manifest.json").write_text(json.dumps(mf))
    with pytest.raises(MapError, match="format version 0.*rebuild"):
        LocalizationMap(old)


def test_failed_build_leaves_no_half_map_and_keeps_the_old_one(scene, tmp_path):
    out = scene.write_map(tmp_path / "m")
    before = (out / "manifest.json").read_text()
    with pytest.raises(RuntimeError):
        with MapWriter(out, overwrite=True) as w:
            w.save_npz("points3D.npz", {"ids": np.zeros(1)})
            raise RuntimeError("SfM crashed")
    assert (out / "manifest.json").read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m"]  # no temporary folder left
    LocalizationMap(out)
    with pytest.raises(MapError, match="already exists"):
        MapWriter(out)


def test_retrieval_ranks_overlapping_images_first(scene, map_dir):
    m = LocalizationMap(map_dir)
    q = scene.query_camera(x=-6.0, yaw_deg=-10)
    f, _ = scene.observe(q)
    top, scores = m.retrieval("sift").query(f.descriptors, 3)
    # ground truth: database images sharing the most visible 3D points with the query
    def visible(c):
        uv, z = c.project(scene.points)
        return set(np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)))
    vq = visible(q)
    overlap = [len(vq & visible(c)) for c in scene.db]
    best = int(np.argmax(overlap))
    assert top[0] == best
    assert np.all(np.diff(scores) <= 0)


def test_localizer_recovers_query_pose(scene, map_dir):
    loc = Localizer(LocalizerConfig(map_path=str(map_dir), retrieval_top_k=4))
    q = scene.query_camera(x=1.5, yaw_deg=8)
    f, _ = scene.observe(q)

    class Fixed:  # the test scene's descriptors are synthetic: bypass image feature extraction
        name, dim = "sift", 128
        def extract(self, image):
            return f
    loc.extractor = Fixed()
    res = loc.localize(np.zeros((480, 640), np.uint8), q)
    assert res.success, res.reason
    est = q.with_pose(res.qvec, res.tvec)
    assert np.linalg.norm(est.center - q.center) < 0.05
    assert res.num_inliers > 100 and res.covariance.shape == (6, 6)
    assert len(res.retrieved) == 4


def test_localizer_reports_unknown_feature_kind(map_dir):
    with pytest.raises(MapError, match="needs xfeat features"):
        Localizer(LocalizerConfig(map_path=str(map_dir), method="xfeat"))

"""Landmark-size maps: lazy (memory-mapped, LRU-bounded) loading returns what eager loading
does; an interrupted build resumed with ``--resume`` recomputes nothing it had finished
(counted) and gives the map of an uninterrupted build; batch registration of two bags gives
the rows of two single runs; the site scene built serially and through local Ray registers
the same images (skipped when Ray, an optional extra, is not installed)."""
import csv
import shutil

import numpy as np
import pytest

from egoreg_ros.cli import main
from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.map.build import BuildInterrupted, MapBuildOptions, build_map
from egoreg_ros.map.format import LocalizationMap


def test_lazy_loading_returns_the_eager_arrays(synthetic_xfeat_map):
    eager = LocalizationMap(synthetic_xfeat_map, lazy=False)
    lazy = LocalizationMap(synthetic_xfeat_map, lazy=True, cache_images=2)
    assert lazy.version == 2 and lazy.feature_kinds == eager.feature_kinds
    assert isinstance(lazy._kind("sift").arrays["descriptors"], np.memmap)
    assert not isinstance(eager._kind("sift").arrays["descriptors"], np.memmap)
    names = eager.db_names
    assert len(names) > 2
    for rounds in range(2):           # the second round reads evicted images again
        for kind in eager.feature_kinds:
            for n in names:
                a, b = eager.db_image(n, kind), lazy.db_image(n, kind)
                assert a.name == b.name == n
                for fld in ("keypoints", "scales", "orientations", "descriptors", "scores"):
                    np.testing.assert_array_equal(getattr(a.features, fld), getattr(b.features, fld))
                assert a.features.image_size == b.features.image_size
                np.testing.assert_array_equal(a.point3D_ids, b.point3D_ids)
                assert sorted(a.extras) == sorted(b.extras)
                for k in a.extras:
                    np.testing.assert_array_equal(a.extras[k], b.extras[k])
                assert len(lazy._db_cache) <= 2
    # every image of every kind decoded twice: the LRU of 2 images kept none across rounds
    assert lazy.cache_misses == 2 * len(names) * len(eager.feature_kinds)
    np.testing.assert_array_equal(lazy.points_xyz, eager.points_xyz)



def test_db_image_extras_are_decoded_when_read(synthetic_xfeat_map):
    """A method that does not use an extra does not pay for decoding it on every retrieved image;
    one that does gets the rows dequantised from the map's int8 + scale (independently here)."""
    m = LocalizationMap(synthetic_xfeat_map)
    K = m._kind("sift")
    assert K.extras, "the fixture map has no extras to test"
    db = m.db_image(0, "sift")
    assert db.extras._decoded == {}                     # nothing decoded by retrieval
    s, e = int(K.offsets[0]), int(K.offsets[1])
    for name, (values, scale) in K.extras.items():
        want = np.asarray(values[s:e], np.float32)
        if scale is not None:
            want = want * np.asarray(scale[s:e], np.float32)[:, None] / 127.0
        np.testing.assert_allclose(db.extras[name], want, rtol=1e-6)
        assert db.extras.get(name) is db.extras[name]   # decoded once
    db.extras["computed"] = np.ones((e - s, 3), np.float32)
    assert set(db.extras) == set(K.extras) | {"computed"} and len(db.extras) == len(K.extras) + 1
    assert db.extras.get("absent") is None and "absent" not in db.extras

def test_resume_recomputes_nothing_finished(synthetic_scene, synthetic_map, tmp_path):
    cams = synthetic_scene / "cameras.csv"
    out, work = tmp_path / "m", tmp_path / "m.work"
    n = len(read_cameras_csv(cams))
    with pytest.raises(BuildInterrupted):
        build_map(synthetic_scene / "images", out, cameras_csv=cams, align_csv=cams,
                  options=MapBuildOptions(stop_after="extract"))
    assert not out.exists() and len(list((work / "features").glob("*.npz"))) == n
    # an interruption during extraction: three images' features were never written
    for p in sorted((work / "features").glob("*.npz"))[:3]:
        p.unlink()
    with pytest.raises(BuildInterrupted):
        build_map(synthetic_scene / "images", out, cameras_csv=cams, align_csv=cams,
                  options=MapBuildOptions(resume=True, stop_after="match"))
    # without --resume an unfinished work folder is refused, not overwritten
    from egoreg_ros.io.files import InputError
    with pytest.raises(InputError, match="--resume"):
        build_map(synthetic_scene / "images", out, cameras_csv=cams, align_csv=cams, options=MapBuildOptions())
    # an interruption during matching: the last chunk of pairs was never written
    chunks = sorted((work / "matches").glob("*.npz"))
    chunks[-1].unlink()
    pairs = len((work / "pairs.txt").read_text().splitlines())
    build_map(synthetic_scene / "images", out, cameras_csv=cams, align_csv=cams,
              options=MapBuildOptions(resume=True, keep_work=True))
    m = LocalizationMap(out)
    w = m.manifest["stats"]["work"]
    assert w["extract"] == {"reused": n, "computed": 0}
    last = pairs - (len(chunks) - 1) * MapBuildOptions().pair_chunk
    assert w["match"] == {"pairs_reused": pairs - last, "pairs_computed": last}
    # the resumed build is the uninterrupted one: same registered images, cameras and 3D points
    # up to COLMAP's multi-threaded mapping, which varies between identical runs by a few points
    # (2951 vs 2953 seen on two fresh builds of this scene) and camera centres by up to 2.2 cm
    # (CI, this ~20 m scene): 5 cm bounds it; a resume that mixed or lost work is far off
    ref = LocalizationMap(synthetic_map)
    assert sorted(m.cameras) == sorted(ref.cameras)
    assert abs(len(m.point_ids) - len(ref.point_ids)) <= 0.01 * len(ref.point_ids), (len(m.point_ids),
                                                                                     len(ref.point_ids))
    for name in ref.cameras:
        assert np.linalg.norm(m.cameras[name].center - ref.cameras[name].center) < 0.05
    # resuming a finished-but-kept work folder recomputes nothing at all
    shutil.rmtree(out)
    build_map(synthetic_scene / "images", out, cameras_csv=cams, align_csv=cams,
              options=MapBuildOptions(resume=True))
    w = LocalizationMap(out).manifest["stats"]["work"]
    assert w["extract"] == {"reused": n, "computed": 0}
    assert w["match"] == {"pairs_reused": pairs, "pairs_computed": 0}
    assert w["reconstruct"] == {"models_reused": 1, "models_computed": 0} and not work.exists()


def _rows(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "time_s"} for r in csv.DictReader(f)]


def test_batch_registration_of_two_bags_equals_two_single_runs(synthetic_scene, synthetic_map, tmp_path):
    from egoreg_ros.io.bag import write_bag
    from egoreg_ros.io.sources import frames_from_folder
    bags = []
    for seq in ("walk_a", "walk_b"):
        d = synthetic_scene / "sequences" / seq
        names = sorted(p.name for p in (d / "images").iterdir())[:20]
        write_bag(tmp_path / "bags" / seq, frames_from_folder(d / "images", names),
                  cameras=read_cameras_csv(d / "cameras.csv"), rate_hz=30.0)
        bags.append(tmp_path / "bags" / seq)
    common = ["--map", str(synthetic_map), "--method", "sift"]
    for b in bags:
        assert main(["-q", "register", "--bag", str(b), "--out", str(tmp_path / f"single_{b.name}.csv"),
                     *common]) == 0
    assert main(["-q", "register", "--bag", str(bags[0]), "--bag", str(bags[1]), "--out-dir",
                 str(tmp_path / "batch"), "--no-ray", *common]) == 0
    # a folder of recordings is the same batch
    assert main(["-q", "register", "--bag", str(tmp_path / "bags"), "--out-dir", str(tmp_path / "folder"),
                 "--no-ray", *common]) == 0
    for b in bags:
        single = _rows(tmp_path / f"single_{b.name}.csv")
        assert len(single) == 20 and sum(r["status"] == "ok" for r in single) >= 5
        assert _rows(tmp_path / "batch" / f"{b.name}.csv") == single
        assert _rows(tmp_path / "folder" / f"{b.name}.csv") == single
    # several recordings need --out-dir
    assert main(["-q", "register", "--bag", str(bags[0]), "--bag", str(bags[1]), "--out",
                 str(tmp_path / "x.csv"), *common]) == 2


@pytest.fixture(scope="module")
def site30(tmp_path_factory):
    pytest.importorskip("ray")        # before generating: no cost where Ray is absent (CI)
    from egoreg_ros.synth import generate
    return generate(tmp_path_factory.mktemp("site") / "s", seed=3, preset="site", photos=30, workers=1,
                    photo_sizes=((480, 360), (480, 320), (360, 480)), frames=2, sequences=1,
                    width=160, height=120, texture_scale=0.5)


def test_site_built_serially_and_on_local_ray_registers_the_same_images(site30, tmp_path):
    pytest.importorskip("ray")
    from egoreg_ros.parallel import LocalExecutor, RayExecutor
    cams = site30 / "cameras.csv"
    opts = dict(matching="retrieval", retrieval_pairs=8, num_threads=1)
    serial = build_map(site30 / "images", tmp_path / "serial", cameras_csv=cams, align_csv=cams,
                       options=MapBuildOptions(**opts), executor=LocalExecutor())
    ray_ex = RayExecutor(workers=2)
    try:
        on_ray = build_map(site30 / "images", tmp_path / "ray", cameras_csv=cams, align_csv=cams,
                           options=MapBuildOptions(**opts), executor=ray_ex)
    finally:
        ray_ex.close()
    a, b = LocalizationMap(serial), LocalizationMap(on_ray)
    assert "Ray" in b.manifest["stats"]["executor"]
    assert len(a.cameras) >= 12          # a sparse collection over 7 buildings: 19 of 30 here
    assert sorted(a.cameras) == sorted(b.cameras)
    assert a.manifest["stats"]["verified_pairs"] == b.manifest["stats"]["verified_pairs"]
    np.testing.assert_allclose(a.points_xyz, b.points_xyz, atol=1e-3)


def test_replicated_map_of_the_scale_benchmark(synthetic_xfeat_map, tmp_path):
    """``egoreg bench scale --replicate F`` measures loading on F copies of a map: each copy's
    arrays are the original's, and retrieval scores the copies equally."""
    from egoreg_ros.benchmarks.scale import replicate_map
    src = LocalizationMap(synthetic_xfeat_map)
    rep = LocalizationMap(replicate_map(synthetic_xfeat_map, tmp_path / "rep", 3))
    n = len(src.db_names)
    assert len(rep.db_names) == 3 * n and len(rep.point_ids) == 3 * len(src.point_ids)
    name = src.db_names[1]
    for kind in src.feature_kinds:
        a = src.db_image(name, kind)
        for k in range(3):
            b = rep.db_image(f"r{k}_{name}", kind)
            np.testing.assert_array_equal(a.features.descriptors, b.features.descriptors)
            np.testing.assert_array_equal(src.xyz(a.point3D_ids[a.point3D_ids >= 0]),
                                          rep.xyz(b.point3D_ids[b.point3D_ids >= 0]))
            for e in a.extras:
                np.testing.assert_array_equal(a.extras[e], b.extras[e])
    top, scores = rep.retrieval("sift").query(src.db_image(name, "sift").features.descriptors, 3)
    assert sorted(rep.db_names[i] for i in top) == [f"r{k}_{name}" for k in range(3)]
    np.testing.assert_allclose(scores, scores[0], rtol=1e-5)


def _split(rec, keep: set):
    """A copy of ``rec`` with only the images of ``keep`` registered (points seen by fewer than
    two of them are deleted with their observations, as COLMAP does)."""
    import pycolmap
    out = pycolmap.Reconstruction(rec)
    for iid in list(out.reg_image_ids()):
        if iid not in keep:
            out.deregister_frame(out.images[iid].frame_id)
    return out


def test_sfm_models_aligned_one_by_one_are_merged_into_one_map(synthetic_scene, synthetic_map):
    """Incremental SfM can end a weakly linked photo collection in several models (the 100-photo
    site: 53 of 100 photos in the largest). With ground-truth cameras each model is aligned on
    its own and merged: here a map's model cut in two, the second half moved to an arbitrary
    frame (scale 3, rotated, shifted), comes back whole, every camera where the ground truth
    has it; a model that does not fit the ground truth within merge_max_rms_m is dropped."""
    import pycolmap
    from egoreg_ros.io.cameras import read_cameras_csv
    from egoreg_ros.map.build import merge_aligned_models
    from egoreg_ros.map.format import LocalizationMap
    rec = LocalizationMap(synthetic_map).reconstruction()
    gt = read_cameras_csv(synthetic_scene / "cameras.csv")
    ids = sorted(rec.reg_image_ids())
    first = set(ids[: len(ids) // 2])
    a, b = _split(rec, first), _split(rec, set(ids) - first)
    b.transform(pycolmap.Sim3d(3.0, pycolmap.Rotation3d(np.array([0.3, -0.2, 0.9, 0.25]) / np.linalg.norm([0.3, -0.2, 0.9, 0.25])),
                               np.array([10.0, -4.0, 2.0])))
    assert 0 < a.num_points3D() and 0 < b.num_points3D()

    merged, report = merge_aligned_models([a, b], gt, max_rms_m=1.0)
    assert sorted(merged.reg_image_ids()) == ids
    assert [e["merged"] for e in report] == [True, True]
    assert merged.num_points3D() == a.num_points3D() + b.num_points3D()
    for iid in ids:
        name = merged.images[iid].name
        assert np.linalg.norm(merged.images[iid].projection_center() - gt[name].center) < 0.2, name
    # every merged observation points at a point of the merged model
    for iid in ids:
        for p2 in merged.images[iid].points2D:
            if p2.has_point3D():
                assert merged.exists_point3D(p2.point3D_id)

    kept, report = merge_aligned_models([a, b], gt, max_rms_m=1e-9)
    assert sorted(kept.reg_image_ids()) == sorted(first)
    assert report[1]["merged"] is False and "RMS" in report[1]["why"]


def test_scale_benchmark_counts_the_memory_of_the_whole_process_tree():
    """``egoreg bench scale`` reports a Ray build's memory as the PSS of the build's process
    tree: a child process holding 300 MB of touched memory in a grandchild is counted (the
    grandchild waits on its stdin, so nothing here depends on timing)."""
    import subprocess
    import sys

    from egoreg_ros.benchmarks.scale import _tree_pss_mb
    code = ("import subprocess, sys; p = subprocess.Popen([sys.executable, '-c', "
            "'import numpy as np, sys; a = np.ones(300 * 2**20 // 8); print(1, flush=True); sys.stdin.read()'], "
            "stdin=subprocess.PIPE, stdout=subprocess.PIPE); print(p.stdout.readline().decode().strip(), flush=True); "
            "sys.stdin.read(); p.stdin.close(); p.wait()")
    parent = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert parent.stdout.readline().strip() == b"1"      # the grandchild has touched its 300 MB
        assert _tree_pss_mb(parent.pid) > 280
        assert _tree_pss_mb(2 ** 22 + 12345) == 0            # no such process
    finally:
        parent.stdin.close()
        parent.wait(timeout=60)


def test_stacked_descriptors_and_extras_equal_their_concatenation(tmp_path):
    """The map build's one-copy stacking (vocabulary training data, extras read back from the
    work folder) gives exactly np.concatenate of the per-image arrays, views included."""
    from egoreg_ros.map.build import BuildContext, MapError, _feature_file, _stacked_extras, stacked_float32
    rng = np.random.default_rng(0)
    per = [rng.standard_normal((n, 8)).astype(np.float16) for n in (5, 0, 7, 3)]
    every, views = stacked_float32(per)
    assert every.dtype == np.float32
    np.testing.assert_array_equal(every, np.concatenate([p.astype(np.float32) for p in per]))
    for v, p in zip(views, per):
        assert v.base is every
        np.testing.assert_array_equal(v, p.astype(np.float32))
    ctx = BuildContext.__new__(BuildContext)
    ctx.work = tmp_path
    (tmp_path / "features").mkdir()
    ctx_rows = [rng.standard_normal((len(p), 4)).astype(np.float16) for p in per]
    for i, c in enumerate(ctx_rows):
        np.savez(_feature_file(ctx, i), **{"sift.extra.context": c, "sift.extra.flag": np.arange(len(c))})
    got = _stacked_extras(ctx, list(range(len(per))), "sift", [len(p) for p in per])
    np.testing.assert_array_equal(got["context"], np.concatenate(ctx_rows))
    np.testing.assert_array_equal(got["flag"], np.concatenate([np.arange(len(c)) for c in ctx_rows]))
    with pytest.raises(MapError, match="rows"):
        _stacked_extras(ctx, [0, 2], "sift", [5, 6])


def test_covisible_pairs_per_image_keep_each_images_most_covisible_partners():
    """The XFeat pairs of a large map: with ``per_image`` K, a pair is kept exactly when it is
    among the K most covisible partners (by shared SfM points) of one of its two images."""
    from types import SimpleNamespace as NS

    from egoreg_ros.map.triangulation import covisible_pairs
    rng = np.random.default_rng(5)
    n_img = 12
    points = {}
    for p in range(3000):                       # points seen by 2-4 images near each other
        first = int(rng.integers(0, n_img))
        ims = sorted({(first + int(d)) % n_img for d in rng.integers(0, 5, size=int(rng.integers(2, 5)))})
        points[p] = NS(track=NS(elements=[NS(image_id=i) for i in ims]))
    rec = NS(points3D=points, images={i: NS(name=f"im{i:02d}") for i in range(n_img)})
    every = covisible_pairs(rec, min_shared=15)
    shared = {(a, b): n for a, b, n in every}
    for K in (1, 3, 5):
        got = {(a, b) for a, b, _ in covisible_pairs(rec, min_shared=15, per_image=K)}
        want = set()
        for i in range(n_img):
            me = f"im{i:02d}"
            mine = sorted(((n, a, b) for (a, b), n in shared.items() if me in (a, b)), key=lambda t: (-t[0], t[1], t[2]))
            want |= {(a, b) for _, a, b in mine[:K]}
        assert got == want and len(got) < len(every)
    assert covisible_pairs(rec, min_shared=15, per_image=0) == every


def test_resume_with_other_xfeat_pairs_keeps_the_sfm_model(tmp_path):
    """A resumed build whose XFeat pair options changed re-matches the XFeat pairs only: the
    features, the SIFT matches and the SfM model of the work folder stay; an SfM option change
    drops the model and the XFeat matches with it."""
    from egoreg_ros.map.build import BuildContext, _open_work
    img = tmp_path / "images"
    img.mkdir()
    for n in ("a.jpg", "b.jpg"):
        (img / n).write_bytes(b"x")

    def ctx(**opts):
        return BuildContext(img, ["a.jpg", "b.jpg"], None, None, None, None, MapBuildOptions(resume=True, **opts),
                            tmp_path / "work", None)
    _open_work(ctx())
    work = tmp_path / "work"
    for d in ("features", "matches", "sfm", "xfeat_matches"):
        (work / d).mkdir(exist_ok=True)
        (work / d / "done").write_text("1")
    (work / "pairs.txt").write_text("a.jpg\tb.jpg\n")
    _open_work(ctx(xfeat_pairs_per_image=5))
    assert [(work / d / "done").exists() for d in ("features", "matches", "sfm", "xfeat_matches")] == \
        [True, True, True, False]
    (work / "xfeat_matches" / "done").write_text("1")
    _open_work(ctx(xfeat_pairs_per_image=5, min_registered_fraction=0.5))
    assert [(work / d / "done").exists() for d in ("features", "matches", "sfm", "xfeat_matches")] == \
        [True, True, False, False]


def test_chunked_quantisation_equals_the_whole_array_formula():
    """The write stage quantises a whole map's context descriptors chunk by chunk: the same int8
    rows and scales as the formula over the whole array (computed here independently), the
    input left as it was, round trip within 1/254 of each row's largest magnitude."""
    from egoreg_ros.map.format import dequantize_rows, quantize_rows
    rng = np.random.default_rng(3)
    x = rng.standard_normal((1000, 17)).astype(np.float32) * rng.uniform(0.01, 5, (1000, 1)).astype(np.float32)
    x[7] = 0.0                                          # an all-zero row keeps scale 1
    before = x.copy()
    scale = np.abs(x).max(axis=1).astype(np.float16).astype(np.float32)
    scale[scale == 0] = 1.0
    want = np.clip(np.round(x * (127.0 / scale[:, None])), -127, 127).astype(np.int8)
    for chunk in (1, 64, 333, 5000):
        q, s = quantize_rows(x, chunk_rows=chunk)
        np.testing.assert_array_equal(x, before)
        assert q.dtype == np.int8 and s.dtype == np.float16
        np.testing.assert_array_equal(q, want)
        np.testing.assert_array_equal(s.astype(np.float32), scale)
    back = dequantize_rows(q, s)
    assert np.all(np.abs(back - x) <= np.abs(x).max(axis=1, keepdims=True) / 254 * 1.01 + 1e-7)
    q16, s16 = quantize_rows(x.astype(np.float16), chunk_rows=100)   # the work folder's float16 extras
    np.testing.assert_array_equal(s16, quantize_rows(x.astype(np.float16).astype(np.float32))[1])
    assert quantize_rows(np.zeros((0, 17), np.float32))[0].shape == (0, 17)

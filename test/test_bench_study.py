"""``egoreg bench study`` on a tiny grid over the synthetic landmark: the cached-match decisions
give what a direct run with the same settings gives, and every grid point is reported."""
import json

import numpy as np

from egoreg_ros.cli import main


def test_study_on_a_tiny_grid_matches_direct_runs(synthetic_scene, tmp_path):
    grid = tmp_path / "grid.yaml"
    grid.write_text("matchers:\n  - {method: sift}\n  - {method: eq4, graph_keypoints: 256}\n"
                    "decisions:\n  ratio: [0.7, 0.8]\n  verify_min_inliers: [0, 12]\n  min_inliers: [12, 100000]\n")
    out = tmp_path / "study.json"
    work = tmp_path / "work"
    assert main(["-q", "bench", "study", "--grid", str(grid), "--scene", str(synthetic_scene), "--conditions", "day",
                 "--max-queries", "3", "--work", str(work), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    rows = res["results"]
    assert len(rows) == 2 * 2 * 2 * 2                          # settings x ratio x verify x min_inliers
    for r in rows:
        if r["decision"]["min_inliers"] == 100000:
            assert r["registered"] == 0                        # the decision stage does decide
    # the default decision of each setting against a direct run of the localizer with it
    from egoreg_ros.benchmarks.register import prepare_map
    from egoreg_ros.config import LocalizerConfig
    from egoreg_ros.eval.accuracy import pose_errors
    from egoreg_ros.io.images import read_gray
    from egoreg_ros.localizer import Localizer
    sm = prepare_map(synthetic_scene, "every2", ["sift"], work, max_queries=3)
    for setting, ratio_field in (({"method": "sift"}, "ratio"), ({"method": "eq4", "graph_keypoints": 256},
                                                                    "embedding_ratio")):
        for ratio, verify in ((0.8, 0), (0.7, 12)):
            cfg = LocalizerConfig(**setting, **{ratio_field: ratio}, verify_min_inliers=verify,
                                  map_path=str(sm.map_dir))
            loc = Localizer(cfg, map=sm.lmap)
            correct, inl = 0, []
            for q in sm.queries:
                r = loc.localize(read_gray(synthetic_scene / "images" / q), sm.gt[q], name=q)
                if r.success and pose_errors(sm.gt[q], sm.gt[q].with_pose(r.qvec, r.tvec))[0] <= 5.0:
                    correct += 1
                    inl.append(r.num_inliers)
            row = next(r for r in rows if r["setting"] == setting and r["decision"] == {
                "ratio": ratio, "verify_min_inliers": verify, "min_inliers": 12})
            assert row["correct"] == correct, (setting, ratio, verify, row, correct)
            assert row["median_inliers"] == (float(np.median(inl)) if inl else 0.0)
    assert correct >= 2                                        # day queries of the synthetic landmark register
    assert {r["method"] for r in res["ranking"]} == {"sift", "eq4"}


def test_the_match_cache_key_follows_the_whole_config(tmp_path):
    """A cached matching stage is reused only with the same resolved config: a grid line such
    as {method: sp} means other matches once a default changes, so its key changes too."""
    from egoreg_ros.benchmarks.study import _cache_key
    from egoreg_ros.config import LocalizerConfig
    key = lambda **kw: _cache_key(tmp_path, "night", LocalizerConfig(method="sp", **kw), 0.9, ["q1"])   # noqa: E731
    assert key() == key()
    assert key(spatial_weight=0.25) != key() and key(context_kernel_scale=2.0) != key()

"""`egoreg bench match` on a WxBS-format pair made here (homography + night-like change):
the scoring counts as inliers exactly the matches that agree with the ground truth."""
import json

import cv2
import numpy as np
import pytest

from egoreg_ros.cli import main

from _embedding_scene import warped_night_pair


@pytest.mark.slow
def test_bench_match_scores_a_pair_against_its_ground_truth(tmp_path):
    day, night_img, H = warped_night_pair()
    d = tmp_path / "pairs" / "WGLBS_synthetic"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "01.png"), night_img)       # query: the night image
    cv2.imwrite(str(d / "02.png"), day)
    # GT correspondences: a grid through the homography (night -> day)
    h, w = day.shape
    xs, ys = np.meshgrid(np.linspace(40, w - 40, 8), np.linspace(40, h - 40, 6))
    p1 = np.column_stack([xs.ravel(), ys.ravel()])
    p2 = cv2.perspectiveTransform(p1.reshape(-1, 1, 2), np.linalg.inv(H)).reshape(-1, 2)  # night = H day
    keep = (p2[:, 0] > 0) & (p2[:, 0] < w) & (p2[:, 1] > 0) & (p2[:, 1] < h)
    np.savetxt(d / "corrs.txt", np.hstack([p1[keep], p2[keep]]), fmt="%.3f")
    out = tmp_path / "r.json"
    assert main(["-q", "bench", "match", "--pairs", str(tmp_path / "pairs"), "--methods", "sift,eq4,sp_temp",
                 "--json", str(out)]) == 0
    row = json.loads(out.read_text())["pairs"][0]
    sift = row["methods"]["sift"]
    assert row["methods"]["sp_temp"] is None            # a pair has no sequence
    assert sift["matches"] >= 20 and sift["inliers"] >= 0.8 * sift["matches"] and sift["f_success"]
    assert row["methods"]["eq4"]["inliers"] > 0
    assert 0 <= row["chance"] < 0.2                      # random pairs rarely agree with the GT

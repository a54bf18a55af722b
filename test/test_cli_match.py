"""``egoreg match`` end to end on synthetic images written to disk."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from _embedding_scene import correct_matches, night, pan_sequence, random_homography, scene_image, warped_night_pair
from egoreg_ros.cli import main


def _read_csv(path):
    lines = path.read_text().splitlines()
    assert lines[0] == "x1,y1,x2,y2"
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]]).reshape(-1, 4)


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    a, b, H = warped_night_pair(1)
    cv2.imwrite(str(d / "a.png"), a)
    cv2.imwrite(str(d / "b.png"), b)
    return d, H


@pytest.mark.parametrize("method", ["sift", "eq4"])
def test_match_writes_pixel_matches(pair_files, tmp_path, method):
    d, H = pair_files
    out = tmp_path / "m.csv"
    assert main(["-q", "match", str(d / "a.png"), str(d / "b.png"), "--method", method,
                 "--sift-max-keypoints", "500", "--out", str(out)]) == 0
    m = _read_csv(out)
    assert len(m) > 100
    assert correct_matches(m[:, :2], m[:, 2:], H).mean() > 0.75


def test_sp_temp_without_sequence_says_so(pair_files, tmp_path, capsys):
    d, _ = pair_files
    rc = main(["match", str(d / "a.png"), str(d / "b.png"), "--method", "sp_temp", "--out", str(tmp_path / "m.csv")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "sequence" in err and "Traceback" not in err
    assert not (tmp_path / "m.csv").exists()


def test_sp_temp_with_sequence_folder(tmp_path):
    frames, _ = pan_sequence(scene_image(8, (700, 520)), 4, (3, 2))
    seq = tmp_path / "seq"
    seq.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(seq / f"{i:04d}.png"), f)
    cur = frames[-1]
    H = random_homography(21, cur.shape[::-1])
    cv2.imwrite(str(tmp_path / "db.png"), night(cv2.warpPerspective(cur, H, cur.shape[::-1], borderMode=cv2.BORDER_REFLECT), 2))
    out = tmp_path / "m.csv"
    # IMAGE1 inside the folder: the frames before it form the window
    assert main(["-q", "match", str(seq / "0003.png"), str(tmp_path / "db.png"), "--method", "sp_temp",
                 "--sequence", str(seq), "--window-length", "3", "--sift-max-keypoints", "500",
                 "--out", str(out)]) == 0
    m = _read_csv(out)
    # measured on this pan: 252 matches, 84 % correct with context_kernel_scale 1; 222, 71 % with the
    # default 0.25 (issue 13, study round 2: it registers more of the real night queries, castle and
    # fountain, at the cost of precision on this synthetic pair; docs/BENCHMARKS.md); margin below that
    assert len(m) > 50 and correct_matches(m[:, :2], m[:, 2:], H).mean() > 0.6


def test_user_errors_exit_2(tmp_path, capsys):
    assert main(["match", str(tmp_path / "none.png"), str(tmp_path / "x.png"), "--out", str(tmp_path / "m.csv")]) == 2
    assert "not found" in capsys.readouterr().err
    seq = tmp_path / "empty"
    seq.mkdir()
    a = tmp_path / "a.png"
    cv2.imwrite(str(a), scene_image(0, (64, 48)))
    assert main(["match", str(a), str(a), "--method", "sp_temp", "--sequence", str(seq), "--out", str(tmp_path / "m.csv")]) == 2

"""Bad input gets a one-line message and a non-zero exit, never a traceback or a pose."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from egoreg_ros.io.poses import read_poses_csv

from mapfactory import Scene

REPO = Path(__file__).resolve().parents[1]


def egoreg(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", "egoreg_ros", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


def assert_clean_error(r, pattern):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert pattern in r.stderr, r.stderr


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    return Scene(seed=1, n_points=600, n_db=3).write_map(tmp_path_factory.mktemp("m") / "map")


@pytest.fixture()
def photos(tmp_path):
    d = tmp_path / "photos"
    d.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        cv2.imwrite(str(d / f"{i:02d}.png"), rng.integers(0, 255, (120, 160), np.uint8))
    return d


def _names(tmp_path, *names):
    p = tmp_path / "names.txt"
    p.write_text("".join(n + "\n" for n in names))
    return p


@pytest.mark.slow
def test_every_command_has_help():
    for cmd in (["--help"], ["map", "build", "--help"], ["map", "info", "--help"], ["register", "--help"],
                ["eval", "--help"], ["bench", "--help"]):
        r = egoreg(*cmd)
        assert r.returncode == 0 and "usage:" in r.stdout, (cmd, r.stderr)


def test_every_subcommand_formats_its_help():
    """In-process, every (sub)command's --help text formats (a '%' in a help string once made
    `egoreg register --help` a traceback)."""
    import argparse
    from egoreg_ros.cli import build_parser

    def walk(parser, path):
        text = parser.format_help()
        assert "usage:" in text, path
        n = 1
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    n += walk(sub, path + [name])
        return n
    assert walk(build_parser(), ["egoreg"]) > 20


@pytest.mark.slow
def test_map_build_bad_inputs(tmp_path, photos):
    assert_clean_error(egoreg("map", "build", "--images", tmp_path / "nope", "--out", tmp_path / "m"),
                       "image folder not found")
    (tmp_path / "empty").mkdir()
    assert_clean_error(egoreg("map", "build", "--images", tmp_path / "empty", "--out", tmp_path / "m"), "no images in")
    (photos / "02.png").unlink()
    (photos / "01.png").write_bytes(b"\x89PNG not really")     # a bad photo costs that photo (logged) ...
    r = egoreg("map", "build", "--images", photos, "--out", tmp_path / "m")
    assert_clean_error(r, "a map needs at least 2 readable photos")  # ... which leaves one here
    assert "skipping 01.png: cannot decode image" in r.stderr
    (photos / "01.png").write_bytes(b"")
    r = egoreg("map", "build", "--images", photos, "--out", tmp_path / "m")
    assert_clean_error(r, "a map needs at least 2 readable photos")
    assert "skipping 01.png: image file is empty" in r.stderr
    assert_clean_error(egoreg("map", "build", "--images", photos, "--list", _names(tmp_path, "00.png"),
                              "--out", tmp_path / "m"), "a map needs at least 2 overlapping photos")
    cams = tmp_path / "cams.csv"
    cams.write_text("name,width,height,fx,fy,cx,cy,qw,qx,qy,qz,tx,ty,tz\n00.png,160,120,100,100,80,60,1,0,0,0,0,0,0\n")
    shutil.copy(photos / "00.png", photos / "01.png")
    shutil.copy(photos / "00.png", photos / "02.png")
    assert_clean_error(egoreg("map", "build", "--images", photos, "--cameras", cams, "--out", tmp_path / "m"),
                       "no intrinsics for 2 image(s)")
    assert not (tmp_path / "m").exists() and not list(tmp_path.glob(".m.*"))


@pytest.mark.slow
def test_register_with_absent_partial_or_old_map(tmp_path, tiny_map, photos):
    out = tmp_path / "p.csv"
    assert_clean_error(egoreg("register", "--map", tmp_path / "nomap", "--images", photos, "--out", out), "map not found")
    partial = tmp_path / "partial"
    shutil.copytree(tiny_map, partial)
    (partial / "retrieval" / "sift.npz").unlink()
    assert_clean_error(egoreg("register", "--map", partial, "--images", photos, "--out", out), "partial map")
    old = tmp_path / "old"
    shutil.copytree(tiny_map, old)
    mf = json.loads((old / "manifest.json").read_text())
    mf["version"] = 99
    (old / "manifest.json").write_text(json.dumps(mf))
    assert_clean_error(egoreg("register", "--map", old, "--images", photos, "--out", out), "format version 99")
    assert not out.exists()  # nothing written when the map is unusable
    assert_clean_error(egoreg("map", "info", old), "format version 99")


def test_register_logs_and_skips_a_corrupt_frame(tmp_path, tiny_map, photos):
    (photos / "01.png").write_bytes(b"garbage")
    out = tmp_path / "p.csv"
    r = egoreg("register", "--map", tiny_map, "--images", photos, "--out", out)
    assert r.returncode == 0, r.stderr
    rows = read_poses_csv(out)
    assert list(rows) == ["00.png", "01.png", "02.png"]
    assert rows["01.png"].status.startswith("skipped: cannot decode image") and not rows["01.png"].registered
    # random-noise images must not register against the map: no fabricated poses
    assert not any(r.registered for r in rows.values())
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--out", out), "exists")


def test_register_cameras_file_missing_a_frame(tmp_path, tiny_map, photos):
    cams = tmp_path / "cams.csv"
    cams.write_text("name,width,height,fx,fy,cx,cy,qw,qx,qy,qz,tx,ty,tz\n00.png,160,120,100,100,80,60,1,0,0,0,0,0,0\n")
    cams.write_text(cams.read_text() + "02.png,160,120,100,100,80,60,1,0,0,0,0,0,0\n")
    r = egoreg("register", "--map", tiny_map, "--images", photos, "--cameras", cams, "--out", tmp_path / "p.csv")
    assert_clean_error(r, "no intrinsics for 1 of the 3 query image(s): 01.png")
    assert not (tmp_path / "p.csv").exists()


def test_eval_bad_inputs(tmp_path):
    assert_clean_error(egoreg("eval", "--gt", tmp_path / "gt.csv", tmp_path / "p.csv"), "not found")


def test_register_frame_rate_errors(tmp_path, tiny_map, photos):
    """--fps stamps an image folder's frames; a bad value or a damaged sequence.json beside the
    folder (where `egoreg pruning make-variants` records a sequence's rate) is a one-line error."""
    out = tmp_path / "p.csv"
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--sequence", "--fps", "-5",
                              "--out", out), "--fps must be positive")
    (photos.parent / "sequence.json").write_text("{not json")
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--sequence", "--out", out),
                       "sequence.json: not a JSON object")
    assert not out.exists()

"""rosbag2 writing and reading (rosbags): round trips for mcap and sqlite3, inputs, errors, atomicity."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egoreg_ros.io.bag import BagError, BagWriter, bag_topics, iter_bag_frames, iter_bag_ground_truth, write_bag
from egoreg_ros.io.sources import frames_from_folder, frames_from_video
from egoreg_ros.geometry import CameraPose
from egoreg_ros.io.cameras import read_cameras_csv, write_cameras_csv

REPO = Path(__file__).resolve().parents[1]
W, H = 80, 60


def _scene(n=6, seed=0):
    rng = np.random.default_rng(seed)
    frames, cams = [], {}
    for i in range(n):
        name = f"img_{i:03d}.png"
        frames.append((name, rng.integers(0, 256, (H, W, 3), dtype=np.uint8)))
        q = Rotation.from_rotvec(rng.normal(size=3)).as_quat()[[3, 0, 1, 2]]
        cams[name] = CameraPose(name, W, H, 70.0 + i, 71.0, 39.5, 29.5, q, rng.normal(size=3))
    return frames, cams


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_frames_stamps_camera_info_and_ground_truth(tmp_path, storage):
    frames, cams = _scene()
    summary = write_bag(tmp_path / "bag", frames, cameras=cams, rate_hz=20.0, storage=storage,
                        start_ns=5 * 10**9)
    assert summary.frames == 6 and summary.counts == {"/camera/camera_info": 6, "/camera/image_raw": 6,
                                                      "/ground_truth": 6}
    assert bag_topics(tmp_path / "bag") == {"/camera/camera_info": ("sensor_msgs/msg/CameraInfo", 6),
                                            "/camera/image_raw": ("sensor_msgs/msg/Image", 6),
                                            "/ground_truth": ("geometry_msgs/msg/PoseStamped", 6)}
    got = list(iter_bag_frames(tmp_path / "bag"))
    assert [f.stamp_ns for f in got] == [5 * 10**9 + i * 50_000_000 for i in range(6)]
    assert [f.name for f in got] == [n for n, _ in frames]
    for f, (name, img) in zip(got, frames):
        np.testing.assert_array_equal(f.gray, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        c = cams[name]
        assert (f.camera.width, f.camera.height, f.camera.fx, f.camera.fy, f.camera.cx, f.camera.cy) == \
            (W, H, c.fx, c.fy, c.cx, c.cy)
    gts = list(iter_bag_ground_truth(tmp_path / "bag"))
    assert [g.stamp_ns for g in gts] == [f.stamp_ns for f in got]
    for g, (name, _) in zip(gts, frames):
        c = cams[name]
        np.testing.assert_allclose(g.position, c.center, atol=1e-12)                 # camera centre
        R_wc = Rotation.from_quat(np.r_[g.qvec[1:], g.qvec[0]]).as_matrix()
        np.testing.assert_allclose(R_wc, c.R.T, atol=1e-12)                          # camera-to-world
        q, t = g.cam_from_world()
        np.testing.assert_allclose(t, c.tvec, atol=1e-12)
        assert abs(abs(np.dot(q, c.qvec / np.linalg.norm(c.qvec))) - 1) < 1e-12


@pytest.mark.parametrize("encoding", ["mono8", "rgb8"])
def test_encodings_and_intrinsics_without_cameras_file(tmp_path, encoding):
    frames, _ = _scene(3)
    intr = CameraPose("", 0, 0, 50.0, 50.0, 40.0, 30.0)      # size 0: taken from each frame
    s = write_bag(tmp_path / "b", frames, intrinsics=intr, encoding=encoding)
    assert "/ground_truth" not in s.counts and s.counts["/camera/camera_info"] == 3
    got = list(iter_bag_frames(tmp_path / "b"))
    assert [(f.camera.width, f.camera.fx) for f in got] == [(W, 50.0)] * 3
    for f, (_, img) in zip(got, frames):
        np.testing.assert_array_equal(f.gray, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    write_bag(tmp_path / "none", frames)
    assert [f.camera for f in iter_bag_frames(tmp_path / "none")] == [None] * 3


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_frames(tmp_path, fmt):
    frames, cams = _scene(3)
    frames = [(n, cv2.GaussianBlur(img, (7, 7), 2)) for n, img in frames]   # jpeg-friendly content
    s = write_bag(tmp_path / "c", frames, cameras=cams, compressed=fmt, encoding="mono8")
    assert s.counts["/camera/image_raw/compressed"] == 3
    assert bag_topics(tmp_path / "c")["/camera/image_raw/compressed"][0] == "sensor_msgs/msg/CompressedImage"
    for f, (_, img) in zip(iter_bag_frames(tmp_path / "c"), frames):
        diff = np.abs(f.gray.astype(int) - cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        assert diff.max() == 0 if fmt == "png" else diff.mean() < 3


def test_undecodable_frames_are_skipped_with_a_reason(tmp_path):
    frames, cams = _scene(4)
    cam = cams[frames[0][0]]
    with BagWriter(tmp_path / "bad", compressed="jpeg") as w:
        for i, (name, img) in enumerate(frames):
            stamp = 10**9 * (i + 1)
            if i == 1:
                w.write_camera_info(stamp, cam)
            if i == 2:
                w.write_compressed_message(stamp, "jpeg", b"\xff\xd8not a jpeg at all")
            else:
                w.write_image(stamp, img, name)
        w.write_image_message(5 * 10**9, encoding="yuv422", width=W, height=H, step=2 * W, data=bytes(2 * W * H),
                              topic="/camera/image_raw/compressed_other")
    skipped = []
    got = list(iter_bag_frames(tmp_path / "bad", on_skip=lambda s, r: skipped.append((s, r))))
    assert [f.stamp_ns for f in got] == [10**9, 2 * 10**9, 4 * 10**9]
    assert got[0].camera is None and got[1].camera.fx == cam.fx     # before / after the first CameraInfo
    assert len(skipped) == 1 and skipped[0][0] == 3 * 10**9 and "cannot decode compressed image" in skipped[0][1]
    skipped.clear()
    assert list(iter_bag_frames(tmp_path / "bad", "/camera/image_raw/compressed_other",
                                on_skip=lambda s, r: skipped.append(r))) == []
    assert "unsupported image encoding 'yuv422'" in skipped[0]


def test_distorted_camera_info_undistorts_frames(tmp_path):
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.integers(0, 256, (H, W), dtype=np.uint8), (5, 5), 1.5)
    cam = CameraPose("", W, H, 60.0, 60.0, 39.5, 29.5)
    D = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])
    with BagWriter(tmp_path / "d", encoding="mono8") as w:
        w.write_camera_info(1, cam, distortion=D)
        w.write_image(1, img)
    f = next(iter_bag_frames(tmp_path / "d"))
    expected = cv2.undistort(img, cam.K, D)                 # OpenCV's own, independent path
    assert np.abs(f.gray.astype(int) - expected.astype(int))[5:-5, 5:-5].mean() < 1.0
    raw = next(iter_bag_frames(tmp_path / "d", undistort=False))
    np.testing.assert_array_equal(raw.gray, img)


def test_missing_topic_lists_the_bag_topics(tmp_path):
    frames, cams = _scene(2)
    write_bag(tmp_path / "b", frames, cameras=cams)
    with pytest.raises(BagError) as e:
        next(iter_bag_frames(tmp_path / "b", "/front/image"))
    msg = str(e.value)
    assert "no topic /front/image" in msg and "/camera/image_raw (sensor_msgs/msg/Image, 2)" in msg \
        and "/ground_truth" in msg
    with pytest.raises(BagError, match="not an image topic"):
        next(iter_bag_frames(tmp_path / "b", "/ground_truth"))
    with pytest.raises(BagError, match="no topic /gt"):
        next(iter_bag_ground_truth(tmp_path / "b", "/gt"))
    with pytest.raises(BagError, match="bag not found"):
        next(iter_bag_frames(tmp_path / "nope"))


def test_writes_are_atomic_and_never_overwrite_silently(tmp_path):
    frames, cams = _scene(3)
    out = tmp_path / "b"
    write_bag(out, frames, cameras=cams)
    with pytest.raises(BagError, match="exists; pass --overwrite"):
        write_bag(out, frames, cameras=cams)

    def failing():
        yield frames[0]
        raise RuntimeError("camera unplugged")
    with pytest.raises(RuntimeError):
        write_bag(out, failing(), cameras=cams, overwrite=True)
    assert len(list(iter_bag_frames(out))) == 3                  # the old bag is intact
    with pytest.raises(BagError, match="not in the cameras file"):
        write_bag(tmp_path / "c", frames, cameras={})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]    # no partial bag, no temp folder
    write_bag(out, frames[:1], cameras=cams, overwrite=True)
    assert len(list(iter_bag_frames(out))) == 1


def test_video_input(tmp_path):
    path = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (W, H))
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    base = cv2.GaussianBlur(np.random.default_rng(2).integers(0, 256, (H, W, 3), dtype=np.uint8), (9, 9), 3)
    for i in range(5):
        vw.write(np.roll(base, 3 * i, axis=1))
    vw.release()
    frames = list(frames_from_video(path))
    assert [n for n, _ in frames] == [f"frame_{i:06d}" for i in range(5)]
    write_bag(tmp_path / "b", frames, rate_hz=15.0)
    got = list(iter_bag_frames(tmp_path / "b"))
    assert len(got) == 5 and got[1].stamp_ns - got[0].stamp_ns == round(1e9 / 15)
    assert np.abs(got[2].gray.astype(int) - cv2.cvtColor(np.roll(base, 6, axis=1), cv2.COLOR_BGR2GRAY)).mean() < 4


def _egoreg(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "egoreg_ros", *args], capture_output=True, text=True, env=env,
                          cwd=str(REPO), timeout=120)


@pytest.mark.slow
def test_cli_bag_write_and_info(tmp_path):
    frames, cams = _scene(4)
    (tmp_path / "imgs").mkdir()
    for n, img in frames:
        cv2.imwrite(str(tmp_path / "imgs" / n), img)
    write_cameras_csv(tmp_path / "cameras.csv", cams.values())
    (tmp_path / "list.txt").write_text("img_002.png\nimg_000.png\n")
    r = _egoreg("bag", "write", "--images", str(tmp_path / "imgs"), "--cameras", str(tmp_path / "cameras.csv"),
                "--out", str(tmp_path / "b"), "--format", "sqlite3", "--rate", "10")
    assert r.returncode == 0, r.stderr
    assert "4 frames" in r.stdout and (tmp_path / "b" / "b.db3").is_file()
    got = list(iter_bag_frames(tmp_path / "b"))
    assert [f.stamp_ns - got[0].stamp_ns for f in got] == [0, 100_000_000, 200_000_000, 300_000_000]
    cams_back = read_cameras_csv(tmp_path / "cameras.csv")
    np.testing.assert_allclose([g.position for g in iter_bag_ground_truth(tmp_path / "b")],
                               [cams_back[n].center for n, _ in frames], atol=1e-9)
    r = _egoreg("bag", "write", "--images", str(tmp_path / "imgs"), "--out", str(tmp_path / "b"))
    assert r.returncode == 2 and "exists; pass --overwrite" in r.stderr and "Traceback" not in r.stderr
    r = _egoreg("bag", "write", "--images", str(tmp_path / "imgs"), "--list", str(tmp_path / "list.txt"),
                "--intrinsics", "50,50,39.5,29.5", "--out", str(tmp_path / "l"), "--overwrite")
    assert r.returncode == 0, r.stderr
    assert [f.name for f in iter_bag_frames(tmp_path / "l")] == ["img_002.png", "img_000.png"]
    r = _egoreg("bag", "info", str(tmp_path / "l"))
    assert r.returncode == 0 and "/camera/camera_info" in r.stdout and "/ground_truth" not in r.stdout
    r = _egoreg("bag", "write", "--images", str(tmp_path / "missing"), "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and "image folder not found" in r.stderr


def test_frames_from_folder_reports_corrupt_images(tmp_path):
    (tmp_path / "a.png").write_bytes(b"not a png")
    with pytest.raises(Exception, match="cannot decode image"):
        list(frames_from_folder(tmp_path))

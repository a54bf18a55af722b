"""A small fuzz test of the readers: random bytes, random truncations and random byte flips of
valid images, cameras.csv, poses.csv, --list files and map manifests. Each read must end in the
reader's own clean error (the ones the CLI prints as one line) or a valid result; anything
else (a traceback, an exception of another type, a hang) fails. Seeded: reproducible."""
from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from egoreg_ros.geometry import CameraPose, rotmat_to_quat
from egoreg_ros.io.cameras import CamerasFileError, read_cameras_csv, write_cameras_csv
from egoreg_ros.io.files import InputError
from egoreg_ros.io.images import read_gray, read_names_file
from egoreg_ros.io.poses import PoseLogWriter, PoseRow, read_poses_csv
from egoreg_ros.map.format import LocalizationMap, MapError

from mapfactory import Scene

N = 150   # mutations per kind of file


def mutations(data: bytes, rng: np.random.Generator, n: int = N):
    """Random truncations, byte flips, inserted junk and pure random bytes of ``data``."""
    for i in range(n):
        kind = i % 4
        if kind == 0:
            yield data[: int(rng.integers(0, len(data)))]
        elif kind == 1:
            b = bytearray(data)
            for _ in range(int(rng.integers(1, 8))):
                b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            yield bytes(b)
        elif kind == 2:
            at = int(rng.integers(0, len(data)))
            yield data[:at] + rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes() + data[at:]
        else:
            yield rng.integers(0, 256, int(rng.integers(0, 2 * len(data) + 1)), dtype=np.uint8).tobytes()


def _valid_camera(c: CameraPose) -> bool:
    vals = [c.width, c.height, c.fx, c.fy, c.cx, c.cy, *c.qvec, *c.tvec]
    return (all(math.isfinite(float(v)) for v in vals) and c.width > 0 and c.height > 0 and c.fx > 0
            and c.fy > 0 and -0.5 <= c.cx <= c.width - 0.5 and -0.5 <= c.cy <= c.height - 0.5 and c.name)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_fuzzed_images_decode_or_raise_input_error(tmp_path, ext):
    rng = np.random.default_rng(1)
    img = (rng.integers(0, 255, (60, 80)) // 32 * 32).astype(np.uint8)
    ok, buf = cv2.imencode(ext, img)
    p = tmp_path / f"f{ext}"
    p.write_bytes(buf.tobytes())
    assert read_gray(p).shape == img.shape                 # the unmutated file reads
    decoded = 0
    for data in mutations(buf.tobytes(), rng):
        p.write_bytes(data)
        try:
            g = read_gray(p)
        except InputError:
            continue
        assert g.dtype == np.uint8 and g.ndim == 2 and g.size > 0
        decoded += 1
    if ext == ".jpg":          # some byte flips leave a JPEG decodable (a PNG's CRCs catch them)
        assert decoded >= 1


def test_fuzzed_cameras_csv_reads_valid_cameras_or_raises(tmp_path):
    rng = np.random.default_rng(2)
    cams = [CameraPose(f"im{i}.jpg", 640, 480, 500.0 + i, 501.0, 319.5, 239.5,
                       rotmat_to_quat(np.eye(3)), np.array([i, -1.0, 2.5])) for i in range(4)]
    write_cameras_csv(tmp_path / "good.csv", cams)
    p = tmp_path / "c.csv"
    read_ok = 0
    for data in mutations((tmp_path / "good.csv").read_bytes(), rng):
        p.write_bytes(data)
        try:
            got = read_cameras_csv(p)
        except CamerasFileError:
            continue
        assert all(_valid_camera(c) and c.name == n for n, c in got.items())
        read_ok += 1
    assert read_ok >= 1


def test_fuzzed_poses_csv_reads_rows_or_raises(tmp_path):
    rng = np.random.default_rng(3)
    cam = CameraPose("a", 640, 480, 500.0, 500.0, 319.5, 239.5, np.array([1.0, 0, 0, 0]), np.zeros(3))
    with PoseLogWriter(tmp_path / "good.csv") as w:
        for i in range(4):
            w.write(PoseRow(f"f{i}", cam.with_pose(cam.qvec, [i, 0, 0]), i != 2, 40 + i, 0.1, np.eye(6), 50,
                            "ok" if i != 2 else "failed: no matches"))
    p = tmp_path / "p.csv"
    read_ok = 0
    for data in mutations((tmp_path / "good.csv").read_bytes(), rng):
        p.write_bytes(data)
        try:
            rows = read_poses_csv(p)
        except CamerasFileError:
            continue
        for r in rows.values():
            assert isinstance(r, PoseRow)
            if r.registered:                 # a registered row always carries a whole pose
                assert r.camera is not None and r.status in ("ok", "")
                assert r.camera.qvec.shape == (4,) and r.camera.tvec.shape == (3,)
        read_ok += 1
    assert read_ok >= 1


def test_fuzzed_labels_csv_reads_or_raises(tmp_path):
    from egoreg_ros.io.labels import FrameLabel, read_labels_csv
    rng = np.random.default_rng(6)
    good = ("name,unstable,angular_speed_deg_s,blur_px,landmark_fraction\n"
            + "".join(f"{i:06d}.png,{i % 2},{10.0 * i},{0.5 * i},0.{i}\n" for i in range(8))).encode()
    p = tmp_path / "labels.csv"
    p.write_bytes(good)
    assert len(read_labels_csv(p)) == 8
    for data in mutations(good, rng):
        p.write_bytes(data)
        try:
            labels = read_labels_csv(p)
        except InputError:
            continue
        assert all(isinstance(lb, FrameLabel) and lb.unstable in (0, 1) for lb in labels.values())


def test_fuzzed_names_files_read_or_raise(tmp_path):
    rng = np.random.default_rng(4)
    good = "".join(f"{i:04d}.jpg\n" for i in range(10)).encode()
    p = tmp_path / "names.txt"
    for data in mutations(good, rng):
        p.write_bytes(data)
        try:
            names = read_names_file(p)
        except InputError:
            continue
        assert all(isinstance(n, str) and n and n == n.strip() for n in names)


def test_fuzzed_manifests_load_or_raise_map_error(tmp_path):
    rng = np.random.default_rng(5)
    src = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "good")
    text = (src / "manifest.json").read_bytes()
    m = tmp_path / "m"
    shutil.copytree(src, m)
    assert LocalizationMap(m).db_image(0).name == "db_00.png"      # the unmutated map loads
    cases = list(mutations(text, rng, 60))
    # structurally odd but valid JSON, which a byte flip rarely makes
    doc = json.loads(text)
    cases += [b"1", b"[]", b"null", b'"map"', json.dumps({**doc, "files": []}).encode(),
              json.dumps({**doc, "files": {"cameras.csv": 7}}).encode(),
              json.dumps({**doc, "features": "sift"}).encode(), json.dumps({**doc, "features": [3]}).encode()]
    for data in cases:
        (m / "manifest.json").write_bytes(data)
        try:
            lm = LocalizationMap(m)
            lm.summary()
            lm.db_image(0)
        except MapError:
            continue

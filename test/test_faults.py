"""The fault campaign's classes of bad input (issue 11), one test per class: each gives a clear
one-line error with exit status 2, a skipped row with its reason, or a warning; never a
traceback, a hang or a wrong pose reported ``ok``; nothing already written is lost."""
from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from egoreg_ros.io.cameras import CAMERA_COLUMNS, CamerasFileError, read_cameras_csv
from egoreg_ros.io.files import InputError
from egoreg_ros.io.images import read_gray
from egoreg_ros.io.poses import PoseLogWriter, PoseRow, read_poses_csv
from egoreg_ros.map.format import LocalizationMap, MapError, MapWriter, recover_leftovers

from mapfactory import Scene
from test_cli_errors import assert_clean_error, egoreg

HEADER = ",".join(CAMERA_COLUMNS) + "\n"
GOOD = "00.png,160,120,100,100,79.5,59.5,1,0,0,0,0,0,0\n"


# ---------------------------------------------------------------- shared inputs
def png_claiming(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height (its data is a few bytes)."""
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)  # noqa: E731
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def jpeg_claiming(width: int, height: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.zeros((16, 16), np.uint8))
    b = bytearray(buf.tobytes())
    sof = b.find(b"\xff\xc0")
    struct.pack_into(">HH", b, sof + 5, height, width)
    return bytes(b)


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


# ---------------------------------------------------------------- cameras.csv, validated on read
@pytest.mark.parametrize("row, message", [
    ("01.png,160,120,-100,100,79.5,59.5,1,0,0,0,0,0,0\n", "focal lengths must be positive"),
    ("01.png,160,120,0,100,79.5,59.5,1,0,0,0,0,0,0\n", "focal lengths must be positive"),
    ("01.png,160,120,nan,100,79.5,59.5,1,0,0,0,0,0,0\n", "fx not a finite number"),
    ("01.png,160,120,100,inf,79.5,59.5,1,0,0,0,0,0,0\n", "fy not a finite number"),
    ("01.png,160,120,79.5,59.5,200,150,1,0,0,0,0,0,0\n", "principal point (200, 150) outside the 160x120 image"),
    ("01.png,160,120,100,100,-3,59.5,1,0,0,0,0,0,0\n", "principal point"),
    ("01.png,160.5,120,100,100,79.5,59.5,1,0,0,0,0,0,0\n", "width and height must be positive integers"),
    ("01.png,0,120,100,100,0,59.5,1,0,0,0,0,0,0\n", "width and height must be positive integers"),
    ("01.png,160,120,100,100,79.5,59.5,0,0,0,0,0,0,0\n", "quaternion (qw, qx, qy, qz) is zero"),
    ("01.png,160,120,100,100,79.5,59.5,1,0,0,0,nan,0,0\n", "tx not a finite number"),
    (",160,120,100,100,79.5,59.5,1,0,0,0,0,0,0\n", "empty name"),
    ("01.png,160,120,100\n", "cannot read camera row"),
    (GOOD, "'00.png' is listed twice (first on line 2)"),
])
def test_cameras_csv_rejects_rows_that_gave_wrong_poses(tmp_path, row, message):
    p = tmp_path / "cams.csv"
    p.write_text(HEADER + GOOD + row)
    with pytest.raises(CamerasFileError) as e:
        read_cameras_csv(p)
    assert message in str(e.value) and f"{p}:3" in str(e.value)


def test_cameras_csv_header_only_binary_and_foreign_files(tmp_path):
    p = tmp_path / "cams.csv"
    p.write_text(HEADER)
    assert read_cameras_csv(p) == {}                     # like a file missing every name
    p.write_bytes(os.urandom(2000) + b"\xff\xfe")
    with pytest.raises(CamerasFileError, match="not a cameras file"):
        read_cameras_csv(p)
    p.write_bytes(HEADER.encode() + b"00.png,160\x00,120\n")
    with pytest.raises(CamerasFileError):
        read_cameras_csv(p)
    p.write_text("a,b\n1,2\n")
    with pytest.raises(CamerasFileError, match="missing columns"):
        read_cameras_csv(p)
    p.write_text(HEADER + GOOD)
    assert read_cameras_csv(p)["00.png"].fx == 100.0    # a good file still reads


@pytest.mark.slow
def test_commands_refuse_bad_intrinsics_with_one_line(tmp_path, tiny_map, photos):
    cams = tmp_path / "cams.csv"
    cams.write_text(HEADER + "".join(f"{i:02d}.png,160,120,-100,100,79.5,59.5,1,0,0,0,0,0,0\n" for i in range(3)))
    out = tmp_path / "p.csv"
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--cameras", cams, "--out", out),
                       "focal lengths must be positive")
    assert not out.exists()
    cams.write_text(HEADER + "".join(f"{i:02d}.png,160,120,nan,100,79.5,59.5,1,0,0,0,0,0,0\n" for i in range(3)))
    # NaN fx for map build: refused before COLMAP (which hung on it for over 300 s)
    assert_clean_error(egoreg("map", "build", "--images", photos, "--cameras", cams, "--out", tmp_path / "m"),
                       "fx not a finite number")
    good = tmp_path / "good.csv"
    good.write_text(HEADER + "".join(f"{i:02d}.png,160,120,100,100,79.5,59.5,1,0,0,0,0,0,{i}\n" for i in range(3)))
    align = tmp_path / "align.csv"
    align.write_text(HEADER + "".join(f"{i:02d}.png,160,120,100,100,79.5,59.5,1,0,0,0,nan,0,{i}\n" for i in range(3)))
    assert_clean_error(egoreg("map", "build", "--images", photos, "--cameras", good, "--align", align,
                              "--out", tmp_path / "m"), "tx not a finite number")
    align.write_text(HEADER)
    assert_clean_error(egoreg("map", "build", "--images", photos, "--cameras", good, "--align", align,
                              "--out", tmp_path / "m"), "alignment needs ground truth for at least 3 of the images")
    # header only: every name missing
    cams.write_text(HEADER)
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--cameras", cams, "--out", out),
                       "no intrinsics for 3 of the 3 query image(s)")
    assert_clean_error(egoreg("map", "build", "--images", photos, "--cameras", cams, "--out", tmp_path / "m"),
                       "no intrinsics for 3 image(s)")
    assert_clean_error(egoreg("register", "--map", tiny_map, "--bag", photos, "--cameras", cams, "--out", out),
                       "lists no camera (header only)")
    # binary --cameras, binary --gt, binary poses
    cams.write_bytes(bytes(range(256)) * 8)
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--cameras", cams, "--out", out),
                       "not a cameras file")
    assert_clean_error(egoreg("map", "build", "--images", photos, "--cameras", cams, "--out", tmp_path / "m"),
                       "not a cameras file")
    assert_clean_error(egoreg("eval", "--gt", cams, good), "not a cameras file")
    assert_clean_error(egoreg("eval", "--gt", good, cams), "not a poses file")
    assert not (tmp_path / "m").exists() and not list(tmp_path.glob(".m.*"))


# ---------------------------------------------------------------- images whose header lies
@pytest.mark.parametrize("data", [png_claiming(100000, 100000), jpeg_claiming(65000, 65000)], ids=["png", "jpeg"])
def test_huge_image_header_is_an_input_error(tmp_path, data):
    p = tmp_path / "huge.img"
    p.write_bytes(data)
    with pytest.raises(InputError, match="image too large"):
        read_gray(p)


def test_huge_images_cost_one_row_each_not_the_run(tmp_path, tiny_map, photos):
    (photos / "01.png").write_bytes(png_claiming(100000, 100000))
    (photos / "03.jpg").write_bytes(jpeg_claiming(65000, 65000))
    cv2.imwrite(str(photos / "04.png"), np.zeros((120, 160), np.uint8))
    out = tmp_path / "p.csv"
    r = egoreg("register", "--map", tiny_map, "--images", photos, "--out", out)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    rows = read_poses_csv(out)
    assert list(rows) == ["00.png", "01.png", "02.png", "03.jpg", "04.png"]     # frames after them too
    for bad in ("01.png", "03.jpg"):
        assert rows[bad].status.startswith("skipped: image too large") and not rows[bad].registered
    assert rows["04.png"].status != "" and not rows["04.png"].status.startswith("skipped")


@pytest.mark.slow
def test_map_build_skips_an_unreadable_photo(tmp_path, synthetic_scene):
    """A photo with a lying header costs that photo: the map is built from the others."""
    images = tmp_path / "images"
    shutil.copytree(synthetic_scene / "images", images)
    names = sorted(p.name for p in images.iterdir())
    (images / names[3]).write_bytes(png_claiming(100000, 100000))
    cams = synthetic_scene / "cameras.csv"
    r = egoreg("map", "build", "--images", images, "--cameras", cams, "--align", cams, "--out", tmp_path / "m")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert f"skipping {names[3]}: image too large" in r.stderr
    m = LocalizationMap(tmp_path / "m")
    assert names[3] not in m.db_names and len(m.cameras) >= len(names) - 3


# ---------------------------------------------------------------- damaged map, checksum updated
def _damage_with_matching_checksum(map_dir: Path, rel: str) -> None:
    p = map_dir / rel
    b = bytearray(p.read_bytes())
    mid = len(b) // 2
    b[mid:mid + 64] = os.urandom(64)
    p.write_bytes(bytes(b))
    mf = json.loads((map_dir / "manifest.json").read_text())
    mf["files"][rel] = {"sha256": hashlib.sha256(bytes(b)).hexdigest(), "bytes": len(b)}
    (map_dir / "manifest.json").write_text(json.dumps(mf))


@pytest.mark.parametrize("version, rel", [(2, "features/sift/offsets.npy"), (2, "points3D.npz"),
                                          (2, "retrieval/sift.npz"), (1, "features/sift.npz")])
def test_damaged_array_inside_a_map_is_a_clear_error(tmp_path, tiny_map, photos, version, rel):
    m = tmp_path / "map"
    if version == 2:
        shutil.copytree(tiny_map, m)
    else:                                            # the version-1 layout (still read)
        Scene(seed=1, n_points=600, n_db=3).write_map(m, version=1)
    _damage_with_matching_checksum(m, rel)
    r = egoreg("register", "--map", m, "--images", photos, "--out", tmp_path / "p.csv")
    assert_clean_error(r, "damaged map")
    if rel != "retrieval/sift.npz":
        assert_clean_error(egoreg("map", "info", m), "damaged map")


# ---------------------------------------------------------------- output that cannot be written
@pytest.mark.slow
def test_out_a_directory_read_only_or_full(tmp_path, tiny_map, photos, monkeypatch):
    d = tmp_path / "outdir"
    d.mkdir()
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--out", d), "is a folder")
    assert_clean_error(egoreg("map", "build", "--images", photos, "--out", tmp_path / "photos" / "00.png",
                              "--overwrite"), "is a file, not a map folder")
    # disk full: /dev/full fails every write with ENOSPC
    if Path("/dev/full").exists():
        assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--out", "/dev/full",
                                  "--overwrite"), "No space left on device")
    # a read-only folder (simulated: the tests may run as root, which ignores permissions)
    from egoreg_ros.cli import main
    real_open = open

    def read_only_open(file, mode="r", *a, **k):
        if str(file).startswith(str(tmp_path / "ro")) and any(c in mode for c in "wax+"):
            raise PermissionError(errno.EACCES, "Permission denied", str(file))
        return real_open(file, mode, *a, **k)
    monkeypatch.setattr("builtins.open", read_only_open)
    (tmp_path / "ro").mkdir()
    assert main(["-q", "register", "--map", str(tiny_map), "--images", str(photos),
                 "--out", str(tmp_path / "ro" / "p.csv")]) == 2


def test_a_failed_row_write_leaves_every_earlier_row_whole(tmp_path, caplog):
    """Disk full in the middle of a row: the file is cut back to the rows before it; a row cut
    short anyway (a crash: 44 cells) is skipped by the reader with a warning, not counted as registered."""
    from egoreg_ros.io.poses import POSE_COLUMNS
    path = tmp_path / "p.csv"
    cam = read_cameras_csv(_write(tmp_path / "c.csv", HEADER + GOOD))["00.png"]
    w = PoseLogWriter(path)
    w.write(PoseRow("a", cam, True, 50, 0.1, np.eye(6), 60, "ok"))
    w.write(PoseRow("b", cam, True, 51, 0.1, np.eye(6), 61, "ok"))
    real_write = w._f.write

    def full(data):
        real_write(data[: len(data) // 3])          # part of the row reaches the disk ...
        raise OSError(errno.ENOSPC, "No space left on device")
    w._f.write = full
    with pytest.raises(InputError, match="No space left on device.*keeps the 2 row"):
        w.write(PoseRow("c", cam, True, 52, 0.1, np.eye(6), 62, "ok"))
    w._f.write = real_write
    w.close()
    rows = read_poses_csv(path)
    assert list(rows) == ["a", "b"] and all(r.registered for r in rows.values())
    # a row cut short (44 of the 54 cells) by a crash: skipped with a warning
    text = path.read_text()
    last = text.splitlines()[-1].split(",")
    path.write_text(text + ",".join(["c"] + last[1:44]) + "\n")
    with caplog.at_level("WARNING"):
        rows = read_poses_csv(path)
    assert list(rows) == ["a", "b"]
    assert f"skipping a malformed row (44 cells, the header has {len(POSE_COLUMNS)})" in caplog.text


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


# ---------------------------------------------------------------- a reader that goes away
@pytest.mark.slow
def test_map_info_into_a_closed_pipe_exits_quietly(tiny_map):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    for _ in range(3):
        p = subprocess.Popen([sys.executable, "-m", "egoreg_ros", "map", "info", str(tiny_map)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        p.stdout.close()                             # `| head -0`: the reader is gone before the output
        err = p.stderr.read().decode()
        rc = p.wait(120)
        assert rc == 141 and "Traceback" not in err and "BrokenPipe" not in err, (rc, err)
    r = subprocess.run(f"{sys.executable} -m egoreg_ros map info {tiny_map} | head -1", shell=True,
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.stdout.startswith("map ") and len(r.stdout.splitlines()) == 1
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr


# ---------------------------------------------------------------- messages that said the wrong thing
@pytest.mark.slow
def test_messages_name_the_actual_problem(tmp_path, tiny_map, photos):
    out = tmp_path / "p.csv"
    empty = _write(tmp_path / "empty.txt", "# nothing\n")
    assert_clean_error(egoreg("register", "--map", tiny_map, "--images", photos, "--list", empty, "--out", out),
                       "no image names in the list")
    assert_clean_error(egoreg("register", "--map", tiny_map, "--video", photos, "--out", out),
                       "is a folder (a folder of images: --images)")
    assert not out.exists()                          # refused before the output is opened
    assert_clean_error(egoreg("register", "--map", tiny_map, "--bag", photos, "--out", out),
                       "not a rosbag2 recording")
    _write(photos / "metadata.yaml", "just a string\n")
    r = egoreg("register", "--map", tiny_map, "--bag", photos, "--out", out)
    assert_clean_error(r, "metadata.yaml is not rosbag2 metadata")
    assert "string indices" not in r.stderr
    one = _write(tmp_path / "one.txt", "00.png\n")
    assert_clean_error(egoreg("map", "build", "--images", photos, "--list", one, "--out", tmp_path / "m"),
                       "a map needs at least 2 overlapping photos")


# ---------------------------------------------------------------- builds killed mid-way
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_leftovers_of_killed_builds_are_removed_and_the_old_map_restored(tmp_path, caplog):
    out = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "map")
    before = LocalizationMap(out).summary()["database images"]
    pid = _dead_pid()
    # killed between the two renames of a commit: the old map moved aside, the new one not in place
    os.replace(out, tmp_path / f".map.old-{pid}")
    (tmp_path / f".map.building-{pid}-abc").mkdir()
    (tmp_path / ".map.building-legacy").mkdir()                 # an older build's name (no pid)
    (tmp_path / f".map.building-{os.getpid()}-mine").mkdir()    # a live build: left alone
    with caplog.at_level("WARNING"):
        m = LocalizationMap(out)                                # the next reader restores it
    assert m.summary()["database images"] == before and "restoring the previous map" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".map.building-{os.getpid()}-mine", "map"]
    shutil.rmtree(tmp_path / f".map.building-{os.getpid()}-mine")
    # ... and the next build of the same path cleans up too
    (tmp_path / f".map.building-{pid}-xyz").mkdir()
    (tmp_path / f".map.old-{pid}").mkdir()
    with pytest.raises(MapError, match="already exists"):
        MapWriter(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map"]
    recover_leftovers(tmp_path / "never_built")                  # nothing to do: no error


def test_kill_9_between_the_renames_never_leaves_the_path_without_a_map(tmp_path):
    """A real kill -9 of a process committing over an existing map, stopped between its renames."""
    out = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "map")
    ready = tmp_path / "ready"
    code = f"""
import os, sys, time
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
from mapfactory import Scene
import egoreg_ros.map.format as F
real = os.replace
def replace(a, b):
    real(a, b)
    if str(a) == {str(out)!r}:      # the commit's first rename: the old map moved aside
        open({str(ready)!r}, "w").close()
        time.sleep(600)
F.os.replace = replace
Scene(seed=3, n_points=300, n_db=4).write_map({str(out)!r}, overwrite=True)
"""
    p = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        for _ in range(6000):            # up to 5 min on a loaded machine
            if ready.exists() or p.poll() is not None:
                break
            __import__("time").sleep(0.05)
        assert ready.exists(), p.poll()
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert not out.exists()                                        # the window the kill hit
    assert LocalizationMap(out).summary()["database images"] == 3  # the old map, restored
    assert sorted(x.name for x in tmp_path.iterdir()) == ["map", "ready"]

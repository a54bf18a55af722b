"""The whole offline pipeline on the synthetic landmark: map build -> sequence registration
(pruning + window) -> errors against the exact ground truth.

Thresholds (small preset, 320x240 frames, seed 0), set from measurement with margin:
by day SIFT registers 33/33 of the steady frames that see the landmark, median camera-centre
error 0.012 m, worst 0.03 m, worst rotation 0.09 deg -> asserted: >= 90 % registered, median
< 0.05 m, every pose < 0.25 m and < 1 deg. At night SIFT registers 31/33, median 0.32 m, worst
1.2 m -> asserted: >= 75 % within 2 m. Frames labelled unstable must mostly be pruned.
"""
import numpy as np
import pytest

from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.config import LocalizerConfig
from egoreg_ros.eval.accuracy import evaluate
from egoreg_ros.localizer import Localizer
from egoreg_ros.map.format import LocalizationMap
from egoreg_ros.registration import intrinsics_lookup, register_frames
from egoreg_ros.io.sources import image_folder_frames

from conftest import registrable_frames


@pytest.fixture(scope="module")
def walk_a(synthetic_scene):
    return synthetic_scene / "sequences" / "walk_a"


@pytest.fixture(scope="module")
def day(synthetic_map, walk_a):
    return _register(synthetic_map, walk_a, "images")


def _register(map_dir, seq, folder, method="sift", names_file=None):
    loc = Localizer(LocalizerConfig(map_path=str(map_dir), method=method))
    gt = read_cameras_csv(seq / "cameras.csv")
    rows = register_frames(loc, image_folder_frames(seq / folder, names_file), intrinsics_lookup(gt), sequence=True)
    return gt, {r.name: r for r in rows}


def test_map_of_the_synthetic_landmark(synthetic_map, synthetic_scene):
    m = LocalizationMap(synthetic_map)
    st = m.manifest["stats"]
    assert st["registered_images"] == st["input_images"] == len(read_cameras_csv(synthetic_scene / "cameras.csv"))
    assert m.manifest["alignment"]["center_rms_m"] < 0.05      # measured 0.011 m
    # every database camera of the map is where the ground truth puts it
    gt = read_cameras_csv(synthetic_scene / "cameras.csv")
    err = [np.linalg.norm(m.cameras[n].center - gt[n].center) for n in m.cameras]
    assert max(err) < 0.1


def test_synthetic_day_sequence_registers_accurately(day, walk_a):
    gt, rows = day
    steady = registrable_frames(walk_a)
    assert len(steady) >= 25
    ev = evaluate(gt, rows, steady)
    s = ev.stats()
    assert s["registered"] >= 0.9 * len(steady), s
    assert s["median_pos_m"] < 0.05, s
    assert max(p for p, _ in ev.registered.values()) < 0.25
    assert max(r for _, r in ev.registered.values()) < 1.0
    # covariance present and positive definite for every registered frame
    for n in ev.registered:
        assert np.all(np.linalg.eigvalsh(rows[n].covariance) > 0)


def test_synthetic_night_sequence_with_sift(synthetic_map, walk_a):
    gt, rows = _register(synthetic_map, walk_a, "images_night")
    steady = registrable_frames(walk_a)
    ev = evaluate(gt, rows, steady)
    within = sum(p < 2.0 for p, _ in ev.registered.values())
    assert within >= 0.75 * len(steady), ev.stats()


def test_fast_head_turns_are_pruned(day, walk_a):
    import csv
    _, rows = day
    with open(walk_a / "labels.csv", newline="") as f:
        labels = {r["name"]: int(r["unstable"]) for r in csv.DictReader(f)}
    unstable = [n for n, u in labels.items() if u]
    assert unstable, "the sequence has a fast head turn"
    pruned = [n for n in unstable if rows[n].status.startswith("pruned")]
    assert len(pruned) >= 0.8 * len(unstable)
    steady_pruned = [n for n, u in labels.items() if not u and rows[n].status.startswith("pruned")]
    assert len(steady_pruned) <= 0.2 * (len(labels) - len(unstable))


def _single_camera_csv(seq, path):
    from egoreg_ros.io.cameras import write_cameras_csv
    first = read_cameras_csv(seq / "cameras.csv")["000000.png"]
    write_cameras_csv(path, [first])      # one row: the rig's calibration, for every frame
    return path


def _check_against_gt(poses_csv, seq, name_of):
    from egoreg_ros.io.poses import read_poses_csv
    gt = read_cameras_csv(seq / "cameras.csv")
    rows = read_poses_csv(poses_csv)
    steady = registrable_frames(seq)
    est = {name_of(n): r for n, r in rows.items()}
    s = evaluate(gt, est, steady).stats()
    assert s["registered"] >= 0.8 * len(steady) and s["median_pos_m"] < 0.1, s


def test_register_cli_on_a_video_file(synthetic_map, walk_a, tmp_path):
    import cv2
    from egoreg_ros.cli import main
    path = tmp_path / "walk_a.avi"
    names = sorted(p.name for p in (walk_a / "images").iterdir())
    first = cv2.imread(str(walk_a / "images" / names[0]))
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, first.shape[1::-1])
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for n in names:
        vw.write(cv2.imread(str(walk_a / "images" / n)))
    vw.release()
    out = tmp_path / "poses.csv"
    assert main(["-q", "register", "--map", str(synthetic_map), "--video", str(path), "--cameras",
                 str(_single_camera_csv(walk_a, tmp_path / "cam.csv")), "--method", "sift", "--out", str(out)]) == 0
    _check_against_gt(out, walk_a, lambda n: f"{int(n.split('_')[1]):06d}.png")


def test_register_cli_on_a_bag(synthetic_map, walk_a, tmp_path):
    from egoreg_ros.io.bag import write_bag
    from egoreg_ros.io.sources import frames_from_folder
    from egoreg_ros.cli import main
    bag = write_bag(tmp_path / "walk_a", frames_from_folder(walk_a / "images", gray=True),
                    cameras=read_cameras_csv(walk_a / "cameras.csv"), encoding="mono8").path
    out = tmp_path / "poses.csv"
    # intrinsics from the bag's CameraInfo; frame names from the bag's metadata
    assert main(["-q", "register", "--map", str(synthetic_map), "--bag", str(bag), "--method", "sift",
                 "--out", str(out)]) == 0
    _check_against_gt(out, walk_a, lambda n: n)


def test_retrieval_ranks_the_best_matching_photos_first(synthetic_map, walk_a):
    """For steady day frames, the photo with the most ground-truth-consistent SIFT matches
    (ratio test, within 3 px of the GT epipolar line: an oracle independent of retrieval) is
    among the top 3 retrieved of the 14 (chance: 3/14). Measured: 15 of 17 frames."""
    from egoreg_ros.features import get_extractor
    from egoreg_ros.io.images import read_gray
    from egoreg_ros.matchers.nearest_neighbor import ratio_test_matches
    from egoreg_ros.eval.pairs import epipolar_distances, fundamental_from_cameras
    m = LocalizationMap(synthetic_map)
    gt = read_cameras_csv(walk_a / "cameras.csv")
    sift = get_extractor("sift")
    hits, frames = 0, registrable_frames(walk_a)[::2]
    for n in frames:
        fq = sift.extract(read_gray(walk_a / "images" / n))
        good = []
        for i, name in enumerate(m.db_names):
            db = m.db_image(i)
            mt = ratio_test_matches(fq.descriptors, db.features.descriptors)
            F = fundamental_from_cameras(gt[n], m.cameras[name])
            d2, d1 = epipolar_distances(F, fq.keypoints[mt[:, 0]], db.features.keypoints[mt[:, 1]])
            good.append(int((np.maximum(d1, d2) < 3.0).sum()))
        top, _ = m.retrieval("sift").query(fq.descriptors, 3)
        hits += int(np.argmax(good)) in set(top.tolist())
    assert hits >= 0.7 * len(frames), (hits, len(frames))


def test_sp_temp_on_a_sequence_starts_without_the_window_then_registers(synthetic_map, walk_a, tmp_path):
    """The full method on a stream (its first 12 frames, steady walking): the first frame (no
    previous frame yet) is matched without the temporal term (the window is shortened to the
    current frame, issue 13), never an exception; the frames register (measured before the
    change: 11/11 of the frames after the first, median 0.012 m)."""
    names = sorted(p.name for p in (walk_a / "images").iterdir())[:12]
    (tmp_path / "first.txt").write_text("\n".join(names) + "\n")
    gt, rows = _register(synthetic_map, walk_a, "images", method="sp_temp", names_file=tmp_path / "first.txt")
    first = rows[names[0]]
    assert first.registered, first.status                      # as sp (day synthetic: sp 18/18)
    s = evaluate(gt, rows, names).stats()
    assert s["registered"] >= 9 and s["median_pos_m"] < 0.05, s

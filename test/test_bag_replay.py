"""The bag-replay test: synthetic egocentric day and night sequences written to rosbag2,
played by ``egoreg bag play`` in one process, localized by the node in another, and
collected over DDS by a subscriber standing in for an AR app, which compares each pose with
``/ground_truth`` of the same stamp. Each replay has its own ROS_DOMAIN_ID.

How many frames get registered depends on the machine's load (the worker registers the newest
frame and drops the rest; images come best-effort), so the tests assert on what the node did
with the frames it attempted: the fraction of attempts that registered (the node's
``registered / registrations``) and the accuracy of every pose published, never on absolute
counts. Thresholds (small preset, 320x240, playback at half speed) set from measurement with
margin; measured figures are given beside each.
"""
import numpy as np
import pytest

from egoreg_ros.io.bag import write_bag
from egoreg_ros.io.sources import frames_from_folder
from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.ros.harness import allocate_domain_id, match_ground_truth, run_replay

pytest.importorskip("rclpy")
pytestmark = [pytest.mark.ros, pytest.mark.slow]

@pytest.fixture(scope="module")
def bags(synthetic_scene, tmp_path_factory):
    seq = synthetic_scene / "sequences" / "walk_a"
    cams = read_cameras_csv(seq / "cameras.csv")
    out = tmp_path_factory.mktemp("bags")
    return {cond: write_bag(out / cond, frames_from_folder(seq / folder, gray=True), cameras=cams,
                            encoding="mono8").path
            for cond, folder in (("day", "images"), ("night", "images_night"))}


def _replay(bag, map_dir, method="sift", **params):
    """The node as a registration service (``track: false``: one pose per registration); the
    continuous localizer has its own replay test below."""
    run = run_replay(bag, {"map_path": str(map_dir), "method": method, "max_registration_rate": 0.0,
                           "track": False, **params}, allocate_domain_id(), rate=0.5)
    assert run.node_rc == 0 and run.play_rc == 0, run.node_log
    err = match_ground_truth(run.poses, run.ground_truth)
    c = run.counters()
    assert err["unmatched"] == 0                                 # every pose carries an image stamp
    assert c["registered"] == len(run.poses) >= 1, (c, run.node_log[-2000:])
    # every frame that reached the front end was pruned, dropped or attempted
    assert c["registrations"] + c["frames_dropped"] + c["frames_pruned"] == c["frames_front_end"], c
    return run, err


def _registered_fraction_at_least(run, fraction):
    """registered >= fraction x attempted, less one attempt (few attempts on a loaded machine:
    which frames are attempted depends on the load, and one may be a hard one)."""
    c = run.counters()
    assert c["registered"] >= fraction * c["registrations"] - 1, (c, run.node_log[-2000:])


def test_day_replay_localizes_against_the_map(bags, synthetic_map):
    """Measured: 6-12 poses, every attempt registered, median 0.012-0.015 m, worst 0.04 m / 0.15 deg."""
    run, err = _replay(bags["day"], synthetic_map)
    c = run.counters()
    _registered_fraction_at_least(run, 0.8)
    assert np.median(err["position_m"]) < 0.05
    assert np.mean(err["position_m"] < 0.25) >= 0.9
    assert np.mean(err["rotation_deg"] < 1.0) >= 0.9
    if c["frames_received"] == 45:                               # all frames came: the head turn did
        assert c["frames_pruned"] >= 1
    assert all(p.frame_id == "map" for p in run.poses)
    assert all(np.all(np.linalg.eigvalsh(p.covariance) > 0) for p in run.poses)


def test_night_replay_localizes_against_the_day_map(bags, synthetic_map):
    """Measured: 10-18 poses, every attempt registered, median 0.28-0.42 m, worst 1.16 m / 3 deg."""
    run, err = _replay(bags["night"], synthetic_map)
    _registered_fraction_at_least(run, 0.6)
    assert np.mean(err["position_m"] < 2.0) >= 0.9
    assert np.median(err["position_m"]) < 1.0


def test_full_method_replay_by_day(bags, synthetic_map):
    """sp_temp through the node: the KLT window is kept on the executor thread, tracked from
    the worker. Measured: 2-5 poses (2 of 3 attempts), median 0.015-0.017 m, worst 0.034 m."""
    run, err = _replay(bags["day"], synthetic_map, method="sp_temp")
    _registered_fraction_at_least(run, 0.6)
    assert np.median(err["position_m"]) < 0.05


def test_xfeat_replay_at_night(bags, synthetic_xfeat_map):
    """XFeat at night through the continuous node (the gates in front of ~/pose): at 320x240
    some XFeat night registrations are false and confident (on the suite's map, frame 34's is
    2.4 m off with position sigma ~0.1 m; on other builds frames 36 and 38, 2.1-2.5 m, sigma
    0.05 m), so the node must hold them back: no published pose 5 m off (the issue's bound).
    How many poses arrive, and which frames get registered, depends on the load (XFeat
    registrations take 0.6 s of CPU, 1-2 s of wall time on a busy machine), so only that
    registrations ran is asserted, not a count; the accuracy is asserted on a fixed schedule
    without DDS (test_continuous.py::test_xfeat_at_night_publishes_no_pose_a_metre_off).
    Measured: 60 replays beside a busy core (the node with the hand-over fix of e4c6d52, a map
    of another build), 0-11 poses each, worst 1.09 m; one CI run before that fix published 5
    poses ~2.2 m off after 5 right ones, so a median bound here failed once in ~12 runs."""
    run = run_replay(bags["night"], {"map_path": str(synthetic_xfeat_map), "method": "xfeat",
                                     "max_registration_rate": 2.0}, allocate_domain_id(), rate=0.25)
    assert run.node_rc == 0 and run.play_rc == 0, run.node_log
    err = match_ground_truth(run.poses, run.ground_truth)
    c = run.counters()
    assert err["unmatched"] == 0
    assert c["registrations"] >= 1, c
    if len(err["position_m"]):
        assert np.max(err["position_m"]) < 5.0, (err["position_m"], c)


def test_continuous_replay_publishes_tracked_poses_between_registrations(bags, synthetic_map):
    """The continuous node at a tenth of real time with at most two registrations a second (so
    that registrations finish while the clip plays, even on a loaded machine, and frames come
    between them): poses for frames between registrations (tracked), each with its image's
    stamp, none far from the ground truth, never stepping back in time. The first registration
    publishes (``cold_start_confirm`` off: the confirmation rule is tested without DDS in
    test_continuous.py; with it, a stress run at load 6 finished one registration in time and
    published nothing). (Unthrottled on an idle machine every kept frame is registered before
    the next arrives and every pose is a re-seed.) Measured: worst error 0.05 m."""
    run = run_replay(bags["day"], {"map_path": str(synthetic_map), "method": "sift", "max_registration_rate": 2.0,
                                   "cold_start_confirm": False},
                     allocate_domain_id(), rate=0.1)
    assert run.node_rc == 0 and run.play_rc == 0, run.node_log
    err = match_ground_truth(run.poses, run.ground_truth)
    c = run.counters()
    assert err["unmatched"] == 0                       # every pose carries an image stamp
    assert len(err["position_m"]) >= 1, (c, run.node_log[-3000:])
    assert np.max(err["position_m"]) < 0.5             # never a jump (measured worst: see module doc)
    assert c["poses_tracked"] + c["poses_registered"] >= len(run.poses)   # reliable, but keep-last 10
    assert c["poses_tracked"] >= 1 and len(run.poses) > c["registrations_accepted"], c
    stamps = [p.stamp_ns for p in run.poses]
    assert stamps == sorted(stamps)                    # the pose stream never steps back in time

"""The bag-replay test: synthetic egocentric day and night sequences written to rosbag2,
played by ``egoreg bag play`` in one process, localized by the node in another, and
collected over DDS by a subscriber standing in for an AR app, which compares each pose with
``/ground_truth`` of the same stamp. Each replay has its own ROS_DOMAIN_ID.

Thresholds (small preset, 320x240, sift, playback at half speed), set from measurement with
margin. Measured here (2 runs each, 2 cores): day 12 poses (45 frames: 11 pruned, 22 dropped
while the worker was busy), median error 0.012 m, worst 0.04 m / 0.15 deg; night 14-18 poses,
median 0.35-0.42 m, worst 1.16 m / 3 deg. How many poses arrive depends on the machine's
speed (the worker registers the newest frame and drops the rest), so the counts asserted
are half the measured ones; the accuracy bounds are 5x the measured worst.
"""
import numpy as np
import pytest

from egoreg_ros.io.bag import frames_from_folder, write_bag
from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.ros.harness import allocate_domain_id, match_ground_truth, run_replay

pytest.importorskip("rclpy")

# the full method by day and XFeat at night through the node (measured, 2 runs each: sp_temp
# 5 poses, median 0.015 m, worst 0.034 m; xfeat at 320x240 night 3 poses, median 0.48-0.53 m,
# worst 2.4 m): counts about half the measured ones, medians 3x the measured
SP_TEMP_MIN_POSES, SP_TEMP_MAX_MEDIAN_M = 3, 0.05
XFEAT_MIN_POSES, XFEAT_MAX_MEDIAN_M = 2, 1.5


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
    return run, match_ground_truth(run.poses, run.ground_truth)


def test_day_replay_localizes_against_the_map(bags, synthetic_map):
    run, err = _replay(bags["day"], synthetic_map)
    c = run.counters()
    assert c["frames_received"] == 45                          # mono8 320x240: nothing lost
    assert err["unmatched"] == 0                                 # every pose carries an image stamp
    assert len(err["position_m"]) >= 6, (c, run.node_log[-2000:])
    assert np.median(err["position_m"]) < 0.05
    assert np.mean(err["position_m"] < 0.25) >= 0.9
    assert np.mean(err["rotation_deg"] < 1.0) >= 0.9
    assert c["frames_pruned"] >= 1                               # the fast head turn
    assert c["registrations"] + c["frames_dropped"] + c["frames_pruned"] == c["frames_front_end"]
    assert all(p.frame_id == "map" for p in run.poses)
    assert all(np.all(np.linalg.eigvalsh(p.covariance) > 0) for p in run.poses)


def test_night_replay_localizes_against_the_day_map(bags, synthetic_map):
    run, err = _replay(bags["night"], synthetic_map)
    assert err["unmatched"] == 0
    assert len(err["position_m"]) >= 6, run.counters()
    assert np.mean(err["position_m"] < 2.0) >= 0.9
    assert np.median(err["position_m"]) < 1.0


def test_full_method_replay_by_day(bags, synthetic_map):
    """sp_temp through the node: the KLT window is kept on the executor thread, tracked from
    the worker."""
    run, err = _replay(bags["day"], synthetic_map, method="sp_temp")
    assert err["unmatched"] == 0
    assert len(err["position_m"]) >= SP_TEMP_MIN_POSES, (run.counters(), run.node_log[-2000:])
    assert np.median(err["position_m"]) < SP_TEMP_MAX_MEDIAN_M


def test_xfeat_replay_at_night(bags, synthetic_xfeat_map):
    run, err = _replay(bags["night"], synthetic_xfeat_map, method="xfeat")
    assert err["unmatched"] == 0
    assert len(err["position_m"]) >= XFEAT_MIN_POSES, (run.counters(), run.node_log[-2000:])
    assert np.median(err["position_m"]) < XFEAT_MAX_MEDIAN_M


def test_continuous_replay_publishes_tracked_poses_between_registrations(bags, synthetic_map):
    """The default node (continuous localization) at a quarter of real time: poses for frames
    between registrations (tracked), each with its image's stamp, none far from the ground
    truth. Counts are loose (a loaded machine registers less often); accuracy is the check."""
    run = run_replay(bags["day"], {"map_path": str(synthetic_map), "method": "sift", "max_registration_rate": 0.0},
                     allocate_domain_id(), rate=0.25)
    assert run.node_rc == 0 and run.play_rc == 0, run.node_log
    err = match_ground_truth(run.poses, run.ground_truth)
    c = run.counters()
    assert err["unmatched"] == 0                       # every pose carries an image stamp
    assert len(err["position_m"]) >= 1, (c, run.node_log[-3000:])
    assert np.max(err["position_m"]) < 0.5             # never a jump (measured worst: see module doc)
    assert c["poses_tracked"] + c["poses_registered"] == len(run.poses)
    assert c["poses_tracked"] >= 1 and len(run.poses) > c["registrations_accepted"], c
    stamps = [p.stamp_ns for p in run.poses]
    assert stamps == sorted(stamps)                    # the pose stream never steps back in time

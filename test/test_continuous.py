"""Continuous localization on the synthetic walk against ground truth: tracking between
registrations, re-seeding from an old frame, gating of a forged registration, cold start,
loss and recovery, and ``egoreg register --track``.

The synthetic walks (``egoreg synth --small``: 45 frames at 30 Hz, 320x240, one fast head turn
each) have ground-truth poses per frame; registrations take effect a fixed 0.1 s (3 frames)
after their frame, so runs do not depend on this machine's speed. Thresholds are from what the
runs measure (docs/BENCHMARKS.md, "Continuous localization"), with margin.
"""
from __future__ import annotations

import numpy as np
import pytest

from egoreg_ros.config import LocalizerConfig
from egoreg_ros.continuous import ContinuousLocalizer, JobResult
from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.io.labels import read_labels_csv
from egoreg_ros.io.sources import image_folder_frames
from egoreg_ros.localizer import Localizer
from egoreg_ros.registration import intrinsics_lookup, register_frames_tracked

LATENCY_S = 0.1


@pytest.fixture(scope="module")
def walk(synthetic_scene):
    seq = synthetic_scene / "sequences" / "walk_a"
    return seq, read_cameras_csv(seq / "cameras.csv"), list(image_folder_frames(seq / "images"))


@pytest.fixture(scope="module")
def localizer(synthetic_map):
    return Localizer(LocalizerConfig(map_path=str(synthetic_map), method="sift"))


def _err(row_or_out, gt):
    cam = row_or_out.camera
    if hasattr(row_or_out, "qvec") and row_or_out.qvec is not None:
        cam = cam.with_pose(row_or_out.qvec, row_or_out.tvec)
    return float(np.linalg.norm(cam.center - gt[row_or_out.name].center))


@pytest.fixture(scope="module")
def day_run(localizer, walk):
    seq, gt, frames = walk
    outs = []
    rows = register_frames_tracked(localizer, frames, intrinsics_lookup(gt), latency_s=LATENCY_S,
                                   on_row=lambda r, o: outs.append(o))
    return rows, outs


def test_every_steady_frame_after_the_first_pose_has_a_pose(day_run, walk):
    seq, gt, _ = walk
    rows, outs = day_run
    labels = read_labels_csv(seq / "labels.csv")
    first = next(i for i, r in enumerate(rows) if r.registered)
    # a head turn loses tracking: the frames until the next registration can take effect
    # (LATENCY_S, plus the frame it is registered on and the one it is applied at) are excused
    grace = int(np.ceil(LATENCY_S * 30)) + 2
    last_unstable = -10**9
    steady = []
    for i, r in enumerate(rows):
        lab = labels[r.name]
        if lab.unstable:
            last_unstable = i
        elif i > first and i - last_unstable > grace and lab.landmark_fraction > 0.3:
            steady.append(r)
    with_pose = sum(r.registered for r in steady)
    assert with_pose >= 0.75 * len(steady), (with_pose, len(steady))
    sources = {r.source for r in rows}
    assert {"registered", "tracked"} <= sources and sources <= {"registered", "tracked", "gated", "lost", "pruned"}
    # tracked frames outnumber registered ones: poses between registrations
    assert sum(r.source == "tracked" for r in rows) > sum(r.source == "registered" for r in rows)


def test_tracked_poses_are_as_accurate_as_registered_ones(day_run, walk):
    _, gt, _ = walk
    rows, _ = day_run
    reg = [_err(r, gt) for r in rows if r.source == "registered"]
    trk = [_err(r, gt) for r in rows if r.source == "tracked"]
    assert reg and trk
    # the target: tracked median within 2x the registered median (+2 cm for this tiny scene's noise)
    assert np.median(trk) <= 2 * np.median(reg) + 0.02, (np.median(trk), np.median(reg))
    assert max(reg + trk) < 1.0          # no jump anywhere


def test_xfeat_at_night_publishes_no_pose_a_metre_off(synthetic_xfeat_map, walk):
    """The night walk with ``xfeat`` (the method the product uses at night) on a fixed schedule:
    a registration every 4 frames at most, each taking effect 0.2 s after its frame, as the node
    at a quarter of real time registers (test_bag_replay.py replays it over DDS, where which
    frames get registered depends on the load). At 320x240 some night registrations are false
    and confident; on the suite's map (one SfM thread: the same map every run) frame 34's is
    2.4 m off (position sigma ~0.1 m), and an earlier right one confirms it (a reach of
    3 m/s x 0.37 s + 1 m): the carry check (its inliers tracked to the current frame land 1.1 m
    from it) keeps it from being published, and nothing over 1 m is. Measured: 0 poses published
    on this map (5, worst 0.59 m, on another build of it where frame 34 registered 0.14 m off)."""
    seq, gt, _ = walk
    cfg = LocalizerConfig(map_path=str(synthetic_xfeat_map), method="xfeat", max_registration_rate=8.0)
    regs = []
    rows = register_frames_tracked(Localizer(cfg), list(image_folder_frames(seq / "images_night")),
                                   intrinsics_lookup(gt), latency_s=0.2, on_registration=regs.append)
    reg_err = [float(np.linalg.norm(jr.result.camera.with_pose(jr.result.qvec, jr.result.tvec).center
                                    - gt[jr.job.name].center))
               for jr in regs if jr.result is not None and jr.result.success]
    assert len(reg_err) >= 3 and max(reg_err) > 2.0, reg_err    # the hazard is in the stream
    err = np.array([_err(r, gt) for r in rows if r.registered])
    assert len(err) == 0 or err.max() < 1.0, err


def test_a_registration_of_an_old_frame_reseeds_the_current_frame(localizer, walk):
    """Register frame 2; apply the result only at frame 10: the pose of frame 11 comes from it
    (source registered), stamped frame 11, close to frame 11's ground truth."""
    _, gt, frames = walk
    cfg = LocalizerConfig(map_path=localizer.config.map_path, method="sift", cold_start_confirm=False)
    cl = ContinuousLocalizer(localizer, cfg)
    cam = gt[frames[0].name]
    job = None
    for i, fr in enumerate(frames[:11]):
        out = cl.on_frame(fr.image, fr.stamp, cam.with_pose(np.array([1.0, 0, 0, 0]), np.zeros(3)), name=fr.name)
        assert not out.has_pose            # nothing to track yet
        if i == 2:
            assert out.job is not None
            job = out.job
    jr = cl.apply(cl.register(job))
    assert jr.verdict == "cold_start", jr.reason
    out = cl.on_frame(frames[11].image, frames[11].stamp, cam, name=frames[11].name)
    assert out.source == "registered" and out.stamp == frames[11].stamp
    assert _err(out, gt) < 0.15
    reg_center = jr.result.camera.with_pose(jr.result.qvec, jr.result.tvec).center if jr.result.camera else None
    if reg_center is not None:   # the pose moved on from the registered frame's (the walk moves)
        assert np.linalg.norm(out.camera.with_pose(out.qvec, out.tvec).center - gt[frames[11].name].center) < \
            np.linalg.norm(reg_center - gt[frames[11].name].center) + 0.05


def _run_until_tracking(cl, frames, gt, n):
    outs = []
    pending = None
    for i, fr in enumerate(frames[:n]):
        if pending is not None and fr.stamp >= pending[0]:
            cl.apply(pending[1])
            pending = None
        out = cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name)
        outs.append(out)
        if out.job is not None and pending is None:
            pending = (fr.stamp + LATENCY_S, cl.register(out.job))
    return outs



def _to_next_kept_frame(cl, frames, gt, k, without_pose=False):
    """Push frames from ``k`` until the front end keeps one (it has a Job); returns (its
    FramePose, the index after it). ``without_pose``: every frame on the way has no pose."""
    while True:
        after = cl.on_frame(frames[k].image, frames[k].stamp, gt[frames[k].name], name=frames[k].name)
        if without_pose:
            assert not after.has_pose             # nothing to track from
        k += 1
        if after.job is not None:
            return after, k


def _confirmed_then_lost(localizer, frames, gt):
    """A cold start confirmed (frames 0 and 3 registered), then tracking lost on a blank frame 4
    before any pose was published; returns the localizer and the next kept frame (FramePose, index after)."""
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = [cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name) for fr in frames[:4]]
    assert cl.apply(cl.register(outs[0].job)).verdict == "provisional"
    assert cl.apply(cl.register(outs[3].job)).verdict == "confirmed"
    lost = cl.on_frame(np.zeros_like(frames[4].image), frames[4].stamp, gt[frames[4].name], name=frames[4].name)
    assert not lost.has_pose and not cl.tracker.tracking and cl.counts["tracked"] + cl.counts["registered"] == 0
    return (cl,) + _to_next_kept_frame(cl, frames, gt, 5, without_pose=True)

def test_a_forged_registration_of_another_place_is_gated_and_never_published(localizer, walk, synthetic_scene):
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = _run_until_tracking(cl, frames, gt, 14)
    assert outs[-1].source in ("tracked", "registered"), [o.source for o in outs]
    # a real registration of frame 13, moved to the pose of a photo of the map (another place)
    photos = read_cameras_csv(synthetic_scene / "cameras.csv")
    elsewhere = max(photos.values(), key=lambda c: np.linalg.norm(c.center - gt[frames[13].name].center))
    assert np.linalg.norm(elsewhere.center - gt[frames[13].name].center) > 3.0
    real = cl.register(outs[-1].job)
    assert real.result.success
    forged = real.result
    forged.qvec, forged.tvec = elsewhere.qvec.copy(), elsewhere.tvec.copy()
    jr = cl.apply(JobResult(outs[-1].job, "register", forged))
    assert jr.verdict == "gated", (jr.verdict, jr.reason)
    for fr in frames[14:17]:
        out = cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name)
        if out.has_pose:
            assert _err(out, gt) < 0.5     # still where the walker is, not at the forged place
    assert cl.counts["reg_gated"] >= 1


def test_cold_start_waits_for_a_confirming_registration(localizer, walk):
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = [cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name) for fr in frames[:4]]
    first = cl.apply(cl.register(outs[0].job))
    assert first.verdict == "provisional" and "confirms" in first.reason
    out = cl.on_frame(frames[4].image, frames[4].stamp, gt[frames[4].name], name=frames[4].name)
    assert not out.has_pose and out.source == "gated"   # tracked, but one registration alone is not published
    second = cl.apply(cl.register(outs[3].job))
    assert second.verdict == "confirmed", second.reason
    out = cl.on_frame(frames[5].image, frames[5].stamp, gt[frames[5].name], name=frames[5].name)
    assert out.source == "registered" and _err(out, gt) < 0.15



def _forged_elsewhere(cl, job, gt, photos, frame_name):
    """A real registration of ``job``'s frame moved to the pose of the map photo farthest from it."""
    elsewhere = max(photos.values(), key=lambda c: np.linalg.norm(c.center - gt[frame_name].center))
    assert np.linalg.norm(elsewhere.center - gt[frame_name].center) > 3.0
    jr = cl.register(job)
    assert jr.result.success
    jr.result.qvec, jr.result.tvec = elsewhere.qvec.copy(), elsewhere.tvec.copy()
    return jr


def test_a_wrong_registration_between_two_right_ones_does_not_stop_the_cold_start(localizer, walk, synthetic_scene):
    """Cold start: right A (provisional), a wrong one of another place (held back; A's tracking is
    replaced by it, and dies), right B: B disagrees with the wrong one it would have had to
    confirm, but agrees with A, which is still kept (candidate_max_age_s): confirmed, published
    at once (with a single candidate, B had been held back until a fourth registration)."""
    _, gt, frames = walk
    photos = read_cameras_csv(synthetic_scene / "cameras.csv")
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = [cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name) for fr in frames[:3]]
    a = cl.apply(cl.register(outs[0].job))
    assert a.verdict == "provisional"
    wrong = cl.apply(_forged_elsewhere(cl, outs[1].job, gt, photos, frames[1].name))
    assert wrong.verdict == "provisional", (wrong.verdict, wrong.reason)
    out = cl.on_frame(frames[3].image, frames[3].stamp, gt[frames[3].name], name=frames[3].name)
    assert not out.has_pose
    b = cl.apply(cl.register(outs[2].job))
    assert b.verdict == "confirmed", (b.verdict, b.reason)
    out = cl.on_frame(frames[4].image, frames[4].stamp, gt[frames[4].name], name=frames[4].name)
    assert out.source == "registered" and _err(out, gt) < 0.15


def test_a_confirmed_registration_whose_tracking_died_before_publishing_still_confirms_the_next(localizer, walk):
    """A cold start confirmed just before a head turn: tracking dies (a blank frame) before any pose
    was published. The next registration within reach is confirmed by the accepted one and
    published at once, instead of starting the cold start over."""
    _, gt, frames = walk
    cl, after, k = _confirmed_then_lost(localizer, frames, gt)
    jr = cl.apply(cl.register(after.job))
    assert jr.verdict == "confirmed" and "last accepted" in jr.reason, (jr.verdict, jr.reason)
    out = cl.on_frame(frames[k].image, frames[k].stamp, gt[frames[k].name], name=frames[k].name)
    assert out.source == "registered" and _err(out, gt) < 0.15


def test_a_registration_of_an_untracked_frame_is_not_vouched_for_while_tracking_is_healthy(localizer, walk):
    """While tracking publishes, a registration of a frame that has no tracked pose (here a real
    one forged 1.2 m aside, of a frame the localizer has no pose for) is within reach of the last
    accepted registration, but only a registration whose tracking died before publishing vouches
    like that: it is held back, and no published pose jumps to it (seen on a 4 s walk with
    CPU-time latency: a look-away registration 1.8 m off published before this rule)."""
    from egoreg_ros.continuous import ACCEPTED
    from egoreg_ros.geometry import quat_to_rotmat
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose and cl.tracker.tracking
    job = next(o.job for o in reversed(outs) if o.job is not None)
    jr = cl.register(job)
    assert jr.result.success
    R = quat_to_rotmat(jr.result.qvec)
    jr.result.tvec = jr.result.tvec - R @ np.array([1.2, 0.0, 0.0])       # camera centre 1.2 m along x
    with cl._lock:
        cl._poses.pop(job.seq, None)         # as if its frame had no tracked pose (tracking resumed after it)
    judged = cl.apply(jr)
    assert judged.verdict == "gated" and "nearest in time" in judged.reason, (judged.verdict, judged.reason)
    for fr in frames[12:16]:
        out = cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name)
        if out.has_pose:
            assert _err(out, gt) < 0.5, (out.source, _err(out, gt))
    # the same frame's registration as it came (not forged): judged against the tracked pose
    # nearest in time, it agrees and is accepted (it would otherwise restart a cold start over
    # healthy tracking: what a registration of a frame lost in a head turn met once tracking had
    # been relocalized after it)
    right = cl.apply(cl.register(job))
    assert right.verdict in ACCEPTED and "nearest in time" in right.reason, (right.verdict, right.reason)



def test_a_registration_too_uncertain_to_be_gated_is_rejected(localizer, walk):
    """After the cold start's confirmed registration lost its tracking, a registration whose
    position sigma exceeds gate_max_position_m (its covariance inflated here; a 34-inlier
    registration of a frame looking away had sigma 1.46 m and was 1.0 m off) would lie within
    its metres-wide reach of anything and could not be checked against tracking either: it is
    rejected, and nothing is published from it."""
    _, gt, frames = walk
    cl, after, k = _confirmed_then_lost(localizer, frames, gt)
    jr = cl.register(after.job)
    assert jr.result.success
    exact = cl.apply(JobResult(jr.job, jr.kind, jr.result))       # as it is: confirmed
    assert exact.verdict == "confirmed", (exact.verdict, exact.reason)
    cl, again, k2 = _confirmed_then_lost(localizer, frames, gt)   # the same state again
    assert (again.seq, k2) == (after.seq, k)
    jr.result.covariance = jr.result.covariance * 1e6          # position sigma of metres
    judged = cl.apply(jr)
    assert judged.verdict == "rejected" and "too uncertain" in judged.reason, (judged.verdict, judged.reason)
    out = cl.on_frame(frames[k].image, frames[k].stamp, gt[frames[k].name], name=frames[k].name)
    assert not out.has_pose


def test_tracking_lost_on_a_blank_frame_then_recovered_by_the_next_registration(localizer, walk):
    """Without relocalization (``track_relocalize`` off, the next test has it on): the first
    registration after the loss recovers, within reach of the last published pose."""
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift", track_relocalize=False))
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose
    blank = np.zeros_like(frames[12].image)
    lost = cl.on_frame(blank, frames[12].stamp, gt[frames[12].name], name=frames[12].name)
    assert not lost.has_pose and not cl.tracker.tracking
    after, k = _to_next_kept_frame(cl, frames, gt, 13, without_pose=True)
    assert frames[k].stamp - frames[12].stamp < 1.0
    jr = cl.apply(cl.register(after.job))
    assert jr.verdict == "recovered", (jr.verdict, jr.reason)
    out = cl.on_frame(frames[k].image, frames[k].stamp, gt[frames[k].name], name=frames[k].name)
    assert out.source == "registered" and _err(out, gt) < 0.15


def test_tracking_lost_on_a_blank_frame_is_relocalized_from_the_last_tracked_frames(localizer, walk):
    """``track_relocalize`` (default): the first kept frame after the loss gets its pose from the
    last tracked frames (ORB, homography, KLT, PnP), with no registration in between, close to
    its ground truth, and tracking goes on from it. Measured: relocalized at the first kept
    frame after the blank one, 0.002-0.01 m off."""
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose
    regs = cl.counts["reg_accepted"] + cl.counts["reg_confirmed"] + cl.counts["reg_cold_start"]
    lost = cl.on_frame(np.zeros_like(frames[12].image), frames[12].stamp, gt[frames[12].name], name=frames[12].name)
    assert not lost.has_pose and not cl.tracker.tracking
    after, k = _to_next_kept_frame(cl, frames, gt, 13)
    assert after.has_pose and after.source == "tracked" and "relocalized" in after.reason, (after.source, after.reason)
    assert _err(after, gt) < 0.1, _err(after, gt)
    assert cl.counts["relocalized"] == 1
    tracked = 0
    for fr in frames[k:k + 5]:
        out = cl.on_frame(fr.image, fr.stamp, gt[fr.name], name=fr.name)
        if not out.keep:
            break                     # the walk's head turn starts
        assert out.has_pose and out.source == "tracked" and _err(out, gt) < 0.1, (out.source, out.reason)
        tracked += 1
    assert tracked >= 1
    assert cl.counts["reg_accepted"] + cl.counts["reg_confirmed"] + cl.counts["reg_cold_start"] == regs


def test_a_relocalized_pose_out_of_reach_of_the_last_published_one_is_gated(localizer, walk):
    """A relocalization that goes wrong (here: the keyframes' 3D points shifted 3 m, so the
    recovered pose is 3 m off) is gated like a tracked pose: not published, tracking not seeded."""
    from egoreg_ros.frontend.tracker import Correspondences
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose
    cl.on_frame(np.zeros_like(frames[12].image), frames[12].stamp, gt[frames[12].name], name=frames[12].name)
    for kf in cl.relocalizer.candidates(frames[12].stamp):
        p = kf.points
        kf.points = Correspondences(p.seq, p.points2d, p.points3d + [3.0, 0.0, 0.0], p.point_ids)
    after, _ = _to_next_kept_frame(cl, frames, gt, 13, without_pose=True)
    assert "relocalized pose jumps" in after.reason and cl.counts["relocalize_gated"] >= 1, after.reason
    assert cl.counts["relocalized"] == 0 and not cl.tracker.tracking


def test_a_reseed_carries_at_most_twice_the_tracked_set(localizer, walk):
    """The carry costs per point and frame: a registration's 800-1000 inliers are thinned to
    2 x track_max_points (the best-fitting ones) before they are carried, the tracker keeps
    track_max_points of them."""
    _, gt, frames = walk
    cfg = LocalizerConfig(map_path=localizer.config.map_path, method="sift", track_max_points=20)
    cl = ContinuousLocalizer(localizer, cfg)
    sizes = []
    carry = cl.tracker.carry_forward

    def counting_carry(corr, until_seq=None):
        sizes.append(len(corr))
        return carry(corr, until_seq)
    cl.tracker.carry_forward = counting_carry
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose
    assert sizes and max(sizes) <= 40, sizes
    assert len(cl.tracker.points) <= 20


def test_a_registration_carried_to_a_pose_out_of_its_reach_is_gated(localizer, walk):
    """A carry that goes wrong (here: the carried 2D-3D set shifted by 3 m; a few wrong tracks
    through a head turn's blur can do the same): the first pose after the re-seed is checked
    against the registration itself, so it is gated, not published."""
    from egoreg_ros.frontend.tracker import Correspondences
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift", track_relocalize=False))
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose
    cl.on_frame(np.zeros_like(frames[12].image), frames[12].stamp, gt[frames[12].name], name=frames[12].name)
    assert not cl.tracker.tracking
    after, k = _to_next_kept_frame(cl, frames, gt, 13)
    carry = cl.tracker.carry_forward

    def wrong_carry(corr, until_seq=None):
        c = carry(corr, until_seq)
        return None if c is None else Correspondences(c.seq, c.points2d, c.points3d + [3.0, 0.0, 0.0], c.point_ids)
    cl.tracker.carry_forward = wrong_carry
    jr = cl.apply(cl.register(after.job))
    assert jr.verdict == "recovered", (jr.verdict, jr.reason)
    cl.tracker.carry_forward = carry
    out = cl.on_frame(frames[k].image, frames[k].stamp, gt[frames[k].name], name=frames[k].name)
    assert not out.has_pose and out.source == "gated", (out.source, out.reason)
    assert "registration carried" in out.reason and not cl.tracker.tracking


def test_a_registration_handed_over_while_the_camera_thread_is_in_push_is_still_checked(localizer, walk):
    """In the node, registrations are applied on the worker thread while the camera thread runs
    ``on_frame``: here the worker's hand-over lands inside the camera thread's ``PoseTracker.push``
    (emulated by applying it from there). The frame the seed joins at is still judged by that
    seed's own record (the carry check), not by a record read before push: a wrong carry is
    gated, not published as a tracked pose (a version that kept the record beside the tracker
    skipped the check in this interleaving)."""
    from egoreg_ros.frontend.tracker import Correspondences
    _, gt, frames = walk
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift", track_relocalize=False))
    outs = _run_until_tracking(cl, frames, gt, 12)
    assert outs[-1].has_pose
    cl.on_frame(np.zeros_like(frames[12].image), frames[12].stamp, gt[frames[12].name], name=frames[12].name)
    after, k = _to_next_kept_frame(cl, frames, gt, 13)
    jr = cl.register(after.job)
    carry, push = cl.tracker.carry_forward, cl.tracker.push

    def wrong_carry(corr, until_seq=None):
        c = carry(corr, until_seq)
        return None if c is None else Correspondences(c.seq, c.points2d, c.points3d + [3.0, 0.0, 0.0], c.point_ids)
    verdicts = []

    def push_with_the_worker_landing_first(seq, gray, camera):
        if not verdicts:
            cl.tracker.carry_forward = wrong_carry
            verdicts.append(cl.apply(jr).verdict)
            cl.tracker.carry_forward = carry
        return push(seq, gray, camera)
    cl.tracker.push = push_with_the_worker_landing_first
    out = cl.on_frame(frames[k].image, frames[k].stamp, gt[frames[k].name], name=frames[k].name)
    assert verdicts == ["recovered"], verdicts
    assert not out.has_pose and out.source == "gated", (out.source, out.reason, _err(out, gt))
    assert "registration carried" in out.reason and not cl.tracker.tracking


def test_register_track_cli_writes_a_row_per_frame_with_its_source(synthetic_map, walk, tmp_path):
    from egoreg_ros.cli import main
    from egoreg_ros.io.poses import read_poses_csv
    seq, gt, frames = walk
    out = tmp_path / "poses.csv"
    assert main(["-q", "register", "--map", str(synthetic_map), "--images", str(seq / "images"), "--sequence",
                 "--track", "--track-latency", str(LATENCY_S), "--cameras", str(seq / "cameras.csv"),
                 "--out", str(out)]) == 0
    rows = read_poses_csv(out)
    assert list(rows) == [f.name for f in frames]
    assert {r.source for r in rows.values()} >= {"registered", "tracked"}
    for r in rows.values():
        assert r.registered == (r.source in ("registered", "tracked"))
        if r.registered:
            assert r.covariance is not None and np.linalg.norm(r.camera.center - gt[r.name].center) < 1.0
    assert main(["-q", "register", "--map", str(synthetic_map), "--images", str(seq / "images"),
                 "--track-latency", "0.1", "--out", str(tmp_path / "x.csv")]) == 2


def test_guided_replenishment_registers_near_the_prior_and_is_applied_only_when_it_agrees(localizer, walk):
    """localize_guided with the ground-truth pose as the prior registers the frame (the map
    points of the database images, matched around their projections). Its result inherits the
    prior (with a prior 10 m off it can lock onto the facade's repeated texture there), which is
    why the continuous localizer applies a replenishment only when it agrees with tracking: one
    10 m off is rejected, never published."""
    _, gt, frames = walk
    fr = frames[8]
    cam = gt[fr.name]
    res = localizer.localize_guided(fr.image, cam, cam.qvec, cam.tvec, localizer.map.db_names, radius_px=12.0)
    assert res.success, res.reason
    assert np.linalg.norm(cam.with_pose(res.qvec, res.tvec).center - cam.center) < 0.1
    assert len(res.inlier_point_ids) == res.num_inliers >= 12
    cl = ContinuousLocalizer(localizer, LocalizerConfig(map_path=localizer.config.map_path, method="sift"))
    outs = _run_until_tracking(cl, frames, gt, 14)
    k = max(i for i, o in enumerate(outs) if o.has_pose)
    far = cam.with_pose(gt[frames[k].name].qvec, gt[frames[k].name].tvec + np.array([10.0, 0.0, 0.0]))
    wrong = localizer.localize_guided(frames[k].image, cam, far.qvec, far.tvec, localizer.map.db_names)
    if wrong.success:
        job = outs[k].job or cl.on_frame(frames[k].image, frames[k].stamp, cam, name=frames[k].name).job
        if job is not None:
            job.seq = outs[k].seq
            jr = cl.apply(JobResult(job, "replenish", wrong))
            err = np.linalg.norm(cam.with_pose(wrong.qvec, wrong.tvec).center - gt[frames[k].name].center)
            assert jr.verdict == "rejected" or err < 0.5, (jr.verdict, err)


def test_coverage_outside_turns_counts_turn_frames_only_when_they_have_a_pose():
    """Hand-counted: 10 frames, first pose at frame 1; frames 4-6 are a head turn (not
    registrable), frame 5 still got a pose, frames 7-8 wait for the next registration."""
    from egoreg_ros.eval.continuous import continuous_stats
    from egoreg_ros.geometry import CameraPose
    from egoreg_ros.io.poses import PoseRow
    gt = {}
    rows = []
    posed = {1, 2, 3, 5, 9}
    for i in range(10):
        name = f"{i:03d}.png"
        c = CameraPose(name, 640, 480, 500.0, 500.0, 320.0, 240.0, np.array([1.0, 0, 0, 0]), np.array([0.0, 0, -i]))
        gt[name] = c
        rows.append(PoseRow(name, c, i in posed, source="tracked" if i in posed else "lost"))
    registrable = {f"{i:03d}.png" for i in range(10) if i not in (4, 5, 6)}
    s = continuous_stats(rows, gt, registrable=registrable)
    assert s["coverage_after_first"] == pytest.approx(4 / 8)          # frames 2..9: 2, 3, 5, 9 posed
    assert s["coverage_registrable"] == pytest.approx(4 / 6)          # 2, 3, 5 (posed in the turn), 7, 8, 9
    assert np.isnan(continuous_stats(rows, gt)["coverage_registrable"])
    assert s["over_1m"] == 0 and s["tracked_median_m"] == 0.0


def test_bench_track_plays_the_walk_through_the_node_threads(localizer, walk):
    """`egoreg bench track`'s player: the camera thread as the node runs it, registrations in the
    worker thread. Timings are reported, not asserted, and whether a registration lands within
    the walk depends on the machine's load: only what does not depend on it is checked (every
    frame handled, the registration in flight finished at the end, no pose without one)."""
    from egoreg_ros.benchmarks.track import play
    _, gt, frames = walk
    cfg = LocalizerConfig(map_path=localizer.config.map_path, method="sift", track=True)
    out = play(localizer, cfg, [(f.name, f.image) for f in frames], gt, fps=10.0)
    assert out["frames"] == len(frames) and out["callback_ms"]["max"] is not None
    assert out["registrations"] >= 1
    assert 0 <= out["poses"] < len(frames)
    assert (out["tracking_ms"]["median"] is not None) == (out["poses"] > 0)
    alone = play(localizer, cfg, [(f.name, f.image) for f in frames], gt, fps=30.0, register=False)
    assert alone["poses"] == 0 and alone["registrations"] == 0 and alone["tracking_ms"]["median"] is None

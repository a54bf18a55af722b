"""The K+1-frame KLT window (egoreg_ros.frontend.window)."""
from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from egoreg_ros.synth.street import procedural_texture
from egoreg_ros.frontend.window import SlidingWindow, Tracks


def texture(seed=0, h=300, w=400):
    return cv2.GaussianBlur(procedural_texture(h, w, np.random.default_rng(seed)), (0, 0), 1.0)


def shifted(img, dx, dy):
    """The image content moved by (dx, dy) pixels (sub-pixel, bilinear)."""
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def corners(img, n=300, margin=40):
    pts = cv2.goodFeaturesToTrack(img, n, 0.01, 7).reshape(-1, 2)
    h, w = img.shape
    keep = (pts[:, 0] > margin) & (pts[:, 0] < w - margin) & (pts[:, 1] > margin) & (pts[:, 1] < h - margin)
    return pts[keep]


def test_tracks_recover_a_translation():
    base = texture()
    step = np.array([2.6, -1.7])
    win = SlidingWindow(length=3)
    for i in range(4):  # oldest first: frame i shows the content moved by i * step
        assert win.push(shifted(base, *(i * step))) == (i > 0)
    assert len(win) == 4
    kp = corners(shifted(base, *(3 * step)))
    tracks = win.track(kp)
    assert isinstance(tracks, Tracks) and tracks.length == 3
    assert tracks.positions.shape == (4, len(kp), 2)
    np.testing.assert_array_equal(tracks.positions[0], kp)
    assert tracks.valid.mean() > 0.95
    for p in range(1, 4):  # frame T-p shows the content p steps earlier
        err = np.linalg.norm(tracks.positions[p, tracks.valid] - (kp[tracks.valid] - p * step), axis=1)
        assert np.median(err) < 0.05 and np.percentile(err, 95) < 0.2, (p, np.median(err))


def test_forward_backward_check_rejects_occluded_points():
    base = texture(1)
    occluder = texture(2)
    cur = base.copy()
    cur[100:200, 150:280] = occluder[100:200, 150:280]   # something covers this region in frame T
    win = SlidingWindow(length=1, fb_max_error_px=1.0)
    win.push(base)
    win.push(cur)
    gy, gx = np.mgrid[20:281:8, 20:381:8]
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)
    inside = (grid[:, 0] > 160) & (grid[:, 0] < 270) & (grid[:, 1] > 110) & (grid[:, 1] < 190)
    outside = ((grid[:, 0] < 130) | (grid[:, 0] > 300) | (grid[:, 1] < 80) | (grid[:, 1] > 220))
    tracks = win.track(grid)
    assert tracks.valid[outside].mean() > 0.9
    assert tracks.valid[inside].mean() < 0.15, tracks.valid[inside].mean()
    assert np.all(np.isnan(tracks.positions[1, ~tracks.valid]))


def test_valid_only_when_tracked_through_all_frames():
    base = texture(3)
    oldest = base.copy()
    oldest[120:220, 120:260] = texture(10)[120:220, 120:260]   # covered in frame T-3 only
    win = SlidingWindow(length=3)
    for i, img in enumerate([oldest, base, base, base]):
        win.push(shifted(img, 0.7 * i, 0.0))
    kp = np.array([[190.0 + 2.1, 170.0], [60.0 + 2.1, 60.0], [330.0 + 2.1, 250.0]], np.float32)
    tracks = win.track(kp)
    assert tracks.valid.tolist() == [False, True, True]
    # the occluded point is tracked through T-1 and T-2, lost in the last step only
    assert np.isfinite(tracks.positions[1:3, 0]).all() and np.isnan(tracks.positions[3, 0]).all()
    np.testing.assert_allclose(tracks.positions[2, 0], [190.0 + 0.7, 170.0], atol=0.1)
    assert np.isfinite(tracks.positions[:, 1:]).all()


def test_window_is_a_ring_of_k_plus_one_frames():
    base = texture(4)
    win = SlidingWindow(length=2)
    for i in range(6):
        win.push(shifted(base, 1.0 * i, 0.0), stamp=float(i))
    snap = win.snapshot()
    assert len(snap) == 3 and [f.stamp for f in snap.frames] == [5.0, 4.0, 3.0]
    assert [f.sequence for f in snap.frames] == [5, 4, 3]


def test_fewer_frames_than_the_window():
    base = texture(5)
    win = SlidingWindow(length=5)
    win.push(base)
    one = win.track(corners(base))
    assert one.length == 0 and one.valid.all()       # only the current frame: nothing to track
    win.push(shifted(base, 1.5, 0.5))
    two = win.track(corners(shifted(base, 1.5, 0.5)))
    assert two.length == 1 and two.valid.mean() > 0.95


def test_reset_and_tracking_lost():
    win = SlidingWindow(length=3)
    with pytest.raises(RuntimeError, match="empty"):
        win.track(np.zeros((1, 2)))
    base = texture(6)
    assert win.push(base) is False                    # first frame starts the window
    assert win.push(shifted(base, 2, 1)) is True
    assert win.last_link_fraction > 0.9
    # an unrelated view (a cut, a jump after pruned frames) cannot be linked: automatic restart
    assert win.push(texture(7)) is False
    assert len(win) == 1 and win.last_link_fraction < 0.3
    # a frame of another size restarts too
    assert win.push(texture(7, h=200, w=260)) is False and len(win) == 1
    win.reset()
    assert len(win) == 0
    assert win.push(base) is False


def test_snapshot_is_immutable_while_pushing():
    base = texture(8)
    win = SlidingWindow(length=2)
    for i in range(3):
        win.push(shifted(base, 2.0 * i, 0.0))
    snap = win.snapshot()
    kp = corners(shifted(base, 4.0, 0.0))
    expected = snap.track(kp)
    with pytest.raises(ValueError):
        snap.frames[0].gray[0, 0] = 1                 # frames are read-only
    results, errors = [], []

    def worker():
        try:
            for _ in range(3):
                results.append(snap.track(kp))
        except Exception as exc:  # surfaced below
            errors.append(exc)

    t = threading.Thread(target=worker)
    t.start()
    for i in range(3, 12):                            # the camera thread keeps pushing
        win.push(shifted(base, 2.0 * i, 0.0))
    t.join()
    assert not errors and len(results) == 3
    for r in results:
        np.testing.assert_array_equal(r.valid, expected.valid)
        np.testing.assert_allclose(r.positions, expected.positions, equal_nan=True)
    assert snap.newest.sequence == 2 and win.snapshot().newest.sequence == 11


def test_push_copies_the_caller_buffer():
    buf = texture(9)
    win = SlidingWindow(length=1)
    win.push(buf)
    before = win.snapshot().frames[0].gray.copy()
    buf[:] = 0                                        # a camera driver reusing its buffer
    np.testing.assert_array_equal(win.snapshot().frames[0].gray, before)


def test_contrast_normalisation_keeps_tracks_through_brightness_changes():
    """Night frames change brightness from frame to frame: with local-contrast normalisation
    the tracks survive (and still recover the translation); plain LK loses most of them."""
    base = texture(seed=3)
    frames = [np.clip(shifted(base, 2.0 * k, 1.0 * k).astype(np.float32) * g + o, 0, 255).astype(np.uint8)
              for k, (g, o) in enumerate([(1.0, 0), (0.55, 30), (1.4, -40), (0.7, 10)])]
    kp = corners(frames[-1])
    results = {}
    for norm in (True, False):
        win = SlidingWindow(length=3, normalize_contrast=norm, min_link_fraction=0.0)
        for f in frames:
            win.push(f)
        results[norm] = win.track(kp)
    good = results[True]
    assert good.valid.mean() > 0.8
    expected = kp[good.valid] - np.array([2.0, 1.0]) * 3  # 3 frames back, 2 px/1 px per frame
    assert np.median(np.linalg.norm(good.positions[3, good.valid] - expected, axis=1)) < 0.2
    assert results[False].valid.mean() < 0.5 * good.valid.mean()


def test_link_check_sees_the_normalised_frames():
    """The same brightness-changing sequence with the default link check: the normalising
    window keeps it as one window (every push links); without normalisation the link check
    loses it, as it did on night video (docs: kitti night restarted at every frame)."""
    base = texture(seed=3)
    frames = [np.clip(shifted(base, 2.0 * k, 1.0 * k).astype(np.float32) * g + o, 0, 255).astype(np.uint8)
              for k, (g, o) in enumerate([(1.0, 0), (0.55, 30), (1.4, -40), (0.7, 10)])]
    linked = {}
    for norm in (True, False):
        win = SlidingWindow(length=3, normalize_contrast=norm)       # default min_link_fraction
        linked[norm] = [win.push(f) for f in frames][1:]
        if norm:
            assert len(win) == 4
    assert all(linked[True])
    assert not all(linked[False])


def _partly_occluded(img, keep_cols: int, seed=7):
    """The view with all but its ``keep_cols`` leftmost columns covered by another scene."""
    out = texture(seed, *img.shape).copy()
    out[:, :keep_cols] = img[:, :keep_cols]
    return out


def test_a_weak_link_shortens_the_window_instead_of_restarting_it():
    """Issues 9 and 13: a frame whose link to the previous one is weak (few corners track, as
    on dark night frames) keeps the previous frame (window of 2) rather than restarting;
    an unrelated view still restarts. Without shortening (restart_link_fraction None) the
    weak link restarts, the behaviour before."""
    base = texture(0)
    seq = [shifted(base, 2 * i, 0) for i in range(4)]
    weak = _partly_occluded(shifted(base, 8, 0), keep_cols=90)      # ~1/5 of the view still there
    for restart, expect in ((0.15, "shortened"), (None, "restarted")):
        win = SlidingWindow(length=3, min_link_fraction=0.3, restart_link_fraction=restart)
        assert [win.push(f) for f in seq] == [False, True, True, True] and len(win) == 4
        linked = win.push(weak)
        assert 0.15 < win.last_link_fraction < 0.3, win.last_link_fraction
        assert win.last_event == expect and linked == (expect == "shortened")
        assert len(win) == (2 if expect == "shortened" else 1)
    # the shortened window tracks the visible part into the previous frame
    win = SlidingWindow(length=3, min_link_fraction=0.3, restart_link_fraction=0.15)
    for f in seq + [weak]:
        win.push(f)
    pts = corners(weak)
    pts = pts[pts[:, 0] < 60]
    tr = win.track(pts)
    assert tr.length == 1 and tr.valid.mean() > 0.8
    assert np.allclose(tr.positions[1, tr.valid], pts[tr.valid] - [2, 0], atol=0.5)
    # an unrelated view links nothing: restart, with or without shortening
    win.push(texture(11))
    assert win.last_event == "restarted" and len(win) == 1
    with pytest.raises(ValueError):
        SlidingWindow(min_link_fraction=0.3, restart_link_fraction=0.5)

"""The front end over a frame stream (egoreg_ros.frontend): pruning + window together."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from egoreg_ros.config import LocalizerConfig
from egoreg_ros.frontend.front_end import FrontEnd

from _synthetic import still_vs_fast_model, yaw_frames

STILL, TURN = 0.0, 250.0


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "pruning.npz"
    still_vs_fast_model().save(path)
    return str(path)


@pytest.fixture(scope="module")
def away_and_back():
    """4 still frames, a fast turn away (5 frames) and back (5 frames), 4 still frames: the
    views before and after the turn are the same."""
    rates = [STILL] * 4 + [TURN] * 5 + [-TURN] * 5 + [STILL] * 4
    return [f for f, _, _ in yaw_frames(40, rates)], rates


def test_pruning_disabled_keeps_every_frame(away_and_back):
    frames, _ = away_and_back
    still = frames[:4] + frames[14:16]                 # the same view before and after the turn
    fe = FrontEnd(LocalizerConfig(pruning_enabled=False, window_length=3))
    states = [fe.push(f, stamp=0.1 * i) for i, f in enumerate(still)]
    assert all(s.keep and s.decision.reason == "pruning disabled" for s in states)
    assert [s.window_size for s in states] == [1, 2, 3, 4, 4, 4]
    assert [s.reset for s in states] == [True] + [False] * 5
    assert [s.index for s in states] == list(range(6)) and states[3].stamp == pytest.approx(0.3)
    assert (fe.frames, fe.pruned, fe.kept, fe.resets) == (6, 0, 6, 1)
    assert fe.snapshot().newest.stamp == pytest.approx(0.5)


def test_fast_turn_is_pruned_and_window_bridges_the_gap(model_path, away_and_back):
    frames, rates = away_and_back
    fe = FrontEnd(LocalizerConfig(pruning_model=model_path, window_length=3, window_max_gap=100))
    states = [fe.push(f) for f in frames]
    keep = [s.keep for s in states]
    assert keep[:4] == [True] * 4                  # still
    assert not any(keep[5:13])                     # inside the turn
    assert all(keep[15:])                          # still again
    assert fe.pruned == keep.count(False) and fe.frames == len(frames)
    assert all(s.snapshot is None and s.window_size == 0 for s in states if not s.keep)
    # back at the same view: the first kept frame links to the window from before the turn
    first_after = next(s for s in states[13:] if s.keep)
    assert not first_after.reset
    assert first_after.snapshot.frames[1].sequence == 3   # ... whose newest was frame 3
    assert fe.resets == 1


def test_long_gap_restarts_the_window(model_path, away_and_back):
    frames, _ = away_and_back
    fe = FrontEnd(LocalizerConfig(pruning_model=model_path, window_length=3, window_max_gap=2))
    states = [fe.push(f) for f in frames]
    first_after = next(s for s in states[13:] if s.keep)
    assert first_after.reset and first_after.window_size == 1
    assert fe.resets == 2


def test_tracking_lost_restarts_the_window(model_path):
    # two unrelated still views back to back (a cut): the second cannot be linked to the first,
    # so the window restarts there and holds only frames of the new view
    a = [f for f, _, _ in yaw_frames(50, [STILL] * 3)]
    b = [f for f, _, _ in yaw_frames(51, [STILL] * 3)]
    fe = FrontEnd(LocalizerConfig(pruning_enabled=False, window_length=5))
    states = [fe.push(f) for f in a + b]
    assert [s.reset for s in states] == [True, False, False, True, False, False]
    assert [s.window_size for s in states] == [1, 2, 3, 1, 2, 3]
    # tracks of the new view's corners stay inside the new view's frames
    pts = cv2.goodFeaturesToTrack(b[-1], 200, 0.01, 5).reshape(-1, 2)
    tracks = states[-1].snapshot.track(pts)
    assert tracks.length == 2 and tracks.valid.mean() > 0.9


def test_reset_forgets_the_stream(model_path, away_and_back):
    frames, _ = away_and_back
    fe = FrontEnd(LocalizerConfig(pruning_model=model_path, window_length=3))
    fe.push(frames[0])
    fe.push(frames[1])
    fe.reset()
    s = fe.push(frames[2])
    assert s.reset and s.window_size == 1 and s.decision.reason == "first frame"


def test_bgr_input_and_bad_input():
    fe = FrontEnd(LocalizerConfig(pruning_enabled=False))
    frame = yaw_frames(60, [STILL])[0][0]
    assert fe.push(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)).keep
    from egoreg_ros.io.files import InputError
    with pytest.raises(InputError):
        fe.push(np.zeros((10, 10), np.float32))

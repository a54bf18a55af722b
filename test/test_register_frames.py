"""register_frames on a sequence where only some frames are scored (the benchmark protocol:
every second video frame is a query): the others still feed the KLT window."""
import cv2
import numpy as np

from egoreg_ros.geometry import CameraPose
from egoreg_ros.config import LocalizerConfig
from egoreg_ros.localizer import PoseResult
from egoreg_ros.synth.street import procedural_texture
from egoreg_ros.registration import register_frames
from egoreg_ros.io.sources import Frame


class WindowRecordingLocalizer:
    """Stands in for Localizer: records the window length it is given, never registers."""
    needs_tracks = True

    def __init__(self):
        self.config = LocalizerConfig(pruning_enabled=False, window_length=5).validate()
        self.calls = []

    def localize(self, image, camera, window=None, name="", intrinsics_known=True):
        self.calls.append((name, len(window.frames)))
        return PoseResult(False, "test double")


def _frames(n=10):
    base = cv2.GaussianBlur(procedural_texture(240, 320, np.random.default_rng(1)), (0, 0), 1.0)
    for k in range(n):
        M = np.float32([[1, 0, 1.5 * k], [0, 1, 0.5 * k]])
        img = cv2.warpAffine(base, M, (320, 240), borderMode=cv2.BORDER_REFLECT)
        yield Frame(f"{k:06d}.png", k / 30.0, img)


def test_unscored_frames_feed_the_window_but_get_no_row():
    cam = CameraPose("c", 320, 240, 300.0, 300.0, 159.5, 119.5)
    scored = {f"{k:06d}.png" for k in range(1, 10, 2)}
    loc = WindowRecordingLocalizer()
    rows = register_frames(loc, _frames(), lambda name: cam, sequence=True, register_only=scored)
    assert [r.name for r in rows] == sorted(scored)
    # frame k sees k previous frames, up to K = 5: all frames were pushed, not only the scored
    assert loc.calls == [(f"{k:06d}.png", min(k, 5) + 1) for k in range(1, 10, 2)]

    only_scored = WindowRecordingLocalizer()
    register_frames(only_scored, (f for f in _frames() if f.name in scored), lambda name: cam, sequence=True)
    assert [n for n, _ in only_scored.calls] == sorted(scored)
    assert [w for _, w in only_scored.calls] == [1, 2, 3, 4, 5]

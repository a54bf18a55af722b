"""TEST DOUBLE, not the product: the egoreg_localizer node run with a fake localizer and front end.

Used by the node's DDS tests to exercise the ROS plumbing (decoding, intrinsics, threading,
drops, publishing, diagnostics, shutdown) without a map. Frames written by
``ros_harness.tagged_frames`` carry their index in their top-left pixels; the fake localizer
reads it back and answers that frame's pose from a cameras.csv, so a test can compare the
published pose with the bag's /ground_truth.

Environment (all optional):
  FAKE_POSES_CSV   cameras.csv whose rows, in order, are the poses of frames 0, 1, 2, ...
  FAKE_DELAY_S     seconds each registration takes (a slow localizer)
  FAKE_EXPECT_FX   fail registrations whose intrinsics do not have this fx
  FAKE_PRUNE_EVERY the fake front end prunes every N-th frame
  FAKE_FRONTEND_FAIL_AT  the fake front end raises on the frame with this index
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from egoreg_ros.ros import node  # noqa: E402
from egoreg_ros.io.cameras import read_cameras_csv  # noqa: E402

TAG = 8  # side of the two index blocks


def read_tag(gray: np.ndarray) -> int:
    lo = int(round(float(gray[:TAG, :TAG].mean())))
    hi = int(round(float(gray[:TAG, TAG:2 * TAG].mean())))
    return hi * 256 + lo


@dataclass
class FakeResult:
    success: bool
    reason: str
    qvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    covariance: np.ndarray | None = None
    num_inliers: int = 0
    num_matches: int = 0
    timings: dict = field(default_factory=dict)


class FakeLocalizer:
    def __init__(self, config):
        path = os.environ.get("FAKE_POSES_CSV")
        self.poses = list(read_cameras_csv(path).values()) if path else []
        self.delay = float(os.environ.get("FAKE_DELAY_S", "0"))
        self.expect_fx = float(os.environ["FAKE_EXPECT_FX"]) if "FAKE_EXPECT_FX" in os.environ else None
        # pycolmap-convention covariance (rotation half-angle, translation), unit pixel noise
        self.covariance = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4])

    def localize(self, image, camera, window=None, name=""):
        if self.delay:
            time.sleep(self.delay)
        if self.expect_fx is not None and abs(camera.fx - self.expect_fx) > 1e-9:
            return FakeResult(False, f"wrong intrinsics fx={camera.fx}")
        i = read_tag(image)
        if i >= len(self.poses):
            return FakeResult(False, f"no pose for frame {i}")
        p = self.poses[i]
        return FakeResult(True, "", np.asarray(p.qvec), np.asarray(p.tvec), self.covariance, 100 + i, 200 + i)


@dataclass
class FakeState:
    keep: bool
    reason: str = ""


class FakeFrontEnd:
    def __init__(self, config):
        self.every = int(os.environ.get("FAKE_PRUNE_EVERY", "0"))
        self.fail_at = int(os.environ.get("FAKE_FRONTEND_FAIL_AT", "-1"))
        self.frames = 0
        self.pruned = 0
        self._stamps: list[float] = []
        self.k = config.window_length

    def push(self, gray, stamp):
        if read_tag(gray) == self.fail_at:
            raise RuntimeError("fake front-end failure")
        self.frames += 1
        self._stamps = (self._stamps + [stamp])[-(self.k + 1):]
        if self.every and self.frames % self.every == 0:
            self.pruned += 1
            return FakeState(False, "fake pruning")
        return FakeState(True)

    def snapshot(self):
        return tuple(self._stamps)


if __name__ == "__main__":
    sys.exit(node.main(sys.argv, localizer_factory=FakeLocalizer, frontend_factory=FakeFrontEnd))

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
  FAKE_RECORD      append what the doubles saw to this file, one event a line (read_record):
                   ``push STAMP_NS TAG T`` per frame handed to the front end (``push_fail`` when it
                   raised), ``localize NAME TAG T_START T_END`` per registration; T monotonic.
                   The DDS tests assert on the frames the node actually received, not on every
                   best-effort message arriving.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from egoreg_ros.ros import node  # noqa: E402
from egoreg_ros.io.cameras import read_cameras_csv  # noqa: E402

TAG = 8  # side of the two index blocks
_RECORD_LOCK = threading.Lock()


def _record(*fields) -> None:
    path = os.environ.get("FAKE_RECORD")
    if not path:
        return
    with _RECORD_LOCK, open(path, "a") as f:
        f.write(" ".join(str(v) for v in fields) + "\n")


@dataclass
class Record:
    pushed: list            # (stamp_ns, tag, t) of every frame the front end took
    push_failed: list       # (stamp_ns, tag, t) of frames on which it raised
    localized: list         # (name, tag, t_start, t_end)


def read_record(path) -> Record:
    rec = Record([], [], [])
    if not Path(path).is_file():
        return rec
    for line in Path(path).read_text().splitlines():
        kind, *v = line.split()
        if kind == "push":
            rec.pushed.append((int(v[0]), int(v[1]), float(v[2])))
        elif kind == "push_fail":
            rec.push_failed.append((int(v[0]), int(v[1]), float(v[2])))
        elif kind == "localize":
            rec.localized.append((v[0], int(v[1]), float(v[2]), float(v[3])))
    return rec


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
        t0 = time.monotonic()
        try:
            return self._localize(image, camera)
        finally:
            _record("localize", name or "-", read_tag(image), t0, time.monotonic())

    def _localize(self, image, camera):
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
        stamp_ns = int(round(stamp * 1e9))
        if read_tag(gray) == self.fail_at:
            _record("push_fail", stamp_ns, read_tag(gray), time.monotonic())
            raise RuntimeError("fake front-end failure")
        _record("push", stamp_ns, read_tag(gray), time.monotonic())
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

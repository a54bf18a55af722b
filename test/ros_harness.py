"""Test-side helpers for the DDS tests: the package's replay harness (egoreg_ros.ros.harness) plus the
test doubles' node script and frames that carry their index (for fake_localizer_node.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from egoreg_ros.ros.harness import (  # noqa: F401  (re-exported for the tests)
    NODE_NAME, PoseCollector, ReplayRun, RosProcess, allocate_domain_id, match_ground_truth, ros_env, run_replay,
    start_bag_play, start_node)

REPO = Path(__file__).resolve().parents[1]
FAKE_NODE = str(Path(__file__).resolve().parent / "fake_localizer_node.py")


def run_fake_replay(bag, params: dict, domain_id: int, **kwargs) -> ReplayRun:
    """run_replay with the node's localizer and front end replaced by the test doubles. The
    doubles answer registrations only (no correspondences to track), so the node runs as a
    registration service (``track: false``) unless a test says otherwise."""
    return run_replay(bag, {"track": False, **params}, domain_id, node_script=FAKE_NODE, **kwargs)


def tagged_frames(n: int, width: int = 96, height: int = 72, seed: int = 0):
    """n random grey frames whose top-left blocks encode their index (see fake_localizer_node.read_tag)."""
    from fake_localizer_node import TAG
    rng = np.random.default_rng(seed)
    for i in range(n):
        img = rng.integers(0, 256, (height, width), dtype=np.uint8)
        img[:TAG, :TAG] = i % 256
        img[:TAG, TAG:2 * TAG] = i // 256
        yield f"frame_{i:04d}.png", img

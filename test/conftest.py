"""Shared fixtures. Tests that need the real data in ../shared/data skip when it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """The real benchmark data: $EGOREG_DATA, else ../shared/data beside the checkout."""
    return Path(os.environ.get("EGOREG_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real data not found at {d} (set EGOREG_DATA); skipping data-dependent test")
    return d


@pytest.fixture(scope="session")
def synthetic_scene(tmp_path_factory) -> Path:
    """The synthetic landmark data set (``egoreg synth --small --seed 0``), generated once per
    test session: photos in images/ and images_night/ with cameras.csv, and two sequences
    walk_a, walk_b (45 frames at 320x240, one fast head turn each) under sequences/."""
    from egoreg_ros.synth import generate
    return generate(tmp_path_factory.mktemp("synth") / "scene", seed=0, preset="small")

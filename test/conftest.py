"""Shared fixtures. Tests that need the real data in ../shared/data skip when it is absent, or
fail when ``EGOREG_REQUIRE_DATA=1`` (``.ci/run`` sets it: CI has the data, so a skip there would
hide a broken test): every data-needing test goes through :func:`require_data`."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """The real benchmark data: $EGOREG_DATA, else ../shared/data beside the checkout."""
    return Path(os.environ.get("EGOREG_DATA", REPO.parent / "shared" / "data"))


def data_required() -> bool:
    return os.environ.get("EGOREG_REQUIRE_DATA", "").strip() not in ("", "0")


def require_data(path) -> Path:
    """``path`` (a file or folder of the real data) if it exists; else skip the test, or fail it
    when EGOREG_REQUIRE_DATA=1."""
    path = Path(path)
    if not path.exists():
        msg = f"real data not found at {path} (set EGOREG_DATA)"
        if data_required():
            pytest.fail(f"{msg}, and EGOREG_REQUIRE_DATA=1", pytrace=False)
        pytest.skip(f"{msg}; skipping data-dependent test")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return require_data(shared_data_dir())


# Markers (registered in setup.cfg): ``ros`` (real DDS), ``slow`` (more than a few seconds),
# ``learned`` (torch + XFeat). Modules mark themselves (``pytestmark``); tests that use the
# session's synthetic data set or maps are marked here, since building those takes minutes.
# ``pytest -m "not slow"`` is the fast core (README).
_SLOW_FIXTURES = {"synthetic_scene", "synthetic_map", "synthetic_xfeat_map"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        if names & _SLOW_FIXTURES:
            item.add_marker(pytest.mark.slow)
        if "synthetic_xfeat_map" in names:
            item.add_marker(pytest.mark.learned)


@pytest.fixture(scope="session")
def synthetic_scene(tmp_path_factory) -> Path:
    """The synthetic landmark data set (``egoreg synth --small --seed 0``), generated once per
    test session: photos in images/ and images_night/ with cameras.csv, and two sequences
    walk_a, walk_b (45 frames at 320x240, one fast head turn each) under sequences/."""
    from egoreg_ros.synth import generate
    # one process: by the time a test asks for it, this process may host DDS participants and
    # torch's OpenMP threads, native threads that a forked rendering worker does not survive
    return generate(tmp_path_factory.mktemp("synth") / "scene", seed=0, preset="small", workers=1)


@pytest.fixture(scope="session")
def synthetic_map(synthetic_scene, tmp_path_factory) -> Path:
    """A SIFT map of the synthetic landmark's daytime photos (``egoreg map build`` with the
    ground-truth intrinsics held fixed and aligned to the ground truth), built once. One SfM
    thread, as the XFeat map's (``--sfm-threads 1``): the same map in every run of the suite,
    whatever the machine's load (with more threads it varies, and so do the registrations of
    marginal night frames that the tests see)."""
    from egoreg_ros.map.build import MapBuildOptions, build_map
    cams = synthetic_scene / "cameras.csv"
    return build_map(synthetic_scene / "images", tmp_path_factory.mktemp("synthmap") / "map", cameras_csv=cams,
                     align_csv=cams, options=MapBuildOptions(num_threads=1))


@pytest.fixture(scope="session")
def synthetic_xfeat_map(synthetic_scene, tmp_path_factory) -> Path:
    """A SIFT + XFeat map of the synthetic landmark (``egoreg map build --features sift,xfeat``,
    XFeat at 640 px matched by mutual nearest neighbours), built once."""
    pytest.importorskip("torch")
    from egoreg_ros.cli import main
    cams = synthetic_scene / "cameras.csv"
    out = tmp_path_factory.mktemp("xmap") / "m"
    assert main(["-q", "map", "build", "--images", str(synthetic_scene / "images"), "--cameras", str(cams),
                 "--align", str(cams), "--features", "sift,xfeat", "--xfeat-matcher", "xfeat",
                 "--xfeat-max-size", "640", "--sfm-threads", "1", "--out", str(out)]) == 0
    return out


def registrable_frames(sequence_dir: Path, min_landmark_fraction: float = 0.3) -> list[str]:
    """Frames of a synthetic sequence labelled stable whose view the landmark covers enough."""
    from egoreg_ros.io.labels import registrable_frames as frames
    return frames(sequence_dir, min_landmark_fraction)

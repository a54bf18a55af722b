"""A map replaced on disk while loaded: files read lazily afterwards are refused (they belong to
another build), preload() reads everything up front."""
from __future__ import annotations

import shutil

import pytest

from egoreg_ros.map.format import LocalizationMap, MapError
from mapfactory import Scene


def test_lazily_read_files_of_another_build_are_refused(tmp_path):
    m = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "map")
    other = Scene(seed=5, n_points=300, n_db=3).write_map(tmp_path / "other")
    loaded = LocalizationMap(m)                       # features not read yet (lazy)
    shutil.rmtree(m)
    shutil.copytree(other, m)                         # the map rebuilt in place
    with pytest.raises(MapError, match="not the file of the map build loaded"):
        loaded.db_image(0)
    assert LocalizationMap(m).db_image(0).name        # loaded afresh it is a consistent map


def test_preload_reads_everything_before_the_swap(tmp_path):
    m = Scene(seed=2, n_points=300, n_db=3).write_map(tmp_path / "map")
    loaded = LocalizationMap(m).preload()
    first = loaded.db_image(0)
    shutil.rmtree(m)                                  # gone from disk: the loaded map still works
    assert loaded.db_image(0) is first and len(loaded.db_names) == 3

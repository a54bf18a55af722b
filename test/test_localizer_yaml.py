"""config/localizer.yaml: every LocalizerConfig field, documented, with the dataclass default."""
from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import yaml

from egoreg_ros.config import LocalizerConfig

YAML = Path(__file__).resolve().parents[1] / "config" / "localizer.yaml"


def test_yaml_values_equal_the_dataclass_defaults():
    params = yaml.safe_load(YAML.read_text())["/**"]["ros__parameters"]
    assert set(params) == {f.name for f in fields(LocalizerConfig)}
    for f in fields(LocalizerConfig):
        value = tuple(params[f.name]) if isinstance(f.default, tuple) else params[f.name]   # YAML has no tuple
        assert value == f.default and type(value) is type(f.default), f.name
    assert LocalizerConfig.from_yaml(YAML) == LocalizerConfig()


def test_every_parameter_has_a_comment_and_a_description():
    lines = YAML.read_text().splitlines()
    for f in fields(LocalizerConfig):
        assert f.metadata["help"].strip(), f.name
        i = next(k for k, ln in enumerate(lines) if ln.strip().startswith(f"{f.name}:"))
        assert lines[i - 1].strip().startswith("#"), f"{f.name} has no comment line above it"


def test_issue_parameters_are_present():
    names = {f.name for f in fields(LocalizerConfig)}
    assert {"map_path", "method", "image_topic", "camera_info_topic", "window_length", "retrieval_top_k",
            "embedding_dim", "ratio", "min_inliers", "pruning_enabled", "map_frame_id",
            "max_registration_rate", "keypoint_noise_px"} <= names


def test_the_readme_lists_every_parameter():
    doc = (YAML.parents[1] / "README.md").read_text()
    missing = [f.name for f in fields(LocalizerConfig) if f"| `{f.name}` |" not in doc]
    assert not missing, f"README.md parameter table lacks {missing}"


def test_yaml_is_the_generated_one():
    from egoreg_ros.config import params_yaml
    assert YAML.read_text() == params_yaml(), "regenerate: python -m egoreg_ros.config > config/localizer.yaml"


def test_realtime_preset_names_only_known_parameters():
    """config/localizer_realtime.yaml overrides a few fields of the defaults; a typo there would
    be silently ignored by ROS, so its names are checked against LocalizerConfig."""
    import yaml
    from egoreg_ros.config import LocalizerConfig
    path = YAML.parent / "localizer_realtime.yaml"
    params = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    known = LocalizerConfig().to_dict()
    assert params and set(params) <= set(known), set(params) - set(known)
    cfg = LocalizerConfig.from_yaml(path)
    assert cfg.retrieval_top_k == params["retrieval_top_k"] < known["retrieval_top_k"]
    assert cfg.method == known["method"]          # everything else stays the default


def test_the_demo_uses_the_shipped_realtime_preset():
    from egoreg_ros.cli.demo import REALTIME_PRESET
    from egoreg_ros.config import read_params_file
    assert read_params_file(YAML.parent / "localizer_realtime.yaml") == REALTIME_PRESET

"""launch/localizer.launch.py without a ROS install: the launch packages are replaced by recording
stand-ins, so the test checks what the file asks launch_ros for (executable, name, namespace,
parameters, remaps). Running it for real needs ROS 2 Jazzy (docs/ROS.md, "Launch")."""
from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest
import yaml

from egoreg_ros.config import read_params_file

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "launch" / "localizer.launch.py"


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):          # the real API: the resolved value from the context
        return context.launch_configurations[self.name]


def _stub_modules(monkeypatch, share: Path):
    mods = {name: types.ModuleType(name) for name in
            ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions",
             "ament_index_python", "ament_index_python.packages")}
    mods["launch"].LaunchDescription = type("LaunchDescription", (_Recorder,), {})
    mods["launch.actions"].DeclareLaunchArgument = type("DeclareLaunchArgument", (_Recorder,), {})
    mods["launch.actions"].OpaqueFunction = type("OpaqueFunction", (_Recorder,), {})
    mods["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    mods["launch_ros.actions"].Node = type("Node", (_Recorder,), {})
    mods["ament_index_python.packages"].get_package_share_directory = \
        lambda pkg: str(share) if pkg == "egoreg_ros" else pytest.fail(f"unexpected package {pkg}")
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)


def _load(monkeypatch, share):
    _stub_modules(monkeypatch, share)
    spec = importlib.util.spec_from_file_location("localizer_launch", LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _node(mod, **given):
    ld = mod.generate_launch_description()
    declared = {a.args[0]: a.kwargs["default_value"] for a in ld.args[0] if type(a).__name__ == "DeclareLaunchArgument"}
    opaque = [a for a in ld.args[0] if type(a).__name__ == "OpaqueFunction"]
    assert len(opaque) == 1
    context = types.SimpleNamespace(launch_configurations={**declared, **given})
    (node,) = opaque[0].kwargs["function"](context)
    return declared, node.kwargs


def test_defaults_run_the_localizer_with_the_installed_params_file(monkeypatch, tmp_path):
    mod = _load(monkeypatch, tmp_path / "share")
    declared, node = _node(mod)
    assert {"map_path", "params_file", "namespace", "image_topic", "camera_info_topic"} <= set(declared)
    assert node["package"] == "egoreg_ros" and node["executable"] == "localizer"
    assert node["name"] == "egoreg_localizer" and node["namespace"] == ""
    assert node["parameters"] == [str(tmp_path / "share" / "config" / "localizer.yaml")]
    assert node["remappings"] == []


def test_arguments_reach_the_node(monkeypatch, tmp_path):
    mod = _load(monkeypatch, tmp_path)
    _, node = _node(mod, map_path="/maps/fountain", params_file="/etc/rig.yaml", namespace="rig",
                    image_topic="/cam0/image_raw", camera_info_topic="/cam0/camera_info")
    assert node["namespace"] == "rig"
    assert node["parameters"] == ["/etc/rig.yaml", {"map_path": "/maps/fountain"}]
    assert dict(node["remappings"]) == {"camera/image_raw": "/cam0/image_raw",
                                        "camera/image_raw/compressed": "/cam0/image_raw/compressed",
                                        "camera/camera_info": "/cam0/camera_info"}


def test_remap_sources_are_the_node_topic_defaults_and_files_apply_to_any_name():
    """The remaps name the node's (relative) default topics, and the shipped params files are keyed
    /** (a node renamed or namespaced by the launch file still reads them)."""
    from egoreg_ros.config import LocalizerConfig
    text = LAUNCH.read_text()
    cfg = LocalizerConfig()
    assert not cfg.image_topic.startswith("/") and not cfg.camera_info_topic.startswith("/")
    assert f'"{cfg.image_topic}", "{cfg.camera_info_topic}"' in text
    for name in ("localizer.yaml", "localizer_realtime.yaml"):
        data = yaml.safe_load((REPO / "config" / name).read_text())
        assert list(data) == ["/**"], name
        assert read_params_file(REPO / "config" / name, node_name="some_other_name")

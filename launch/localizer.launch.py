"""Launch the egoreg_localizer node.

    ros2 launch egoreg_ros localizer.launch.py map_path:=/path/to/map \
        [params_file:=/path/to/params.yaml] [namespace:=rig] [node_name:=egoreg_localizer] \
        [image_topic:=/cam0/image_raw] [camera_info_topic:=/cam0/camera_info] [log_level:=info]

params_file defaults to the installed config/localizer.yaml (keyed ``/**:``, so it applies
under any node name and namespace); a map_path given here overrides the file's. The node's
input topics are relative (``camera/image_raw``, ``camera/camera_info``): under ``namespace:=rig``
they are /rig/camera/...; image_topic / camera_info_topic remap them (the image remap covers
its ``/compressed`` sibling too). Needs a ROS 2 Jazzy install (launch, launch_ros).
"""
from __future__ import annotations

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "egoreg_ros"
EXECUTABLE = "localizer"
IMAGE_TOPIC, CAMERA_INFO_TOPIC = "camera/image_raw", "camera/camera_info"   # the node's defaults

ARGUMENTS = (
    ("map_path", "", "localization map folder (made by `egoreg map build`); empty: the params file's"),
    ("params_file", "", "ROS 2 params file; empty: the installed config/localizer.yaml"),
    ("namespace", "", "namespace of the node (its relative input topics follow it)"),
    ("node_name", "egoreg_localizer", "name of the node"),
    ("image_topic", "", "remap the image topic (empty: camera/image_raw in the node's namespace)"),
    ("camera_info_topic", "", "remap the CameraInfo topic (empty: camera/camera_info in the namespace)"),
    ("log_level", "info", "the node's log level (debug, info, warn, error)"),
)


def default_params_file() -> str:
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory(PACKAGE), "config", "localizer.yaml")


def node_action(context, *args, **kwargs):
    """The Node action, from the resolved launch arguments."""
    v = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    parameters = [v["params_file"] or default_params_file()]
    if v["map_path"]:
        parameters.append({"map_path": v["map_path"]})
    remappings = []
    if v["image_topic"]:
        remappings += [(IMAGE_TOPIC, v["image_topic"]),
                       (IMAGE_TOPIC + "/compressed", v["image_topic"].rstrip("/") + "/compressed")]
    if v["camera_info_topic"]:
        remappings.append((CAMERA_INFO_TOPIC, v["camera_info_topic"]))
    return [Node(package=PACKAGE, executable=EXECUTABLE, name=v["node_name"], namespace=v["namespace"],
                 parameters=parameters, remappings=remappings, output="screen", emulate_tty=True,
                 arguments=["--ros-args", "--log-level", v["log_level"]])]


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(name, default_value=default, description=text)
                              for name, default, text in ARGUMENTS] + [OpaqueFunction(function=node_action)])

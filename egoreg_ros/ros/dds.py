"""The middleware set-up the package ships: a Fast DDS profile for large images on one machine.

Measured (docs/BENCHMARKS.md, "ROS replay: frames received"): with Fast DDS's default 512 KB
shared-memory segment a 640x480 bgr8 image (0.9 MB) goes over loopback UDP in ~15 fragments
and a best-effort subscription loses a third of them or more; with
``egoreg_ros/data/fastdds_shm.xml`` (a 64 MB segment) it goes through shared memory. What
counts is the *publisher's* segment, so the profile must reach the camera driver or bag player
too: ``export FASTRTPS_DEFAULT_PROFILES_FILE=$(python3 -m egoreg_ros.ros.dds)``.

:func:`use_shipped_profile` is called by the localizer node and ``egoreg bag play`` before
``rclpy.init``: it sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` to the shipped profile unless the user
set it (to anything, even empty), chose another middleware (``RMW_IMPLEMENTATION`` other than
rmw_fastrtps_cpp), or set ``EGOREG_FASTDDS_PROFILE=off`` (what the benchmark's baseline uses).
"""
from __future__ import annotations

import os
from pathlib import Path

PROFILE = Path(__file__).resolve().parents[1] / "data" / "fastdds_shm.xml"
ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_shipped_profile(environ=None) -> str | None:
    """Point Fast DDS at the shipped profile (see the module docstring); the path set, or None."""
    env = os.environ if environ is None else environ
    if ENV in env or env.get("EGOREG_FASTDDS_PROFILE", "").lower() == "off":
        return None
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") not in ("", "rmw_fastrtps_cpp"):
        return None
    env[ENV] = str(PROFILE)
    return env[ENV]


if __name__ == "__main__":  # pragma: no cover
    print(PROFILE)

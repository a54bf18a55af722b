"""The ``egoreg_localizer`` rclpy node (``ros2 run egoreg_ros localizer``; ``egoreg-localizer`` here).

A shell around plain objects: parameters are :class:`~egoreg_ros.config.LocalizerConfig`'s
fields (descriptions from its metadata, values read back into a LocalizerConfig); each image
is decoded by :mod:`egoreg_ros.io.image_codec`, paired with the latest CameraInfo
(:mod:`egoreg_ros.io.camera_info`) or the ``camera_*`` parameters, pushed through the front end
(pruning and the K+1 KLT window) and, if kept, offered to a
:class:`~egoreg_ros.ros.worker.RegistrationWorker` that registers the newest
eligible frame in its own thread, so the executor never waits for a registration. Results go
out as ``~/pose`` (PoseWithCovarianceStamped, stamp = the image's), ``~/path`` and
``/diagnostics``.

The localizer and front end come from factories (``config -> object``) so tests can run the
node with doubles; the defaults are :class:`egoreg_ros.localizer.Localizer` and
:class:`egoreg_ros.frontend.FrontEnd`.
"""
from __future__ import annotations

# ruff: noqa: E402  (imports follow the thread settings below on purpose)

import os

# The registration worker, the front end and the executor share the cores; multi-threaded
# BLAS inside the worker fights them (sp_temp on 2 cores with another job running: 6.0 s per
# frame with OpenBLAS's default 2 threads, 1.3 s with 1; docs/BENCHMARKS.md). Read when numpy
# loads, so set before any import that pulls it in; a value the user exported wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import logging
import sys
import threading
import time
from collections import deque
from dataclasses import fields
from typing import Callable

from ..io.camera_info import CameraInfoError, Undistorter, intrinsics_from_msg
from ..geometry import CameraPose
from ..config import LocalizerConfig
from ..io.image_codec import ImageDecodeError, gray_from_compressed_msg, gray_from_image_msg
from .status import LocalizerStatus
from .worker import Frame, Outcome, RegistrationWorker

NODE_NAME = "egoreg_localizer"
DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0


class StartupError(Exception):
    """The node cannot start (no map, bad parameter...): one line on stderr, exit status 2."""


def default_localizer_factory(config: LocalizerConfig):
    from ..localizer import Localizer
    return Localizer(config)


def default_frontend_factory(config: LocalizerConfig):
    from ..frontend.front_end import FrontEnd
    return FrontEnd(config)


def _startup_errors() -> tuple:
    from ..io.cameras import CamerasFileError
    from ..io.files import InputError
    from ..map.format import MapError
    return (StartupError, InputError, CamerasFileError, FileNotFoundError, ValueError, MapError)


def _make_node_class():
    """The Node subclass (built on first use so that importing this module needs no rclpy)."""
    from rclpy.node import Node
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    class LocalizerNode(Node):
        """Subscribes to images and CameraInfo, publishes the registered camera pose."""

        def __init__(self, *, localizer_factory: Callable | None = None,
                     frontend_factory: Callable | None = None, node_name: str = NODE_NAME, **kwargs):
            super().__init__(node_name, **kwargs)
            self.config = self._declare_config(ParameterDescriptor)
            cfg = self.config
            self.status = LocalizerStatus()
            self._warned: dict[str, float] = {}
            self._intrinsics = None
            self._undistorter = None
            self._path = deque(maxlen=cfg.path_max_length)
            self._path_lock = threading.Lock()
            # the map and the models: may raise (missing map...) before anything is subscribed
            self.localizer = (localizer_factory or default_localizer_factory)(cfg)
            self.frontend = (frontend_factory or default_frontend_factory)(cfg)

            reliable10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            from diagnostic_msgs.msg import DiagnosticArray
            from geometry_msgs.msg import PoseWithCovarianceStamped
            from nav_msgs.msg import Path
            from sensor_msgs.msg import CameraInfo, CompressedImage, Image
            self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, "~/pose", reliable10)
            self.path_pub = self.create_publisher(Path, "~/path", latched)
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", reliable10)

            self.worker = RegistrationWorker(self._localize, self._publish, cfg.max_registration_rate).start()
            image_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE) if cfg.image_reliable \
                else qos_profile_sensor_data
            if cfg.compressed:
                self.image_topic = cfg.image_topic.rstrip("/") + "/compressed"
                self.create_subscription(CompressedImage, self.image_topic,
                                         lambda m: self._on_image(m, gray_from_compressed_msg), image_qos)
            else:
                self.image_topic = cfg.image_topic
                self.create_subscription(Image, self.image_topic, lambda m: self._on_image(m, gray_from_image_msg),
                                         image_qos)
            self.create_subscription(CameraInfo, cfg.camera_info_topic, self._on_camera_info, qos_profile_sensor_data)
            self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
            self.get_logger().info(
                f"localizing {self.image_topic} against {cfg.map_path or '(no map path)'} with method "
                f"{cfg.method}; poses on {self.resolve_topic_name('~/pose')} in frame {cfg.map_frame_id!r}")
            defaults = LocalizerConfig().to_dict()
            changed = {k: v for k, v in cfg.to_dict().items() if v != defaults[k] and k not in ("map_path", "method")}
            if changed:
                self.get_logger().info("parameters differing from the defaults: "
                                       + ", ".join(f"{k}={v}" for k, v in sorted(changed.items())))

        # ------------------------------------------------------------ parameters
        def _declare_config(self, ParameterDescriptor) -> LocalizerConfig:
            values = {}
            for f in fields(LocalizerConfig):
                desc = ParameterDescriptor(description=f.metadata["help"], dynamic_typing=True)
                values[f.name] = self.declare_parameter(f.name, f.default, desc).value
            try:
                return LocalizerConfig.from_mapping(values)
            except ValueError as exc:
                raise StartupError(f"bad parameter: {exc}") from None

        # ------------------------------------------------------------ callbacks
        def _warn(self, key: str, text: str) -> None:
            now = time.monotonic()
            if now - self._warned.get(key, -1e9) >= WARN_THROTTLE_S:
                self._warned[key] = now
                self.get_logger().warning(text)

        def _on_camera_info(self, msg) -> None:
            try:
                intr = intrinsics_from_msg(msg)
            except CameraInfoError as exc:
                self._warn("camera_info", f"ignoring CameraInfo on {self.config.camera_info_topic}: {exc}")
                return
            if self._intrinsics is not None and intr.key == self._intrinsics.key:
                return
            if intr.has_distortion:
                if intr.can_undistort:
                    self.get_logger().warning(
                        f"CameraInfo has a {intr.distortion_model} distortion (D={list(intr.distortion)}): "
                        f"frames are undistorted to K before registration")
                else:
                    self.get_logger().warning(
                        f"CameraInfo distortion model {intr.distortion_model!r} is not supported: "
                        f"frames are registered as if undistorted")
            self._undistorter = Undistorter(intr) if intr.can_undistort else None
            self._intrinsics = intr

        def _camera_for(self, width: int, height: int) -> CameraPose | None:
            cfg = self.config
            if cfg.camera_fx > 0:
                return CameraPose(name="", width=width, height=height, fx=cfg.camera_fx,
                                  fy=cfg.camera_fy if cfg.camera_fy > 0 else cfg.camera_fx,
                                  cx=cfg.camera_cx if cfg.camera_cx > 0 else (width - 1) / 2.0,
                                  cy=cfg.camera_cy if cfg.camera_cy > 0 else (height - 1) / 2.0)
            return self._intrinsics.camera if self._intrinsics is not None else None

        def _on_image(self, msg, decode) -> None:
            self.status.count("received")
            stamp_ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
            try:
                gray = decode(msg)
            except ImageDecodeError as exc:
                self.status.count("decode_failed")
                self._warn("decode", f"skipping frame {stamp_ns} on {self.image_topic}: {exc}")
                return
            camera = self._camera_for(gray.shape[1], gray.shape[0])
            if camera is None:
                self.status.count("waiting_for_camera_info")
                self._warn("camera_info_wait",
                           f"no CameraInfo received on {self.config.camera_info_topic} yet (and camera_fx is "
                           f"not set): waiting, {self.status.waiting_for_camera_info} frame(s) skipped so far")
                return
            if (camera.width, camera.height) != (gray.shape[1], gray.shape[0]):
                self.status.count("rejected")
                self._warn("size", f"image is {gray.shape[1]}x{gray.shape[0]} but CameraInfo says "
                                   f"{camera.width}x{camera.height}: frame skipped")
                return
            if self._undistorter is not None and self.config.camera_fx <= 0:
                gray = self._undistorter(gray)
            try:
                state = self.frontend.push(gray, stamp_ns * 1e-9)
                if not state.keep:
                    return
                window = self.frontend.snapshot()
            except Exception as exc:   # one bad frame must not stop the node
                self.status.count("rejected")
                self._warn("frontend", f"front end failed on frame {stamp_ns}: {type(exc).__name__}: {exc}")
                return
            self.worker.offer(Frame(stamp_ns, gray, camera, window=window, name=str(stamp_ns)))

        # ------------------------------------------------------------ worker side
        def _localize(self, frame: Frame):
            return self.localizer.localize(frame.gray, frame.camera, window=frame.window, name=frame.name)

        def _publish(self, outcome: Outcome) -> None:
            from .conversions import pose_msg, pose_stamped
            res, cfg = outcome.result, self.config
            ok = res is not None and not outcome.error and bool(res.success)
            if ok:
                msg = pose_msg(res, outcome.frame.stamp_ns, cfg.map_frame_id, cfg.keypoint_noise_px)
                self.pose_pub.publish(msg)
                with self._path_lock:
                    self._path.append(pose_stamped(msg))
                    self.path_pub.publish(self._path_msg(msg.header))
            latency = time.monotonic() - outcome.frame.received
            self.status.record(success=ok, reason=getattr(res, "reason", "") or "", error=outcome.error,
                               inliers=getattr(res, "num_inliers", 0) or 0,
                               matches=getattr(res, "num_matches", 0) or 0,
                               latency_s=latency, stamp_ns=outcome.frame.stamp_ns, finished=outcome.finished)
            if not ok:
                self._warn("registration", f"frame {outcome.frame.stamp_ns} not registered: "
                                           f"{outcome.error or getattr(res, 'reason', '')}")
            self._publish_diagnostics()

        def _path_msg(self, header):
            from nav_msgs.msg import Path
            path = Path()
            path.header = header
            path.poses = list(self._path)
            return path

        def _publish_diagnostics(self) -> None:
            from .conversions import diagnostic_array
            report = self.status.report(frames=int(getattr(self.frontend, "frames", 0)),
                                        pruned=int(getattr(self.frontend, "pruned", 0)),
                                        dropped=self.worker.stats.dropped,
                                        waiting_topic=self.config.camera_info_topic, image_topic=self.image_topic)
            self.diag_pub.publish(diagnostic_array(report, self.get_clock().now().to_msg(),
                                                   f"{self.get_name()}: registration", self.image_topic))

        def close(self) -> None:
            """Stop the worker (a running registration finishes) and destroy the node."""
            if not self.worker.stop(timeout=30.0):
                self.get_logger().error("registration worker did not stop within 30 s")
            self.destroy_node()

    return LocalizerNode


_NODE_CLASS = None


def localizer_node_class():
    global _NODE_CLASS
    if _NODE_CLASS is None:
        _NODE_CLASS = _make_node_class()
    return _NODE_CLASS


def parameters_help() -> str:
    lines = ["usage: egoreg-localizer [--ros-args -p NAME:=VALUE ... | --params-file config/localizer.yaml]",
             "", f"ROS 2 node {NODE_NAME}: registers camera frames against a map, publishes ~/pose, ~/path, "
             "/diagnostics.", "", "parameters (default):"]
    for f in fields(LocalizerConfig):
        lines.append(f"  {f.name} ({f.default!r}): {f.metadata['help']}")
    return "\n".join(lines)


def main(argv=None, *, localizer_factory: Callable | None = None,
         frontend_factory: Callable | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; 0 on a clean stop, 2 if it cannot start."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    try:
        rest = remove_ros_args(argv)[1:]
    except Exception as exc:   # rclpy's RCLInvalidROSArgsError: unreadable --params-file, bad --ros-args
        print(f"{NODE_NAME}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    if any(a in ("-h", "--help") for a in rest):
        print(parameters_help())
        return 0
    if rest:
        print(f"{NODE_NAME}: error: unexpected arguments {rest} (ROS parameters go after --ros-args)",
              file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    rclpy.init(args=argv)
    node = None
    try:
        try:
            node = localizer_node_class()(localizer_factory=localizer_factory, frontend_factory=frontend_factory)
        except _startup_errors() as exc:
            print(f"{NODE_NAME}: error: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:   # rclpy parameter type errors and the like
            from rclpy.exceptions import ParameterException
            if isinstance(exc, ParameterException):
                print(f"{NODE_NAME}: error: bad parameter: {exc}", file=sys.stderr)
                return 2
            raise
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

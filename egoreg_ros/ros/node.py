"""The ``egoreg_localizer`` rclpy node: ``ros2 run egoreg_ros localizer`` (``egoreg-localizer`` is a
deprecated alias of the same entry point).

A shell around plain objects: parameters are :class:`~egoreg_ros.config.LocalizerConfig`'s
fields (descriptions from its metadata, values read back into a LocalizerConfig); each image
is decoded by :mod:`egoreg_ros.io.image_codec`, taken in by
:class:`~egoreg_ros.io.intake.FrameIntake` (the latest CameraInfo or the ``camera_*``
parameters, undistortion, the size check: the same object offline registration uses), pushed
through the front end (pruning and the K+1 KLT window) and, if kept, offered to a
:class:`~egoreg_ros.ros.worker.RegistrationWorker` that registers the newest eligible frame in
its own thread, so the executor never waits for a registration. Results go out as ``~/pose``
(PoseWithCovarianceStamped, stamp = the image's), ``~/path`` and ``/diagnostics``.

The localizer and front end come from factories (``config -> object``) so tests can run the
node with doubles; the defaults are :class:`egoreg_ros.localizer.Localizer` and
:class:`egoreg_ros.frontend.FrontEnd`. This is the one module of the package that imports
rclpy at import time.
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

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from ..config import LocalizerConfig
from ..io.camera_info import CameraInfoError
from ..io.image_codec import ImageDecodeError, gray_from_compressed_msg, gray_from_image_msg
from ..io.intake import WAITING, FrameIntake
from .conversions import diagnostic_array, pose_msg, pose_stamped, world_pose_msg
from .status import LocalizerStatus
from .worker import Frame, Outcome, RegistrationWorker

NODE_NAME = "egoreg_localizer"
DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0
PATH_PERIOD_S = 0.2


class StartupError(Exception):
    """The node cannot start (no map, bad parameter...): one line on stderr, exit status 2."""


def default_localizer_factory(config: LocalizerConfig):
    from ..localizer import Localizer
    return Localizer(config)


def default_frontend_factory(config: LocalizerConfig):
    from ..frontend.front_end import FrontEnd
    return FrontEnd(config, prepare_all=bool(config.track))


def _startup_errors() -> tuple:
    from ..io.cameras import CamerasFileError
    from ..io.files import InputError
    from ..map.format import MapError
    return (StartupError, InputError, CamerasFileError, FileNotFoundError, ValueError, MapError)


class LocalizerNode(Node):
    """Subscribes to images and CameraInfo, publishes the registered camera pose.

    Per image (executor thread): :meth:`_on_image` decodes, takes the frame in
    (:class:`~egoreg_ros.io.intake.FrameIntake`), runs the front end and offers the kept frame
    to the worker (:meth:`_offer`). Per registration (worker thread):
    :meth:`_on_registration_result` publishes the pose, the path and the diagnostics.
    """

    def __init__(self, *, localizer_factory: Callable | None = None,
                 frontend_factory: Callable | None = None, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._closing = False
        self.config = self._declare_config()
        cfg = self.config
        self.status = LocalizerStatus()
        self._warned: dict[str, float] = {}
        self.intake = FrameIntake.from_config(cfg, warn=self._warn_distortion)
        self._path = deque(maxlen=cfg.path_max_length)
        self._path_lock = threading.Lock()
        self._path_published = -float("inf")
        # the map and the models: may raise (missing map...) before anything is subscribed
        self.localizer = (localizer_factory or default_localizer_factory)(cfg)
        self.frontend = (frontend_factory or default_frontend_factory)(cfg)
        self.continuous = None
        if cfg.track:   # continuous localization: a pose for every frame (egoreg_ros.continuous)
            from ..continuous import ContinuousLocalizer
            self.continuous = ContinuousLocalizer(self.localizer, cfg, frontend=self.frontend)
        self._create_publishers()
        self.worker = RegistrationWorker(self._localize, self._on_registration_result,
                                         cfg.max_registration_rate).start()
        self._create_subscriptions()
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self._log_startup()

    # ------------------------------------------------------------ set-up
    def _declare_config(self) -> LocalizerConfig:
        values = {}
        for f in fields(LocalizerConfig):
            desc = ParameterDescriptor(description=f.metadata["help"], dynamic_typing=True)
            values[f.name] = self.declare_parameter(f.name, f.default, desc).value
        try:
            return LocalizerConfig.from_mapping(values)
        except ValueError as exc:
            raise StartupError(f"bad parameter: {exc}") from None

    def _create_publishers(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Path
        reliable10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, "~/pose", reliable10)
        # each accepted raw registration (stamp = its image's, older than ~/pose's), for debugging
        self.registration_pub = self.create_publisher(PoseWithCovarianceStamped, "~/registration", reliable10)
        self.path_pub = self.create_publisher(Path, "~/path", latched)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", reliable10)

    def _create_subscriptions(self) -> None:
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image
        cfg = self.config
        image_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE) if cfg.image_reliable \
            else qos_profile_sensor_data
        if cfg.compressed:
            topic = cfg.image_topic.rstrip("/") + "/compressed"
            self.create_subscription(CompressedImage, topic,
                                     lambda m: self._on_image(m, gray_from_compressed_msg), image_qos)
        else:
            topic = cfg.image_topic
            self.create_subscription(Image, topic, lambda m: self._on_image(m, gray_from_image_msg), image_qos)
        self.image_topic = self.resolve_topic_name(topic)
        self.camera_info_topic = self.resolve_topic_name(cfg.camera_info_topic)
        self.create_subscription(CameraInfo, cfg.camera_info_topic, self._on_camera_info, qos_profile_sensor_data)

    def _log_startup(self) -> None:
        cfg = self.config
        self.get_logger().info(
            f"localizing {self.image_topic} against {cfg.map_path or '(no map path)'} with method "
            f"{cfg.method}; poses on {self.resolve_topic_name('~/pose')} in frame {cfg.map_frame_id!r}")
        defaults = LocalizerConfig().to_dict()
        changed = {k: v for k, v in cfg.to_dict().items() if v != defaults[k] and k not in ("map_path", "method")}
        if changed:
            self.get_logger().info("parameters differing from the defaults: "
                                   + ", ".join(f"{k}={v}" for k, v in sorted(changed.items())))

    # ------------------------------------------------------------ executor side
    def _warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._warned.get(key, -1e9) >= WARN_THROTTLE_S:
            self._warned[key] = now
            self.get_logger().warning(text)

    def _warn_distortion(self, key: str, text: str) -> None:
        self.get_logger().warning(text)       # once per CameraInfo change: not throttled

    def _on_camera_info(self, msg) -> None:
        try:
            self.intake.camera_info_msg(msg)
        except CameraInfoError as exc:
            self._warn("camera_info", f"ignoring CameraInfo on {self.camera_info_topic}: {exc}")

    def _on_image(self, msg, decode) -> None:
        """One image message: decode, intake, front end, offer to the worker (never blocks)."""
        self.status.count("received")
        stamp_ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
        try:
            gray = decode(msg)
        except ImageDecodeError as exc:
            self.status.count("decode_failed")
            self._warn("decode", f"skipping frame {stamp_ns} on {self.image_topic}: {exc}")
            return
        got = self.intake.take(gray, str(stamp_ns))
        if got.status == WAITING:
            self.status.count("waiting_for_camera_info")
            self._warn("camera_info_wait",
                       f"no CameraInfo received on {self.camera_info_topic} yet (and camera_fx is "
                       f"not set): waiting, {self.status.waiting_for_camera_info} frame(s) skipped so far")
            return
        if not got.ok:
            self.status.count("rejected")
            self._warn("size", f"{got.reason}: frame skipped")
            return
        if self.continuous is not None:
            self._track(got, stamp_ns)
            return
        try:
            state = self.frontend.push(got.gray, stamp_ns * 1e-9)
            if not state.keep:
                return
            window = self.frontend.snapshot()
        except Exception as exc:   # one bad frame must not stop the node
            self.status.count("rejected")
            self._warn("frontend", f"front end failed on frame {stamp_ns}: {type(exc).__name__}: {exc}")
            return
        self._offer(Frame(stamp_ns, got.gray, got.camera, window=window, name=str(stamp_ns)))

    def _track(self, got, stamp_ns: int) -> None:
        """Continuous localization of one frame: front end + tracking + gates on this thread,
        the pose published now (stamp = the image's), a kept frame offered for registration."""
        try:
            out = self.continuous.on_frame(got.gray, stamp_ns * 1e-9, got.camera, name=str(stamp_ns),
                                           intrinsics_known=got.known)
        except Exception as exc:   # one bad frame must not stop the node
            self.status.count("rejected")
            self._warn("frontend", f"front end / tracking failed on frame {stamp_ns}: {type(exc).__name__}: {exc}")
            return
        self.status.record_frame(out.source, out.state, out.track_time_s, out.tracked_points)
        if out.has_pose:
            self._publish_msg(world_pose_msg(out.qvec, out.tvec, out.covariance, stamp_ns, self.config.map_frame_id))
        elif out.source == "gated":
            self._warn("gated", f"frame {stamp_ns}: {out.reason}")
        if out.job is not None:
            self._offer(Frame(stamp_ns, got.gray, got.camera, window=out.job.window, name=str(stamp_ns),
                              job=out.job))

    def _offer(self, frame: Frame) -> None:
        self.worker.offer(frame)

    # ------------------------------------------------------------ worker side
    def _localize(self, frame: Frame):
        if self.continuous is not None and frame.job is not None:
            # registration (or replenishment), then the gate and the tracker's re-seed, all here
            return self.continuous.apply(self.continuous.register(frame.job))
        return self.localizer.localize(frame.gray, frame.camera, window=frame.window, name=frame.name)

    def _on_registration_result(self, outcome: Outcome) -> None:
        """One registration attempt finished (worker thread): publish, count, diagnose."""
        if self._closing or not self.context.ok():
            return          # shutting down: the registration that was in flight is abandoned
        try:
            self._handle_result(outcome)
        except Exception:
            if self._closing or not self.context.ok():
                return      # the context went down while publishing (SIGINT/SIGTERM): nothing lost
            raise

    def _handle_result(self, outcome: Outcome) -> None:
        res, judged = outcome.result, None
        if self.continuous is not None and hasattr(res, "verdict"):   # a JobResult
            judged, res = res, res.result
        ok = res is not None and not outcome.error and bool(res.success)
        if judged is not None:
            self.status.record_verdict(judged.verdict)
            if judged.accepted:
                self.registration_pub.publish(pose_msg(res, outcome.frame.stamp_ns, self.config.map_frame_id,
                                                       self.config.keypoint_noise_px))
            elif judged.verdict in ("gated", "rejected", "stale"):
                self._warn("gate", f"registration of frame {outcome.frame.stamp_ns} {judged.verdict}: {judged.reason}")
        elif ok:
            self._publish_pose(res, outcome.frame.stamp_ns)
        latency = time.monotonic() - outcome.frame.received
        self.status.record(success=ok, reason=getattr(res, "reason", "") or "", error=outcome.error,
                           inliers=getattr(res, "num_inliers", 0) or 0,
                           matches=getattr(res, "num_matches", 0) or 0,
                           latency_s=latency, stamp_ns=outcome.frame.stamp_ns, finished=outcome.finished)
        if not ok:
            self._warn("registration", f"frame {outcome.frame.stamp_ns} not registered: "
                                       f"{outcome.error or getattr(res, 'reason', '')}")
        self._publish_diagnostics()

    def _publish_pose(self, res, stamp_ns: int) -> None:
        cfg = self.config
        self._publish_msg(pose_msg(res, stamp_ns, cfg.map_frame_id, cfg.keypoint_noise_px))

    def _publish_msg(self, msg) -> None:
        """~/pose and the path that follows it (the path, up to path_max_length poses, goes out
        at most PATH_PERIOD_S apart: at camera rate it would cost the callback milliseconds)."""
        self.pose_pub.publish(msg)
        with self._path_lock:
            self._path.append(pose_stamped(msg))
            now = time.monotonic()
            if now - self._path_published >= PATH_PERIOD_S:
                self._path_published = now
                self.path_pub.publish(self._path_msg(msg.header))

    def _path_msg(self, header):
        from nav_msgs.msg import Path
        path = Path()
        path.header = header
        path.poses = list(self._path)
        return path

    def _publish_diagnostics(self) -> None:
        report = self.status.report(frames=int(getattr(self.frontend, "frames", 0)),
                                    pruned=int(getattr(self.frontend, "pruned", 0)),
                                    dropped=self.worker.stats.dropped,
                                    waiting_topic=self.camera_info_topic, image_topic=self.image_topic)
        self.diag_pub.publish(diagnostic_array(report, self.get_clock().now().to_msg(),
                                               f"{self.get_name()}: registration", self.image_topic))

    def close(self) -> None:
        """Stop the worker (a running registration finishes, its result is not published) and
        destroy the node."""
        self._closing = True
        if self.worker.busy:
            self.get_logger().info("stopping: waiting for the registration in flight (its result is dropped)")
        if not self.worker.stop(timeout=30.0):
            self.get_logger().error("registration worker did not stop within 30 s")
        self.destroy_node()


def localizer_node_class():
    """The node class (kept for callers of the earlier factory; use :class:`LocalizerNode`)."""
    return LocalizerNode


def parameters_help() -> str:
    lines = ["usage: localizer [--ros-args -p NAME:=VALUE ... | --params-file config/localizer.yaml]",
             "", f"ROS 2 node {NODE_NAME}: registers camera frames against a map, publishes ~/pose, ~/path, "
             "/diagnostics.", "", "parameters (default):"]
    for f in fields(LocalizerConfig):
        lines.append(f"  {f.name} ({f.default!r}): {f.metadata['help']}")
    return "\n".join(lines)


def load_native_libraries() -> None:
    """Load pycolmap (and with it glog) before ``rclpy.init``, then give SIGTERM back its default action.

    Importing pycolmap installs glog's failure-signal handler, SIGTERM included, which prints
    a stack trace and aborts (exit 143, ``*** SIGTERM received``). Imported after rclpy.init
    (as the first registration used to), it replaces rclpy's handler; imported before, rclpy's
    handler chains into it. Resetting SIGTERM to SIG_DFL in between leaves rclpy's handler alone
    in charge (it shuts the context down, spin returns, the node closes, exit 0). glog keeps
    its crash handlers (SIGSEGV, SIGABRT, ...). A process that hosts this node next to others
    should do the same before its own ``rclpy.init``.
    """
    import signal
    try:
        import pycolmap  # noqa: F401
    except ImportError:      # the start-up error comes later, with the map
        return
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def main(argv=None, *, localizer_factory: Callable | None = None,
         frontend_factory: Callable | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; 0 on a clean stop, 2 if it cannot start."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    if argv and os.path.basename(argv[0]) == "egoreg-localizer":
        print(f"{NODE_NAME}: note: egoreg-localizer is deprecated, run `localizer` "
              "(ros2 run egoreg_ros localizer)", file=sys.stderr)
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
    load_native_libraries()
    rclpy.init(args=argv)
    node = None
    try:
        try:
            node = LocalizerNode(localizer_factory=localizer_factory, frontend_factory=frontend_factory)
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

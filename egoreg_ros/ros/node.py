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
from ..pose.frames import from_xyz_xyzw
from .conversions import diagnostic_array, pose_msg, pose_stamped, world_pose_msg
from .status import LocalizerStatus
from .worker import Frame, Outcome, RegistrationWorker

NODE_NAME = "egoreg_localizer"
DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0
PATH_PERIOD_S = 0.2
IMAGE_QUEUE_DEPTH = 30          # 1 s of 30 Hz video (docs/BENCHMARKS.md, "frames received")


class StartupError(Exception):
    """The node cannot start (no map, bad parameter...): one line on stderr, exit status 2."""


def default_localizer_factory(config: LocalizerConfig):
    """The Localizer with its map read completely (no file is read lazily afterwards, so a map
    loaded in the background is whole when it is swapped in)."""
    from ..localizer import Localizer
    from ..map.format import LocalizationMap
    if not config.map_path:
        return Localizer(config)          # raises the "no map given" error
    return Localizer(config, LocalizationMap(config.map_path).preload([config.feature_kind]))


def default_frontend_factory(config: LocalizerConfig):
    from ..frontend.front_end import FrontEnd
    return FrontEnd(config, prepare_all=bool(config.track))


def _startup_errors() -> tuple:
    from ..io.cameras import CamerasFileError
    from ..io.files import InputError
    from ..map.format import MapError
    return (StartupError, InputError, CamerasFileError, FileNotFoundError, ValueError, MapError)


# How a parameter change takes effect (every other parameter is read when it is used).
READ_ONLY = frozenset({"image_topic", "camera_info_topic", "compressed", "image_reliable", "num_threads",
                       "path_max_length"})          # fixed at start-up: a change could not take effect
FRONTEND_PARAMETERS = frozenset({"pruning_enabled", "pruning_model", "pruning_threshold", "window_length",
                                 "window_max_gap", "window_min_link_fraction", "klt_win_size", "klt_max_level",
                                 "klt_fb_max_error_px", "klt_normalize_contrast", "pruning_fallback_s",
                                 "track"})   # a new front end (and continuous localizer)
# the continuous localizer's: it is rebuilt over the same map (tracking restarts)
CONTINUOUS_PARAMETERS = frozenset({"track", "track_max_points", "track_min_points", "track_noise_px",
                                   "track_drift_m", "track_drift_deg", "replenish_below", "replenish_radius_px",
                                   "replenish_ratio",
                                   "gate_mahalanobis", "gate_min_position_m", "gate_max_position_m",
                                   "gate_max_rotation_deg", "max_head_speed_m_s", "max_head_rate_deg_s",
                                   "cold_start_confirm", "lost_recovery_s"})
NODE_PARAMETERS = frozenset({"map_frame_id", "max_registration_rate", "camera_fx", "camera_fy", "camera_cx",
                             "camera_cy", "keypoint_noise_px", "camera_frame_id", "base_frame_id",
                             "base_to_camera", "publish_tf", "odom_frame_id"})
# the rest (map_path, method, matching, pose) builds a new Localizer, in the background
LOCALIZER_PARAMETERS = frozenset(f.name for f in fields(LocalizerConfig)) - READ_ONLY - NODE_PARAMETERS \
    - (FRONTEND_PARAMETERS - {"window_length"}) - CONTINUOUS_PARAMETERS


def _descriptor(f, read_only: bool) -> ParameterDescriptor:
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange
    desc = ParameterDescriptor(description=f.metadata["help"], dynamic_typing=True, read_only=read_only)
    lo_hi = f.metadata.get("range")
    if lo_hi is not None and isinstance(f.default, bool) is False:
        if isinstance(f.default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo_hi[0]), to_value=int(lo_hi[1]), step=0)]
        elif isinstance(f.default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo_hi[0]), to_value=float(lo_hi[1]),
                                                            step=0.0)]
    choices = f.metadata.get("choices")
    if choices:
        desc.additional_constraints = "one of: " + ", ".join(repr(c) for c in choices)
    return desc


class RosLogHandler(logging.Handler):
    """Python ``logging`` records of the package -> the node's rclpy logger (console and /rosout)."""

    def __init__(self, ros_logger):
        super().__init__()
        self._ros = ros_logger

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = f"[{record.name}] {record.getMessage()}"
            if record.exc_info:
                text += "\n" + logging.Formatter().formatException(record.exc_info)
            if record.levelno >= logging.ERROR:
                self._ros.error(text)
            elif record.levelno >= logging.WARNING:
                self._ros.warning(text)
            elif record.levelno >= logging.INFO:
                self._ros.info(text)
            else:
                self._ros.debug(text)
        except Exception:       # logging must never take the node down
            self.handleError(record)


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
        self._log_handler = self._forward_python_logging()
        try:
            self._set_up(localizer_factory, frontend_factory)
        except BaseException:       # no map, bad parameter: leave the process's logging as it was
            self._restore_python_logging()
            raise

    def _set_up(self, localizer_factory, frontend_factory) -> None:
        self.config = self._declare_config()
        cfg = self.config
        self.status = LocalizerStatus()
        self._warned: dict[str, float] = {}
        self.intake = FrameIntake.from_config(cfg, warn=self._warn_distortion)
        self._path = deque(maxlen=cfg.path_max_length)
        self._path_lock = threading.Lock()
        self._path_published = -float("inf")
        self._path_unsent = None          # header of the newest pose the throttled path lacks
        self._localizer_factory = localizer_factory or default_localizer_factory
        self._frontend_factory = frontend_factory or default_frontend_factory
        # the map and the models: may raise (missing map...) before anything is subscribed
        self.localizer = self._localizer_factory(cfg)
        self.frontend = self._frontend_factory(cfg)
        self._epoch = 0                    # +1 on a map swap and on ~/reset: older results are dropped
        if cfg.track and hasattr(self.localizer, "warm_up"):
            self.localizer.warm_up()       # the first registration as fast as the others
        self._make_continuous()
        self._inflight_epoch = 0           # the epoch the worker's current registration started in
        self._map_lock = threading.Lock()  # the background map load's state
        self._map_pending: LocalizerConfig | None = None
        self._map_thread: threading.Thread | None = None
        self.map_generation = 1
        self.map_status = "loaded"
        self._odom_from_base = None        # latest odom -> base transform from /tf (4x4)
        self._create_publishers()
        self.worker = RegistrationWorker(self._localize, self._on_registration_result,
                                         cfg.max_registration_rate).start()
        self._create_subscriptions()
        self._create_services()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.create_timer(PATH_PERIOD_S, self._flush_path)
        self._log_startup()
        self._warn_unknown_parameters()

    # ------------------------------------------------------------ set-up
    def _declare_config(self) -> LocalizerConfig:
        values = {}
        for f in fields(LocalizerConfig):
            default = list(f.default) if isinstance(f.default, tuple) else f.default
            values[f.name] = self.declare_parameter(f.name, default, _descriptor(f, f.name in READ_ONLY)).value
        try:
            return LocalizerConfig.from_mapping(_plain(values))
        except ValueError as exc:
            raise StartupError(f"bad parameter: {exc}") from None

    def _warn_unknown_parameters(self) -> None:
        """Parameters given (params file, -p) that the node does not have: rclpy ignores them silently."""
        import difflib
        known = {f.name for f in fields(LocalizerConfig)} | {"use_sim_time", "start_type_description_service"}
        for name in sorted(set(getattr(self, "_parameter_overrides", {})) - known):
            close = difflib.get_close_matches(name, sorted(known), n=1)
            self.get_logger().warning(f"ignoring unknown parameter {name!r}" +
                                      (f" (did you mean {close[0]!r}?)" if close else ""))

    def _check_parameters(self, params):
        """On-set callback: reject a change that would give an invalid configuration, with the reason."""
        from rcl_interfaces.msg import SetParametersResult
        values = self.config.to_dict()
        for p in params:
            if p.name in values:
                values[p.name] = p.value
        try:
            cand = LocalizerConfig.from_mapping(_plain(values))
            if cand.map_path != self.config.map_path:
                from ..map.format import read_manifest
                if not cand.map_path:
                    raise ValueError("map_path cannot be emptied while the node runs")
                read_manifest(cand.map_path)       # a missing or foreign folder is refused now
        except Exception as exc:   # ValueError from the config, MapError from the manifest
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params) -> None:
        """Post-set callback (executor thread): make accepted changes take effect."""
        names = {p.name for p in params}
        values = self.config.to_dict()
        values.update({p.name: p.value for p in params if p.name in values})
        cfg = LocalizerConfig.from_mapping(_plain(values))
        old, self.config = self.config, cfg
        if names & {"camera_fx", "camera_fy", "camera_cx", "camera_cy"}:
            intrinsics = self.intake.intrinsics
            self.intake = FrameIntake.from_config(cfg, warn=self._warn_distortion)
            if intrinsics is not None:
                self.intake.camera_info(intrinsics)
        if "max_registration_rate" in names:
            self.worker.set_rate(cfg.max_registration_rate)
        if names & FRONTEND_PARAMETERS:
            self.frontend = self._frontend_factory(cfg)
        if names & LOCALIZER_PARAMETERS:
            why = "map_path changed" if cfg.map_path != old.map_path else \
                "parameters changed: " + ", ".join(sorted(names & LOCALIZER_PARAMETERS))
            self.load_map(cfg, why)
        self.get_logger().info("parameters set: " + ", ".join(f"{p.name}={p.value!r}" for p in params))

    def _forward_python_logging(self) -> RosLogHandler:
        """The package's Python logs (map loading, registration, ...) go through this node's logger."""
        handler = RosLogHandler(self.get_logger())
        pkg = logging.getLogger("egoreg_ros")
        pkg.addHandler(handler)
        pkg.setLevel(logging.DEBUG if self.get_logger().get_effective_level() <= 10 else logging.INFO)
        pkg.propagate = False
        return handler

    def _restore_python_logging(self) -> None:
        pkg = logging.getLogger("egoreg_ros")
        pkg.removeHandler(self._log_handler)
        pkg.propagate = True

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
        # a deep queue: the executor also runs the front end, and a stall (the GIL shared with the
        # registration thread, a loaded machine) must not overwrite frames that wait (5 deep lost them)
        reliability = ReliabilityPolicy.RELIABLE if cfg.image_reliable else ReliabilityPolicy.BEST_EFFORT
        image_qos = QoSProfile(depth=IMAGE_QUEUE_DEPTH, reliability=reliability,
                               durability=DurabilityPolicy.VOLATILE)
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

    def _create_services(self) -> None:
        from std_srvs.srv import Trigger
        self.create_service(Trigger, "~/reload_map", self._on_reload_map)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._tf_pub = None
        if self.config.publish_tf or self.config.odom_frame_id:
            try:
                from tf2_msgs.msg import TFMessage
            except ImportError:
                self.get_logger().warning("publish_tf/odom_frame_id: tf2_msgs is not installed, nothing is "
                                          "published on /tf (install ros-jazzy-tf2-msgs)")
                return
            tf_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
            self._tf_pub = self.create_publisher(TFMessage, "/tf", tf_qos)
            self.create_subscription(TFMessage, "/tf", self._on_tf, tf_qos)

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
        if self.config.track:
            self._track(got, stamp_ns, msg.header.frame_id)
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
        self._offer(Frame(stamp_ns, got.gray, got.camera, window=window, name=str(stamp_ns),
                          frame_id=msg.header.frame_id))

    def _make_continuous(self) -> None:
        """(Re)build the continuous localizer over the current localizer, front end and parameters
        (at start-up, after a map swap, ~/reset or a parameter change): tracking restarts."""
        self.continuous = None
        if self.config.track:
            from ..continuous import ContinuousLocalizer
            self.continuous = ContinuousLocalizer(self.localizer, self.config, frontend=self.frontend)
        self._continuous_epoch = getattr(self, "_epoch", 0)

    def _track(self, got, stamp_ns: int, frame_id: str = "") -> None:
        """Continuous localization of one frame: front end + tracking + gates on this thread,
        the pose published now (stamp = the image's), a kept frame offered for registration."""
        c = self.continuous
        if c is None or self._continuous_epoch != self._epoch or c.localizer is not self.localizer \
                or c.frontend is not self.frontend or c.config is not self.config:
            self._make_continuous()
            c = self.continuous
            if c is None:
                return
        try:
            out = c.on_frame(got.gray, stamp_ns * 1e-9, got.camera, name=str(stamp_ns), intrinsics_known=got.known)
        except Exception as exc:   # one bad frame must not stop the node
            self.status.count("rejected")
            self._warn("frontend", f"front end / tracking failed on frame {stamp_ns}: {type(exc).__name__}: {exc}")
            return
        self.status.record_frame(out.source, out.state, out.track_time_s, out.tracked_points)
        if out.has_pose:
            self._publish_tracked(out, stamp_ns, frame_id)
        elif out.source == "gated":
            self._warn("gated", f"frame {stamp_ns}: {out.reason}")
        if out.job is not None:
            self._offer(Frame(stamp_ns, got.gray, got.camera, window=out.job.window, name=str(stamp_ns),
                              job=out.job, frame_id=frame_id))

    def _offer(self, frame: Frame) -> None:
        self.worker.offer(frame)

    def _on_tf(self, msg) -> None:
        cfg = self.config
        base = cfg.base_frame_id or cfg.camera_frame_id
        for t in msg.transforms:
            if cfg.odom_frame_id and t.header.frame_id == cfg.odom_frame_id and t.child_frame_id == base:
                from .conversions import transform_matrix
                self._odom_from_base = transform_matrix(t.transform)

    # ------------------------------------------------------------ services and the map
    def _on_reset(self, request, response):
        """~/reset: forget the window, the tracking state and the pose (the next frames start afresh)."""
        self._reset_state()
        response.success, response.message = True, "window, tracking state and pose forgotten"
        self.get_logger().info("reset: " + response.message)
        return response

    def _reset_state(self) -> None:
        self._epoch += 1                   # a registration in flight is dropped
        self.worker.discard()
        if hasattr(self.frontend, "reset"):
            self.frontend.reset()
        with self._path_lock:
            self._path.clear()
            self._path_unsent = None

    def _on_reload_map(self, request, response):
        """~/reload_map: load map_path again, in the background; the current map serves until then."""
        from ..map.format import MapError, read_manifest
        try:
            read_manifest(self.config.map_path)
        except MapError as exc:
            response.success, response.message = False, f"not reloading: {exc}"
            return response
        self.load_map(self.config, "~/reload_map")
        response.success, response.message = True, f"loading {self.config.map_path} in the background"
        return response

    def load_map(self, cfg: LocalizerConfig, why: str) -> None:
        """Build a Localizer for ``cfg`` in a background thread and swap it in when complete; a load
        requested while one runs follows it (the latest request wins); a failed load keeps the map."""
        with self._map_lock:
            if self._map_thread is not None and self._map_thread.is_alive():
                self._map_pending = cfg
                return
            self.map_status = f"loading {cfg.map_path}"
            self._map_thread = threading.Thread(target=self._load_map, args=(cfg, why),
                                                name="egoreg-map-load", daemon=True)
            self._map_thread.start()

    def _load_map(self, cfg: LocalizerConfig, why: str) -> None:
        while True:
            self.get_logger().info(f"loading map {cfg.map_path} in the background ({why})")
            try:
                new = self._localizer_factory(cfg)
            except Exception as exc:
                self.get_logger().error(f"map {cfg.map_path} not loaded, keeping the current one: "
                                        f"{type(exc).__name__}: {exc}")
                status = f"load failed: {exc}"
            else:
                with self._map_lock:
                    self.localizer = new
                    self._epoch += 1
                    self.map_generation += 1
                status = "loaded"
                self.get_logger().info(f"map {cfg.map_path} loaded (generation {self.map_generation}): "
                                       "registering against it from the next frame")
            with self._map_lock:
                self.map_status = status
                if self._map_pending is None or self._closing:
                    return
                cfg, self._map_pending, why = self._map_pending, None, "a later request"
                self.map_status = f"loading {cfg.map_path}"

    # ------------------------------------------------------------ worker side
    def _localize(self, frame: Frame):
        with self._map_lock:
            localizer, self._inflight_epoch = self.localizer, self._epoch
        continuous = self.continuous
        if continuous is not None and frame.job is not None and continuous.localizer is localizer:
            # registration (or replenishment), then the gate and the tracker's re-seed, all here
            return continuous.apply(continuous.register(frame.job))
        return localizer.localize(frame.gray, frame.camera, window=frame.window, name=frame.name)

    def _on_registration_result(self, outcome: Outcome) -> None:
        """One registration attempt finished (worker thread): publish, count, diagnose."""
        if self._closing or not self.context.ok():
            return          # shutting down: the registration that was in flight is abandoned
        if self._inflight_epoch != self._epoch:
            self.worker.count_dropped()    # registered against a map since swapped out, or before ~/reset
            return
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
            elif judged.verdict in ("gated", "provisional", "rejected", "stale"):
                self._warn("gate", f"registration of frame {outcome.frame.stamp_ns} {judged.verdict}: {judged.reason}")
        elif ok:
            self._publish_pose(res, outcome.frame.stamp_ns, outcome.frame.frame_id)
        latency = time.monotonic() - outcome.frame.received
        self.status.record(success=ok, reason=getattr(res, "reason", "") or "", error=outcome.error,
                           inliers=getattr(res, "num_inliers", 0) or 0,
                           matches=getattr(res, "num_matches", 0) or 0,
                           latency_s=latency, stamp_ns=outcome.frame.stamp_ns, finished=outcome.finished)
        if not ok:
            self._warn("registration", f"frame {outcome.frame.stamp_ns} not registered: "
                                       f"{outcome.error or getattr(res, 'reason', '')}")
        self._publish_diagnostics()

    def _publish_pose(self, res, stamp_ns: int, frame_id: str = "") -> None:
        cfg = self.config
        base_from_camera = from_xyz_xyzw(cfg.base_to_camera) if cfg.base_frame_id else None
        self._publish_msg(pose_msg(res, stamp_ns, cfg.map_frame_id, cfg.keypoint_noise_px,
                                   base_from_camera=base_from_camera), frame_id)

    def _publish_tracked(self, out, stamp_ns: int, frame_id: str = "") -> None:
        """A frame's pose from the continuous localizer (covariance already published-scale)."""
        cfg = self.config
        base_from_camera = from_xyz_xyzw(cfg.base_to_camera) if cfg.base_frame_id else None
        self._publish_msg(world_pose_msg(out.qvec, out.tvec, out.covariance, stamp_ns, cfg.map_frame_id,
                                         base_from_camera), frame_id)

    def _publish_msg(self, msg, frame_id: str = "") -> None:
        """~/pose, the path that follows it (the path, up to path_max_length poses, goes out with
        every pose, or with tracking at most PATH_PERIOD_S apart: at camera rate it would cost the
        callback milliseconds), TF."""
        cfg = self.config
        self.pose_pub.publish(msg)
        with self._path_lock:
            self._path.append(pose_stamped(msg))
            now = time.monotonic()
            if not self.config.track or now - self._path_published >= PATH_PERIOD_S:
                self._path_published = now
                self._path_unsent = None
                self.path_pub.publish(self._path_msg(msg.header))
            else:
                self._path_unsent = msg.header       # sent by _flush_path within PATH_PERIOD_S
        if self._tf_pub is not None and cfg.publish_tf:
            self._publish_tf(msg, cfg.base_frame_id or cfg.camera_frame_id or frame_id or "camera")

    def _flush_path(self) -> None:
        """The throttled path's trailing update: without it the latched path would lack the
        poses published within PATH_PERIOD_S of the previous path until another pose came."""
        with self._path_lock:
            header, self._path_unsent = self._path_unsent, None
            if header is not None:
                self._path_published = time.monotonic()
                self.path_pub.publish(self._path_msg(header))

    def _publish_tf(self, pose, child: str) -> None:
        """map -> child (the base or camera frame), or map -> odom when odom -> base is known."""
        from tf2_msgs.msg import TFMessage
        from ..pose.frames import from_pose, map_from_odom
        from .conversions import transform_stamped
        cfg = self.config
        p, o = pose.pose.pose.position, pose.pose.pose.orientation
        T = from_pose([p.x, p.y, p.z], [o.w, o.x, o.y, o.z])
        if cfg.odom_frame_id:
            if self._odom_from_base is None:
                self._warn("odom", f"no {cfg.odom_frame_id} -> {child} transform on /tf yet: no map -> "
                                   f"{cfg.odom_frame_id} published")
                return
            T, child = map_from_odom(T, self._odom_from_base), cfg.odom_frame_id
        self._tf_pub.publish(TFMessage(transforms=[transform_stamped(cfg.map_frame_id, child, pose.header.stamp, T)]))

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
        report.values += [("map_path", self.config.map_path), ("map_generation", str(self.map_generation)),
                          ("map_status", self.map_status)]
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
        self._restore_python_logging()
        self.destroy_node()


def _plain(values: dict) -> dict:
    """Parameter values as LocalizerConfig reads them (rclpy gives arrays as array.array / lists)."""
    return {k: (tuple(v) if not isinstance(v, (str, bytes, bool, int, float)) and hasattr(v, "__len__") else v)
            for k, v in values.items()}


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
    # the package's Python logs go through the node's logger (LocalizerNode._forward_python_logging);
    # this console handler only serves what is logged before the node exists
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    load_native_libraries()
    from .dds import use_shipped_profile
    use_shipped_profile()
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

"""rosbag2 recordings of image sequences, written and read with rosbags (no rclpy).

Writing (:class:`BagWriter`, :func:`write_bag`): ``sensor_msgs/Image`` (mono8, bgr8 or rgb8)
on ``/camera/image_raw`` or ``sensor_msgs/CompressedImage`` (jpeg, png) on
``/camera/image_raw/compressed``, ``sensor_msgs/CameraInfo`` on ``/camera/camera_info`` and,
when the poses are known, the camera's pose in the map as ``geometry_msgs/PoseStamped`` on
``/ground_truth`` (frame_id ``map``; world_from_cam, the inverse of cameras.csv's
world-to-camera pose). Frame i is stamped ``start + i / rate``; its CameraInfo, image and
ground truth share that stamp (and the bag's log time). Image names are kept in the bag's
``custom_data`` (key ``egoreg_frame_names``, JSON {stamp_ns: name}). A bag is written under
a temporary name beside the target and renamed into place when complete: an interrupted or
failed write leaves no bag; an existing target is only replaced with ``overwrite=True``.

Reading (:func:`iter_bag_frames`): the frames of one image topic in stamp order, decoded to
8-bit grey by :mod:`egoreg_ros.io.image_codec` (the node's decoder too), each with the intrinsics
of the latest CameraInfo before it (None before the first one), taken in by the node's
:class:`~egoreg_ros.io.intake.FrameIntake` (undistorted to the pinhole K when the CameraInfo has
a lens distortion, size-checked). :func:`iter_bag_images` gives the decoded images with their
raw CameraInfo intrinsics, for callers with an intake of their own (offline registration).
Frames that cannot be decoded are skipped with a logged reason.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator, NamedTuple

import numpy as np

from .camera_info import CameraInfoError, Intrinsics, camera_info_fields, intrinsics_from_msg
from .intake import SKIPPED, FrameIntake
from ..geometry import CameraPose
from .image_codec import (COMPRESSED_FORMATS, WRITABLE_ENCODINGS, ImageDecodeError, byte_array,
    encode_compressed, encode_image, gray_from_compressed_msg, gray_from_image_msg)
from .files import InputError
from .sources import Frame
from ..pose.covariance import world_pose

log = logging.getLogger(__name__)

IMAGE_TOPIC = "/camera/image_raw"
CAMERA_INFO_TOPIC = "/camera/camera_info"
GROUND_TRUTH_TOPIC = "/ground_truth"
STORAGES = ("mcap", "sqlite3")
DEFAULT_START_NS = 1_700_000_000 * 10**9    # fixed, so that the same input gives the same bag
FRAME_NAMES_KEY = "egoreg_frame_names"

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"


class BagError(InputError):
    """A bag that cannot be written or read as asked (the message says why)."""


def jazzy_typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _stamp(types, stamp_ns: int):
    return types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9))


def _header(types, stamp_ns: int, frame_id: str):
    return types["std_msgs/msg/Header"](stamp=_stamp(types, stamp_ns), frame_id=frame_id)


def stamp_to_ns(stamp) -> int:
    """A builtin_interfaces/Time (rclpy or rosbags) -> integer nanoseconds."""
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


# ===================================================================== writing
class BagWriter:
    """A rosbag2 being written; use as a context manager (committed on success, removed on error)."""

    def __init__(self, out, *, storage: str = "mcap", overwrite: bool = False,
                 image_topic: str = IMAGE_TOPIC, camera_info_topic: str = CAMERA_INFO_TOPIC,
                 ground_truth_topic: str = GROUND_TRUTH_TOPIC, encoding: str = "bgr8",
                 compressed: str | None = None, camera_frame_id: str = "camera",
                 map_frame_id: str = "map"):
        if storage not in STORAGES:
            raise BagError(f"unknown bag storage {storage!r}; choose from {', '.join(STORAGES)}")
        if encoding not in WRITABLE_ENCODINGS:
            raise BagError(f"cannot write encoding {encoding!r}; choose from {', '.join(WRITABLE_ENCODINGS)}")
        if compressed is not None and compressed not in COMPRESSED_FORMATS:
            raise BagError(f"unknown compressed format {compressed!r}; choose from {', '.join(COMPRESSED_FORMATS)}")
        self.out = Path(out)
        if self.out.exists() and not overwrite:
            raise BagError(f"{self.out} exists; pass --overwrite to replace it")
        self.storage, self.overwrite = storage, overwrite
        self.image_topic = image_topic + "/compressed" if compressed else image_topic
        self.camera_info_topic, self.ground_truth_topic = camera_info_topic, ground_truth_topic
        self.encoding, self.compressed = encoding, compressed
        self.camera_frame_id, self.map_frame_id = camera_frame_id, map_frame_id
        self.names: dict[int, str] = {}
        self.counts: dict[str, int] = {}
        self._writer = None
        self._tmpdir: Path | None = None
        self._connections: dict[str, object] = {}
        self._ts = jazzy_typestore()

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> "BagWriter":
        from rosbags.rosbag2 import StoragePlugin, Writer
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=self.out.parent))
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        try:
            self._writer = Writer(self._tmpdir / self.out.name, version=Writer.VERSION_LATEST, storage_plugin=plugin)
            self._writer.open()
        except BaseException:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                self._commit()
            else:
                self._writer.abort()
        finally:
            if self._tmpdir is not None:
                shutil.rmtree(self._tmpdir, ignore_errors=True)
        return False

    def _commit(self) -> None:
        if self.names:
            self._writer.set_custom_data(FRAME_NAMES_KEY, json.dumps({str(k): v for k, v in self.names.items()}))
        self._writer.close()
        new = self._tmpdir / self.out.name
        if self.out.exists():
            if not self.overwrite:
                raise BagError(f"{self.out} appeared while writing; not replacing it")
            trash = self._tmpdir / (self.out.name + ".old")
            os.replace(self.out, trash)
        os.replace(new, self.out)

    # ---------------------------------------------------------------- messages
    def _connection(self, topic: str, msgtype: str):
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._ts)
            self.counts[topic] = 0
        return self._connections[topic]

    def _write(self, topic: str, msgtype: str, stamp_ns: int, msg) -> None:
        conn = self._connection(topic, msgtype)
        self._writer.write(conn, int(stamp_ns), self._ts.serialize_cdr(msg, msgtype))
        self.counts[topic] += 1

    def write_image_message(self, stamp_ns: int, *, encoding: str, width: int, height: int, step: int,
                            data, is_bigendian: int = 0, topic: str | None = None) -> None:
        """An Image with arbitrary fields (any encoding, as a camera driver might send)."""
        T = self._ts.types
        msg = T[IMAGE_TYPE](header=_header(T, stamp_ns, self.camera_frame_id), height=int(height),
                            width=int(width), encoding=encoding, is_bigendian=int(is_bigendian),
                            step=int(step), data=byte_array(data).copy())
        self._write(topic or self.image_topic, IMAGE_TYPE, stamp_ns, msg)

    def write_compressed_message(self, stamp_ns: int, fmt: str, data, topic: str | None = None) -> None:
        """A CompressedImage with arbitrary payload bytes."""
        T = self._ts.types
        msg = T[COMPRESSED_TYPE](header=_header(T, stamp_ns, self.camera_frame_id), format=fmt,
                                 data=byte_array(data).copy())
        self._write(topic or self.image_topic, COMPRESSED_TYPE, stamp_ns, msg)

    def write_image(self, stamp_ns: int, image: np.ndarray, name: str = "") -> None:
        """An 8-bit grey or BGR image in the writer's encoding (raw or compressed)."""
        if self.compressed:
            self.write_compressed_message(stamp_ns, f"{self.encoding}; {self.compressed} compressed {self.encoding}",
                                          encode_compressed(_for_encoding(image, self.encoding), self.compressed))
        else:
            step, data = encode_image(image, self.encoding)
            self.write_image_message(stamp_ns, encoding=self.encoding, width=image.shape[1],
                                     height=image.shape[0], step=step, data=data)
        if name:
            self.names[int(stamp_ns)] = name

    def write_camera_info(self, stamp_ns: int, camera: CameraPose, distortion=(),
                          distortion_model: str = "plumb_bob") -> None:
        T = self._ts.types
        f = camera_info_fields(camera, distortion, distortion_model)
        msg = T[CAMERA_INFO_TYPE](header=_header(T, stamp_ns, self.camera_frame_id), height=f["height"],
                                  width=f["width"], distortion_model=f["distortion_model"], d=f["d"],
                                  k=f["k"], r=f["r"], p=f["p"], binning_x=0, binning_y=0,
                                  roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                                            width=0, do_rectify=False))
        self._write(self.camera_info_topic, CAMERA_INFO_TYPE, stamp_ns, msg)

    def write_ground_truth(self, stamp_ns: int, camera: CameraPose) -> None:
        """The camera's pose in the map (world_from_cam of ``camera``'s world-to-camera pose)."""
        T = self._ts.types
        center, q = world_pose(camera.qvec, camera.tvec)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(center[0]), y=float(center[1]), z=float(center[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])))
        msg = T[POSE_TYPE](header=_header(T, stamp_ns, self.map_frame_id), pose=pose)
        self._write(self.ground_truth_topic, POSE_TYPE, stamp_ns, msg)


def _for_encoding(image: np.ndarray, encoding: str) -> np.ndarray:
    """The image to compress so that it decodes to the pixels of ``encoding`` (BGR for colour codecs)."""
    import cv2
    if encoding == "mono8" and image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


@dataclass
class BagSummary:
    path: Path
    frames: int
    counts: dict[str, int]
    duration_s: float


def write_bag(out, frames: Iterable[tuple[str, np.ndarray]], *, cameras: dict[str, CameraPose] | None = None,
              intrinsics: CameraPose | None = None, ground_truth: bool = True, rate_hz: float = 30.0,
              start_ns: int = DEFAULT_START_NS, storage: str = "mcap", encoding: str = "bgr8",
              compressed: str | None = None, overwrite: bool = False, image_topic: str = IMAGE_TOPIC,
              camera_info_topic: str = CAMERA_INFO_TOPIC, ground_truth_topic: str = GROUND_TRUTH_TOPIC) -> BagSummary:
    """Write ``frames`` ((name, grey or BGR uint8 image) in order) to a rosbag2 at ``out``.

    CameraInfo: from ``cameras[name]`` (a cameras.csv) when given (every frame must be in it),
    else from ``intrinsics`` for every frame (width 0: each frame's own size), else none. Ground truth: ``cameras[name]``'s pose
    when ``cameras`` is given and ``ground_truth`` is true.
    """
    if not rate_hz > 0:
        raise BagError(f"rate must be > 0 Hz, got {rate_hz}")
    n = 0
    stamp = start_ns
    with BagWriter(out, storage=storage, overwrite=overwrite, image_topic=image_topic,
                   camera_info_topic=camera_info_topic, ground_truth_topic=ground_truth_topic,
                   encoding=encoding, compressed=compressed) as w:
        for n, (name, image) in enumerate(frames, start=1):
            stamp = int(start_ns + round((n - 1) * 1e9 / rate_hz))
            cam = None
            if cameras is not None:
                cam = cameras.get(name)
                if cam is None:
                    raise BagError(f"frame {name!r} is not in the cameras file ({len(cameras)} rows)")
            elif intrinsics is not None:
                # intrinsics without an image size (width 0) take each frame's size
                cam = intrinsics if intrinsics.width > 0 else replace(
                    intrinsics, name=name, width=image.shape[1], height=image.shape[0])
            if cam is not None:
                if (cam.width, cam.height) != (image.shape[1], image.shape[0]):
                    raise BagError(f"frame {name!r} is {image.shape[1]}x{image.shape[0]} but its camera says "
                                   f"{cam.width}x{cam.height}")
                w.write_camera_info(stamp, cam)
            w.write_image(stamp, image, name)
            if cameras is not None and ground_truth:
                w.write_ground_truth(stamp, cam)
        if n == 0:
            raise BagError("no frames to write")
        counts = dict(w.counts)
    return BagSummary(Path(out), n, counts, (stamp - start_ns) / 1e9)


# ===================================================================== reading
class BagFrame(NamedTuple):
    stamp_ns: int
    gray: np.ndarray
    camera: CameraPose | None      # intrinsics of the latest CameraInfo (pose fields unused)
    name: str


class GroundTruth(NamedTuple):
    stamp_ns: int
    position: np.ndarray           # camera centre in the map
    qvec: np.ndarray               # world_from_cam (qw, qx, qy, qz)

    def cam_from_world(self) -> tuple[np.ndarray, np.ndarray]:
        """The cameras.csv pose (qvec, tvec) of this ground truth (world_pose is its own inverse)."""
        tvec, qvec = world_pose(self.qvec, self.position)
        return qvec, tvec


def open_bag_reader(path):
    from rosbags.rosbag2 import Reader
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag not found: {path}")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError(f"not a rosbag2 recording (no metadata.yaml in the folder): {path}")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError and others on damaged bags
        what = "its metadata.yaml is not rosbag2 metadata" if "metadata" in str(exc).lower() else str(exc)
        raise BagError(f"cannot open bag {path}: {what}") from None
    return reader


def bag_topics(path) -> dict[str, tuple[str, int]]:
    """{topic: (message type, message count)} of a bag."""
    reader = open_bag_reader(path)
    try:
        return {t: (info.msgtype, info.msgcount) for t, info in reader.topics.items()}
    finally:
        reader.close()


def _describe(topics: dict) -> str:
    return ", ".join(f"{t} ({info.msgtype}, {info.msgcount})" for t, info in sorted(topics.items())) or "none"


def _frame_names(path: Path) -> dict[int, str]:
    import yaml
    meta = path / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
        raw = (info.get("custom_data") or {}).get(FRAME_NAMES_KEY)
        return {int(k): str(v) for k, v in json.loads(raw).items()} if raw else {}
    except (ValueError, TypeError, AttributeError, yaml.YAMLError):
        log.warning("%s: ignoring unreadable frame names in metadata.yaml", path)
        return {}


def _pick_image_topic(topics: dict, topic: str | None, path: Path) -> str:
    image_topics = [t for t, i in topics.items() if i.msgtype in (IMAGE_TYPE, COMPRESSED_TYPE)]
    if topic is not None:
        if topic not in topics:
            raise BagError(f"bag {path} has no topic {topic}; its topics: {_describe(topics)}")
        if topics[topic].msgtype not in (IMAGE_TYPE, COMPRESSED_TYPE):
            raise BagError(f"topic {topic} in {path} is {topics[topic].msgtype}, not an image topic; "
                           f"image topics: {', '.join(sorted(image_topics)) or 'none'}")
        return topic
    for preferred in (IMAGE_TOPIC, IMAGE_TOPIC + "/compressed"):
        if preferred in image_topics:
            return preferred
    if len(image_topics) == 1:
        return image_topics[0]
    if not image_topics:
        raise BagError(f"bag {path} has no image topic; its topics: {_describe(topics)}")
    raise BagError(f"bag {path} has several image topics, choose one with --topic: {', '.join(sorted(image_topics))}")


def _pick_info_topic(topics: dict, image_topic: str, info_topic: str | None) -> str | None:
    if info_topic is not None:
        return info_topic if info_topic in topics else None
    infos = sorted(t for t, i in topics.items() if i.msgtype == CAMERA_INFO_TYPE)
    base = image_topic[:-len("/compressed")] if image_topic.endswith("/compressed") else image_topic
    sibling = base.rsplit("/", 1)[0] + "/camera_info"
    if sibling in infos:
        return sibling
    return infos[0] if len(infos) == 1 else None


class BagImage(NamedTuple):
    """A decoded image of a bag, before intake: the latest CameraInfo's intrinsics (None before the first)."""
    stamp_ns: int
    gray: np.ndarray
    intrinsics: Intrinsics | None
    name: str


def iter_bag_images(path, topic: str | None = None, *, camera_info_topic: str | None = None,
                    on_skip: Callable[[int, str], None] | None = None) -> Iterator[BagImage]:
    """The decoded images of a bag's image topic in stamp order, each with the intrinsics of the
    latest usable CameraInfo before it (raw: neither undistorted nor size-checked; that is
    :class:`~egoreg_ros.io.intake.FrameIntake`'s job). Topic choice and skipping as
    :func:`iter_bag_frames`."""
    path = Path(path)
    reader = open_bag_reader(path)
    try:
        topics = reader.topics
        image_topic = _pick_image_topic(topics, topic, path)
        info_topic = _pick_info_topic(topics, image_topic, camera_info_topic)
        names = _frame_names(path)
        ts = jazzy_typestore()
        wanted = [c for c in reader.connections if c.topic in (image_topic, info_topic)]
        intr: Intrinsics | None = None
        index = 0
        for conn, _, raw in reader.messages(connections=wanted):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            stamp = stamp_to_ns(msg.header.stamp)
            if conn.topic == info_topic:
                try:
                    intr = intrinsics_from_msg(msg)
                except CameraInfoError as exc:
                    log.warning("%s: ignoring CameraInfo at %d ns: %s", path.name, stamp, exc)
                continue
            name = names.get(stamp, f"frame_{index:06d}")
            index += 1
            try:
                gray = gray_from_image_msg(msg) if conn.msgtype == IMAGE_TYPE else gray_from_compressed_msg(msg)
            except ImageDecodeError as exc:
                _skip(path, image_topic, on_skip, stamp, str(exc))
                continue
            yield BagImage(stamp, gray, intr, name)
    finally:
        reader.close()


def _skip(path: Path, image_topic: str | None, on_skip, stamp: int, reason: str) -> None:
    log.warning("%s: skipping frame at %d ns on %s: %s", path.name, stamp, image_topic or "the image topic", reason)
    if on_skip is not None:
        on_skip(stamp, reason)


def iter_bag_frames(path, topic: str | None = None, *, camera_info_topic: str | None = None,
                    undistort: bool = True, on_skip: Callable[[int, str], None] | None = None,
                    intake: FrameIntake | None = None) -> Iterator[BagFrame]:
    """The frames of a bag's image topic in stamp order, as :class:`BagFrame` (stamp_ns, gray, camera, name).

    ``topic`` defaults to /camera/image_raw (or its /compressed), else the bag's only image
    topic; a bag without it raises :class:`BagError` listing the topics it has. The camera is
    the latest CameraInfo's intrinsics on ``camera_info_topic`` (default: the image topic's
    sibling ``camera_info``, or the bag's only CameraInfo topic), None before the first one;
    intake (undistortion, the size check) is the node's :class:`~egoreg_ros.io.intake.FrameIntake`
    (``intake``: your own, e.g. with fixed intrinsics). Frames that cannot be decoded or do not
    fit their intrinsics are skipped: logged, and passed to ``on_skip(stamp_ns, reason)``.
    """
    path = Path(path)
    if intake is None:
        intake = FrameIntake(undistort=undistort, warn=lambda key, text: log.warning("%s: %s", path.name, text))
    for im in iter_bag_images(path, topic, camera_info_topic=camera_info_topic, on_skip=on_skip):
        if im.intrinsics is not None:
            intake.camera_info(im.intrinsics)
        got = intake.take(im.gray, im.name)
        if got.status == SKIPPED:
            _skip(path, topic, on_skip, im.stamp_ns, got.reason)
            continue
        yield BagFrame(im.stamp_ns, got.gray if got.ok else im.gray, got.camera if got.ok else None, im.name)


def iter_bag_ground_truth(path, topic: str = GROUND_TRUTH_TOPIC) -> Iterator[GroundTruth]:
    """The ground-truth camera poses (PoseStamped, world_from_cam) of a bag in stamp order."""
    path = Path(path)
    reader = open_bag_reader(path)
    try:
        topics = reader.topics
        if topic not in topics:
            raise BagError(f"bag {path} has no topic {topic}; its topics: {_describe(topics)}")
        ts = jazzy_typestore()
        for conn, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == topic]):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            p, q = msg.pose.position, msg.pose.orientation
            yield GroundTruth(stamp_to_ns(msg.header.stamp), np.array([p.x, p.y, p.z]),
                              np.array([q.w, q.x, q.y, q.z]))
    finally:
        reader.close()


def bag_frames(path, topic: str | None = None) -> Iterator[Frame]:
    """A rosbag2's image topic, each frame with its latest CameraInfo (``camera_info``, raw: the
    registration's :class:`~egoreg_ros.io.intake.FrameIntake` undistorts and size-checks);
    undecodable messages come out as frames with an error. A path that is not a bag is a
    BagError at the call, before anything is written."""
    open_bag_reader(path).close()
    return _bag_frames(path, topic)


def _bag_frames(path, topic: str | None) -> Iterator[Frame]:
    skipped: list[tuple[int, str]] = []

    def pending():
        while skipped:
            stamp, reason = skipped.pop(0)
            yield Frame(str(stamp), stamp * 1e-9, None, reason)

    for im in iter_bag_images(path, topic, on_skip=lambda stamp, reason: skipped.append((stamp, reason))):
        yield from pending()
        yield Frame(im.name, im.stamp_ns * 1e-9, im.gray, "", camera_info=im.intrinsics)
    yield from pending()

"""Query frame sources for offline registration: an image folder, a video file (a rosbag2's
frames come from :func:`egoreg_ros.io.bag.bag_frames`, which builds on this module: the
import goes one way), and the (name, image) iterators that ``egoreg bag write`` records.

Each source yields :class:`Frame` in order. An unreadable frame is yielded with ``image=None`` and
an ``error`` saying why, so that the caller logs it and writes a row for it instead of
stopping or fabricating anything.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..geometry import CameraPose
from .camera_info import Intrinsics
from .files import InputError
from .images import list_images, read_gray


@dataclass
class Frame:
    name: str
    stamp: float                      # seconds
    image: np.ndarray | None          # 8-bit grey; None when unreadable (see error)
    error: str = ""
    camera: CameraPose | None = None  # intrinsics carried by the source, used as they are
    camera_info: Intrinsics | None = None   # the latest CameraInfo before it (a bag), raw: for the intake


def image_folder_frames(folder, names_file=None, rate_hz: float = 30.0) -> Iterator[Frame]:
    folder = Path(folder)
    names = list_images(folder, names_file)
    for i, n in enumerate(names):
        try:
            img = read_gray(folder / n)
            yield Frame(n, i / rate_hz, img)
        except InputError as exc:
            yield Frame(n, i / rate_hz, None, str(exc))


def video_frames(path, gray: bool = True) -> Iterator[Frame]:
    """The frames of a video file (cv2.VideoCapture), named ``frame_000000``, ... and stamped by
    the video's frame rate; 8-bit grey, or BGR with ``gray=False``. A missing path or a folder
    is an InputError at the call, before anything is written."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"--video wants a video file, {path} is a folder (a folder of images: --images)")
    if not path.is_file():
        raise InputError(f"video not found: {path}")
    return _video_frames(path, gray)


def _video_frames(path: Path, gray: bool) -> Iterator[Frame]:
    import cv2
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"cannot open video (corrupt or unsupported codec): {path}")
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    i = 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if gray and img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            yield Frame(f"frame_{i:06d}", i / fps, img)
            i += 1
    finally:
        cap.release()
    if i == 0:
        raise InputError(f"no frames could be read from {path}")


def frames_from_folder(folder, names: list[str] | None = None, gray: bool = False) -> Iterator[tuple[str, np.ndarray]]:
    """(name, image) for the images of ``folder``: sorted names, or the given list, in order."""
    import cv2
    folder = Path(folder)
    if names is None:
        names = list_images(folder)
    flag = cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR
    for name in names:
        path = folder / name
        if not path.is_file():
            raise InputError(f"image not found: {path}")
        img = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), flag)
        if img is None:
            raise InputError(f"cannot decode image (corrupt or unsupported format): {path}")
        yield name, img


def frames_from_video(path, gray: bool = False) -> Iterator[tuple[str, np.ndarray]]:
    """(``frame_000000``, image), ... for the frames of a video file (:func:`video_frames`)."""
    for fr in video_frames(path, gray=gray):
        yield fr.name, fr.image


def video_rate(path) -> float:
    """The frame rate a video file declares (0 if none)."""
    import cv2
    cap = cv2.VideoCapture(str(path))
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        cap.release()
    return fps if np.isfinite(fps) and fps > 0 else 0.0

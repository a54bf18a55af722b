"""Image decoding and encoding for ROS image messages, with no ROS import.

The one decoder of ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` payloads in the
package: the rosbag2 reader (:mod:`egoreg_ros.io.bag`, messages deserialised by rosbags) and the
node (:mod:`egoreg_ros.ros.node`, rclpy messages) both hand the message's fields to
:func:`decode_image` / :func:`decode_compressed`. :func:`gray_from_image_msg` and
:func:`gray_from_compressed_msg` only unpack a message's attributes, which have the same names
in rclpy and rosbags messages.

Every decoder returns an 8-bit grey image (what registration consumes) or raises
:class:`ImageDecodeError` whose message says why the frame cannot be used.
"""
from __future__ import annotations

import numpy as np

# encoding -> (channels, dtype, cv2 colour conversion to grey or None)
_RAW_ENCODINGS = {
    "mono8": (1, np.uint8, None),
    "8uc1": (1, np.uint8, None),
    "mono16": (1, np.uint16, None),
    "16uc1": (1, np.uint16, None),
    "bgr8": (3, np.uint8, "COLOR_BGR2GRAY"),
    "rgb8": (3, np.uint8, "COLOR_RGB2GRAY"),
    "bgra8": (4, np.uint8, "COLOR_BGRA2GRAY"),
    "rgba8": (4, np.uint8, "COLOR_RGBA2GRAY"),
}
DECODABLE_ENCODINGS = ("mono8", "mono16", "bgr8", "rgb8", "bgra8", "rgba8")   # (+ 8UC1, 16UC1 aliases)
WRITABLE_ENCODINGS = ("mono8", "bgr8", "rgb8")
COMPRESSED_FORMATS = ("jpeg", "png")


class ImageDecodeError(ValueError):
    """A frame that cannot be turned into an 8-bit grey image (the message says why)."""


def decode_image(encoding: str, width: int, height: int, step: int, data,
                 is_bigendian: int = 0) -> np.ndarray:
    """Raw ``sensor_msgs/Image`` payload -> (height, width) uint8 grey image.

    Supports mono8, bgr8, rgb8, bgra8, rgba8 and mono16 (16UC1), the latter scaled to 8 bits
    by its own range (min..max -> 0..255; a constant image gives zeros), since depth or
    high-dynamic-range cameras do not fill the 16 bits. Row padding (``step`` larger than
    width x pixel size) is honoured. Any other encoding raises :class:`ImageDecodeError`.
    """
    import cv2
    enc = (encoding or "").lower()
    if enc not in _RAW_ENCODINGS:
        raise ImageDecodeError(f"unsupported image encoding {encoding!r} (supported: "
                               f"{', '.join(DECODABLE_ENCODINGS)})")
    channels, dtype, conversion = _RAW_ENCODINGS[enc]
    width, height, step = int(width), int(height), int(step)
    if width <= 0 or height <= 0:
        raise ImageDecodeError(f"empty image ({width}x{height})")
    itemsize = np.dtype(dtype).itemsize
    row_bytes = width * channels * itemsize
    if step < row_bytes:
        raise ImageDecodeError(f"step {step} is smaller than a {encoding} row of width {width} "
                               f"({row_bytes} bytes)")
    buf = byte_array(data)
    if buf.size < step * height:
        raise ImageDecodeError(f"truncated image data: {buf.size} bytes for {height} rows of "
                               f"step {step} ({step * height} expected)")
    rows = buf[:step * height].reshape(height, step)[:, :row_bytes]
    if itemsize == 2:
        pix = rows.copy().view(">u2" if is_bigendian else "<u2").reshape(height, width)
        return _scale_to_8bit(pix)
    img = np.ascontiguousarray(rows).reshape(height, width, channels) if channels > 1 \
        else np.ascontiguousarray(rows)
    if conversion is None:
        return img
    return cv2.cvtColor(img, getattr(cv2, conversion))


def byte_array(data) -> np.ndarray:
    """bytes, array.array('B') (rclpy), a uint8 ndarray (rosbags) or a list -> flat uint8 view."""
    if isinstance(data, (np.ndarray, list, tuple)):
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    return np.frombuffer(data, dtype=np.uint8)


def _scale_to_8bit(pix: np.ndarray) -> np.ndarray:
    lo, hi = int(pix.min()), int(pix.max())
    if hi == lo:
        return np.zeros(pix.shape, dtype=np.uint8)
    scaled = (pix.astype(np.float32) - lo) * (255.0 / (hi - lo))
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def decode_compressed(fmt: str, data) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` payload (jpeg, png, ...) -> uint8 grey image.

    ``fmt`` is only used in the error message: OpenCV recognises the codec from the bytes,
    which also covers image_transport's ``"bgr8; jpeg compressed bgr8"`` style formats.
    """
    import cv2
    buf = byte_array(data)
    if buf.size == 0:
        raise ImageDecodeError(f"empty compressed image (format {fmt!r})")
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    if img is None or img.size == 0:
        raise ImageDecodeError(f"cannot decode compressed image (format {fmt!r}, {buf.size} bytes): "
                               f"corrupt or unsupported")
    return img


def gray_from_image_msg(msg) -> np.ndarray:
    """A ``sensor_msgs/Image`` (rclpy or rosbags) -> uint8 grey image."""
    return decode_image(msg.encoding, msg.width, msg.height, msg.step, msg.data,
                        getattr(msg, "is_bigendian", 0))


def gray_from_compressed_msg(msg) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (rclpy or rosbags) -> uint8 grey image."""
    return decode_compressed(msg.format, msg.data)


# ------------------------------------------------------------------ encoding (bag writing)
def encode_image(img: np.ndarray, encoding: str) -> tuple[int, np.ndarray]:
    """An 8-bit grey or BGR image (as OpenCV reads it) -> (step, flat uint8 data) in ``encoding``.

    ``encoding`` is one of mono8, bgr8, rgb8 (:data:`WRITABLE_ENCODINGS`); rows are unpadded.
    """
    import cv2
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit image, got {img.dtype}")
    if encoding not in WRITABLE_ENCODINGS:
        raise ValueError(f"cannot write encoding {encoding!r}; choose from {', '.join(WRITABLE_ENCODINGS)}")
    is_gray = img.ndim == 2 or img.shape[2] == 1
    if encoding == "mono8":
        out = img.reshape(img.shape[:2]) if is_gray else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    else:
        bgr = cv2.cvtColor(img.reshape(img.shape[:2]), cv2.COLOR_GRAY2BGR) if is_gray else img
        out = bgr if encoding == "bgr8" else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    out = np.ascontiguousarray(out)
    step = out.shape[1] * (1 if out.ndim == 2 else out.shape[2])
    return step, out.reshape(-1)


def encode_compressed(img: np.ndarray, fmt: str, jpeg_quality: int = 90) -> np.ndarray:
    """An 8-bit grey or BGR image -> jpeg or png bytes (as a flat uint8 array)."""
    import cv2
    if fmt not in COMPRESSED_FORMATS:
        raise ValueError(f"cannot write compressed format {fmt!r}; choose from {', '.join(COMPRESSED_FORMATS)}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpeg" else []
    ok, buf = cv2.imencode("." + ("jpg" if fmt == "jpeg" else "png"), np.asarray(img), params)
    if not ok:
        raise ValueError(f"OpenCV could not encode the image as {fmt}")
    return buf.reshape(-1)

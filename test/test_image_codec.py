"""The shared ROS image decoder: every encoding against an independent conversion."""
from __future__ import annotations

import array

import cv2
import numpy as np
import pytest

from egoreg_ros.io.image_codec import (ImageDecodeError, decode_compressed, decode_image, encode_compressed,
    encode_image, gray_from_image_msg)

RNG = np.random.default_rng(3)
BGR = RNG.integers(0, 256, (7, 11, 3), dtype=np.uint8)


def _luma(bgr):
    """ITU-R BT.601 luma by hand (OpenCV's cvtColor coefficients), rounded."""
    b, g, r = (bgr[..., i].astype(np.float64) for i in range(3))
    return np.rint(0.299 * r + 0.587 * g + 0.114 * b)


@pytest.mark.parametrize("encoding,pixels", [
    ("bgr8", BGR), ("rgb8", BGR[..., ::-1]),
    ("bgra8", np.dstack([BGR, np.full(BGR.shape[:2], 7, np.uint8)])),
    ("rgba8", np.dstack([BGR[..., ::-1], np.full(BGR.shape[:2], 200, np.uint8)])),
])
def test_colour_encodings_decode_to_luma(encoding, pixels):
    h, w, c = pixels.shape
    gray = decode_image(encoding, w, h, w * c, pixels.tobytes())
    assert gray.shape == (h, w) and gray.dtype == np.uint8
    assert np.abs(gray.astype(int) - _luma(BGR)).max() <= 1


def test_mono8_with_row_padding_and_rclpy_array_data():
    img = RNG.integers(0, 256, (5, 6), dtype=np.uint8)
    padded = np.zeros((5, 8), np.uint8)
    padded[:, :6] = img
    padded[:, 6:] = 255                       # padding bytes must not leak into the image
    out = decode_image("mono8", 6, 5, 8, array.array("B", padded.tobytes()))
    np.testing.assert_array_equal(out, img)


def test_mono16_is_scaled_by_its_range_in_both_byte_orders():
    pix = np.array([[1000, 1500], [2000, 3000]], dtype=np.uint16)
    expected = np.rint((pix - 1000) * 255.0 / 2000).astype(np.uint8)   # 0, 64, 128, 255
    little = decode_image("mono16", 2, 2, 4, pix.astype("<u2").tobytes(), is_bigendian=0)
    big = decode_image("16UC1", 2, 2, 4, pix.astype(">u2").tobytes(), is_bigendian=1)
    np.testing.assert_array_equal(little, expected)
    np.testing.assert_array_equal(big, expected)
    assert decode_image("mono16", 2, 1, 4, np.full(2, 7, "<u2").tobytes()).max() == 0


@pytest.mark.parametrize("encoding", ["yuv422", "32FC1", "bayer_rggb8", ""])
def test_unknown_encodings_raise_a_clear_error(encoding):
    with pytest.raises(ImageDecodeError, match="unsupported image encoding"):
        decode_image(encoding, 4, 4, 16, bytes(64))


def test_truncated_and_inconsistent_messages_raise():
    with pytest.raises(ImageDecodeError, match="truncated"):
        decode_image("bgr8", 4, 4, 12, bytes(40))
    with pytest.raises(ImageDecodeError, match="step"):
        decode_image("bgr8", 4, 4, 8, bytes(64))
    with pytest.raises(ImageDecodeError, match="empty"):
        decode_image("mono8", 0, 4, 0, b"")


def test_compressed_round_trip_and_corrupt_payloads():
    img = cv2.GaussianBlur(RNG.integers(0, 256, (40, 50), dtype=np.uint8), (5, 5), 2)
    png = encode_compressed(img, "png")
    np.testing.assert_array_equal(decode_compressed("png", png.tobytes()), img)   # lossless
    jpg = encode_compressed(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), "jpeg", jpeg_quality=95)
    assert np.abs(decode_compressed("bgr8; jpeg compressed bgr8", jpg).astype(int) - img).mean() < 3
    with pytest.raises(ImageDecodeError, match="cannot decode"):
        decode_compressed("jpeg", jpg[: len(jpg) // 8].tobytes()[:20] + b"garbage")
    with pytest.raises(ImageDecodeError, match="empty"):
        decode_compressed("jpeg", b"")


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "rgb8"])
def test_encode_then_decode_gives_the_grey_image(encoding):
    step, data = encode_image(BGR, encoding)
    assert step == BGR.shape[1] * (1 if encoding == "mono8" else 3)
    if encoding == "rgb8":
        np.testing.assert_array_equal(data.reshape(BGR.shape), BGR[..., ::-1])

    class Msg:  # attribute names of sensor_msgs/Image
        pass
    m = Msg()
    m.encoding, m.width, m.height, m.step, m.data, m.is_bigendian = encoding, BGR.shape[1], BGR.shape[0], step, data, 0
    np.testing.assert_array_equal(gray_from_image_msg(m), cv2.cvtColor(BGR, cv2.COLOR_BGR2GRAY))

"""Images on disk: reading with clear errors, folders of images and ``--list`` files of names."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .files import InputError

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def read_gray(path) -> np.ndarray:
    """Read an image as 8-bit grey; raise InputError if missing, empty or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image not found: {path}")
    return decode_gray(np.fromfile(str(path), dtype=np.uint8), path)


def decode_gray(data, where) -> np.ndarray:
    """Encoded image bytes (a file's content) -> 8-bit grey; InputError (naming ``where``) if
    empty or corrupt. ``read_gray`` and the map build's extraction tasks decode through it."""
    import cv2
    data = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else data
    if data.size == 0:
        raise InputError(f"image file is empty: {where}")
    try:
        img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    except cv2.error as exc:   # e.g. a header claiming 100000x100000 pixels (OpenCV's size limit)
        reason = "image too large" if "MAX_IMAGE_PIXELS" in str(exc) else "cannot decode image"
        raise InputError(f"{reason} (its header may be corrupt): {where}") from None
    if img is None or img.size == 0:
        raise InputError(f"cannot decode image (corrupt or unsupported format): {where}")
    return img


def list_images(folder, names_file=None) -> list[str]:
    """Sorted image file names in ``folder``, or the names listed in ``names_file`` (one per line)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"image folder not found: {folder}")
    if names_file is not None:
        names = read_names_file(names_file)
        missing = [n for n in names if not (folder / n).is_file()]
        if missing:
            raise InputError(f"{len(missing)} listed image(s) not in {folder}: {', '.join(missing[:5])}")
    else:
        names = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not names:
        raise InputError(f"no image names in the list {names_file}" if names_file is not None
                         else f"no images in {folder}")
    return names


def read_names_file(path) -> list[str]:
    """The image names of a ``--list`` file: one per line; blank lines and ``#`` comments skipped."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"list file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"not a list of image names (binary or not UTF-8 text): {path}") from None
    if "\x00" in text:
        raise InputError(f"not a list of image names (binary): {path}")
    return [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]

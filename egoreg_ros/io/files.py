"""Small I/O helpers: atomic writes, image reading with clear errors, image lists."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


class InputError(ValueError):
    """Bad user input (missing file, unreadable image, empty folder...): reported, not a traceback."""


def atomic_write_text(path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_gray(path) -> np.ndarray:
    """Read an image as 8-bit grey; raise InputError if missing, empty or corrupt."""
    import cv2
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image not found: {path}")
    data = np.fromfile(str(path), dtype=np.uint8)
    if data.size == 0:
        raise InputError(f"image file is empty: {path}")
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if img is None or img.size == 0:
        raise InputError(f"cannot decode image (corrupt or unsupported format): {path}")
    return img


def list_images(folder, names_file=None) -> list[str]:
    """Sorted image file names in ``folder``, or the names listed in ``names_file`` (one per line)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"image folder not found: {folder}")
    if names_file is not None:
        names_file = Path(names_file)
        if not names_file.is_file():
            raise InputError(f"list file not found: {names_file}")
        names = [ln.strip() for ln in names_file.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
        missing = [n for n in names if not (folder / n).is_file()]
        if missing:
            raise InputError(f"{len(missing)} listed image(s) not in {folder}: {', '.join(missing[:5])}")
    else:
        names = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not names:
        raise InputError(f"no images in {folder}")
    return names

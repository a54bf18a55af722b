"""cameras.csv: the camera file shared by the data sets, the maps and poses.csv.

Columns: ``name,width,height,fx,fy,cx,cy,qw,qx,qy,qz,tx,ty,tz``: pinhole intrinsics in the
OpenCV pixel convention (centre of the first pixel at (0, 0)) and the world-to-camera pose
``x_cam = R(q) x_world + t`` (:class:`~egoreg_ros.geometry.CameraPose`).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..geometry import CameraPose
from .files import atomic_write_text

CAMERA_COLUMNS = ["name", "width", "height", "fx", "fy", "cx", "cy",
                  "qw", "qx", "qy", "qz", "tx", "ty", "tz"]


class CamerasFileError(ValueError):
    """A cameras.csv / poses.csv that cannot be read."""


def _parse_row(row: dict, path: Path, line: int) -> CameraPose:
    try:
        return CameraPose(
            name=row["name"], width=int(float(row["width"])), height=int(float(row["height"])),
            fx=float(row["fx"]), fy=float(row["fy"]), cx=float(row["cx"]), cy=float(row["cy"]),
            qvec=np.array([float(row[k]) for k in ("qw", "qx", "qy", "qz")]),
            tvec=np.array([float(row[k]) for k in ("tx", "ty", "tz")]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CamerasFileError(f"{path}:{line}: cannot read camera row ({exc!s})") from None


def read_cameras_csv(path) -> dict[str, CameraPose]:
    """Read a cameras.csv (or the leading columns of a poses.csv) keyed by image name."""
    path = Path(path)
    if not path.is_file():
        raise CamerasFileError(f"cameras file not found: {path}")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in CAMERA_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise CamerasFileError(f"{path}: missing columns {missing}; expected {','.join(CAMERA_COLUMNS)}")
        cams = {}
        for i, row in enumerate(reader, start=2):
            cams[row["name"]] = _parse_row(row, path, i)
    return cams


def write_cameras_csv(path, cameras) -> None:
    """Write cameras (iterable of CameraPose) atomically."""
    lines = [",".join(CAMERA_COLUMNS)]
    for c in cameras:
        lines.append(",".join(_fmt(v) for v in c.row()))
    atomic_write_text(path, "\n".join(lines) + "\n")


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, int):
        return str(v)
    return repr(float(v))

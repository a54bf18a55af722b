"""cameras.csv: the camera file shared by the data sets, the maps and poses.csv.

Columns: ``name,width,height,fx,fy,cx,cy,qw,qx,qy,qz,tx,ty,tz``: pinhole intrinsics in the
OpenCV pixel convention (centre of the first pixel at (0, 0)) and the world-to-camera pose
``x_cam = R(q) x_world + t`` (:class:`~egoreg_ros.geometry.CameraPose`).

Validated on read, here and only here (every command reads cameras through
:func:`read_cameras_csv`): each value finite, width and height positive, focal lengths
positive, the principal point inside the image (-0.5 <= cx <= width - 0.5, likewise cy), a
non-zero quaternion, every name once. Each of these, left through, gave a wrong pose reported
``ok`` or a hang (a negative focal: 28 m off; fx/fy swapped with cx/cy: 11-24 m off; a name
listed twice, the last row winning: 2.85 m off; NaN fx: COLMAP mapping hung). A header-only
file reads as no cameras (the commands then report the frames it has no intrinsics for); a
binary or undecodable file is a :class:`CamerasFileError`.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..geometry import CameraPose
from .files import atomic_write_text, read_csv_file

CAMERA_COLUMNS = ["name", "width", "height", "fx", "fy", "cx", "cy",
                  "qw", "qx", "qy", "qz", "tx", "ty", "tz"]


class CamerasFileError(ValueError):
    """A cameras.csv / poses.csv that cannot be read."""


def _parse_row(row: dict, path: Path, line: int) -> CameraPose:
    try:
        values = {k: float(row[k]) for k in CAMERA_COLUMNS[1:]}
    except (KeyError, TypeError, ValueError) as exc:
        raise CamerasFileError(f"{path}:{line}: cannot read camera row ({exc!s})") from None
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise CamerasFileError(f"{path}:{line}: {', '.join(bad)} not a finite number")
    name = (row.get("name") or "").strip()
    if not name:
        raise CamerasFileError(f"{path}:{line}: empty name")
    w, h = values["width"], values["height"]
    if w != int(w) or h != int(h) or w < 1 or h < 1:
        raise CamerasFileError(f"{path}:{line}: width and height must be positive integers, got {w:g}x{h:g}")
    if values["fx"] <= 0 or values["fy"] <= 0:
        raise CamerasFileError(f"{path}:{line}: focal lengths must be positive, got fx={values['fx']:g} "
                               f"fy={values['fy']:g}")
    cx, cy = values["cx"], values["cy"]
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        raise CamerasFileError(f"{path}:{line}: principal point ({cx:g}, {cy:g}) outside the {w:g}x{h:g} image "
                               f"(columns are {','.join(CAMERA_COLUMNS[1:7])})")
    q = np.array([values[k] for k in ("qw", "qx", "qy", "qz")])
    if not np.linalg.norm(q) > 1e-9:
        raise CamerasFileError(f"{path}:{line}: the quaternion (qw, qx, qy, qz) is zero")
    return CameraPose(name=name, width=int(w), height=int(h), fx=values["fx"], fy=values["fy"], cx=cx, cy=cy,
                      qvec=q, tvec=np.array([values[k] for k in ("tx", "ty", "tz")]))


def read_cameras_csv(path) -> dict[str, CameraPose]:
    """Read and validate a cameras.csv (or the leading columns of a poses.csv) keyed by image
    name; raises CamerasFileError with the file and line of the first bad row."""
    return read_csv_file(path, "cameras", _read_cameras, CamerasFileError)


def _read_cameras(path: Path) -> dict[str, CameraPose]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        missing = [c for c in CAMERA_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise CamerasFileError(f"{path}: not a cameras file: missing columns {missing}; expected "
                                   f"{','.join(CAMERA_COLUMNS)}")
        cams: dict[str, CameraPose] = {}
        first_line: dict[str, int] = {}
        for row in reader:
            line = reader.line_num
            cam = _parse_row(row, path, line)
            if cam.name in cams:
                raise CamerasFileError(f"{path}:{line}: {cam.name!r} is listed twice (first on line "
                                       f"{first_line[cam.name]})")
            cams[cam.name], first_line[cam.name] = cam, line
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

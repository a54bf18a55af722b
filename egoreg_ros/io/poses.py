"""poses.csv: the registration log.

Columns: the cameras.csv columns (``name,width,height,fx,fy,cx,cy,qw,qx,qy,qz,tx,ty,tz``,
world-to-camera, OpenCV pixel convention), then ``inliers``, ``time_s``, the 6x6 covariance
``cov_0_0 .. cov_5_5`` (row-major, of cam_from_world as pycolmap returns it: rotation
tangent (rad) first, then translation; for unit keypoint noise), then ``matches`` and
``status`` (``ok``, ``failed: <why>``, ``pruned: <why>``, ``skipped: <why>``, and with
``--track`` ``gated: <why>``, ``lost: <why>``), then ``source``: where the row's pose comes from
(``registered``, ``tracked``; ``gated``, ``lost``, ``pruned`` for rows without a pose; see
:mod:`egoreg_ros.continuous`). Files written before the ``source`` column read as before.
A frame that does not register has its pose and covariance cells empty: never a
fabricated pose. Rows are flushed (and fsynced) as they are written, so an interrupted
run keeps every pose already computed. A row is written whole or not at all: when a write
fails (disk full), the file is cut back to the rows before it and the error reported. The
reader skips, with a warning, a row whose number of cells is not the header's (a row cut
short by a crash, or an older writer's) and refuses a file whose cells do not parse.
"""
from __future__ import annotations

import csv
import io
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cameras import CAMERA_COLUMNS, CamerasFileError
from ..geometry import CameraPose
from .files import InputError, read_csv_file

COV_COLUMNS = [f"cov_{i}_{j}" for i in range(6) for j in range(6)]
POSE_COLUMNS = CAMERA_COLUMNS + ["inliers", "time_s"] + COV_COLUMNS + ["matches", "status", "source"]
SOURCES = ("registered", "tracked", "gated", "lost", "pruned")

log = logging.getLogger(__name__)


@dataclass
class PoseRow:
    name: str
    camera: CameraPose | None      # intrinsics (+ pose if registered)
    registered: bool
    inliers: int = 0
    time_s: float = 0.0
    covariance: np.ndarray | None = None
    matches: int = 0
    status: str = ""
    source: str = ""               # SOURCES; empty: derived from registered/status when written


def row_source(row: "PoseRow") -> str:
    """The row's source: its own, else ``registered`` for a pose, ``pruned`` or ``lost``."""
    if row.source:
        return row.source
    if row.registered:
        return "registered"
    return "pruned" if row.status.startswith("pruned") else "lost"


class PoseLogWriter:
    """Append rows to poses.csv as they are produced, each whole or not at all."""

    def __init__(self, path, overwrite: bool = False):
        self.path = Path(path)
        if self.path.is_dir():
            raise InputError(f"{self.path} is a folder: give the output file's name (e.g. {self.path / 'poses.csv'})")
        if self.path.exists() and not overwrite:
            raise InputError(f"{self.path} exists (use --overwrite to replace it)")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "wb")
        except OSError as exc:
            raise InputError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self.rows = 0
        self._append(self._line(POSE_COLUMNS))

    @staticmethod
    def _line(cells) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(cells)
        return buf.getvalue().encode()

    def _append(self, data: bytes) -> None:
        """Write ``data`` and fsync; on failure cut the file back to where it was, then raise."""
        start = self._f.tell()
        try:
            self._f.write(data)
            self._f.flush()
            os.fsync(self._f.fileno())
        except OSError as exc:
            try:
                self._f.seek(start)
                self._f.truncate(start)
                self._f.flush()
            except OSError:
                pass
            raise InputError(f"cannot write {self.path} ({exc.strerror or exc}); it keeps the {self.rows} "
                             f"row(s) written before") from None

    def write(self, row: PoseRow) -> None:
        c = row.camera
        intr = [c.width, c.height, c.fx, c.fy, c.cx, c.cy] if c is not None else [""] * 6
        pose = [*map(float, c.qvec), *map(float, c.tvec)] if (row.registered and c is not None) else [""] * 7
        cov = ([repr(float(v)) for v in np.asarray(row.covariance).ravel()]
               if row.registered and row.covariance is not None else [""] * 36)
        status = row.status or ("ok" if row.registered else "failed")
        self._append(self._line([row.name, *intr, *[repr(v) if isinstance(v, float) else v for v in pose],
                                 int(row.inliers), f"{row.time_s:.4f}", *cov, int(row.matches), status,
                                 row_source(row)]))
        self.rows += 1

    def close(self) -> None:
        if not self._f.closed:
            try:
                self._f.close()
            except OSError:
                pass   # every row was fsynced as written

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_poses_csv(path) -> dict[str, PoseRow]:
    """Read a poses.csv; a row is registered when its pose cells are filled (and its status,
    if the column exists, is ok)."""
    return read_csv_file(path, "poses", _read_poses, CamerasFileError)


def _read_poses(path: Path) -> dict[str, PoseRow]:
    out: dict[str, PoseRow] = {}
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.DictReader(f)
        if not r.fieldnames or "name" not in r.fieldnames:
            raise CamerasFileError(f"{path}: not a poses/cameras CSV (no 'name' column)")
        missing = [c for c in ("qw", "qx", "qy", "qz", "tx", "ty", "tz") if c not in r.fieldnames]
        if missing:
            raise CamerasFileError(f"{path}: missing columns {missing}")
        for row in r:
            line = r.line_num
            if None in row or None in row.values():     # more or fewer cells than the header
                cells = sum(v is not None for k, v in row.items() if k is not None) + len(row.get(None) or [])
                log.warning("%s:%d: skipping a malformed row (%d cells, the header has %d)", path, line, cells,
                            len(r.fieldnames))
                continue
            try:
                registered = all((row.get(k) or "").strip() for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz"))
                if "status" in row and row["status"] is not None and row["status"].strip():
                    registered = registered and row["status"].strip() == "ok"
                cam = None
                if registered:
                    g = lambda k, d=0.0: float(row[k]) if (row.get(k) or "").strip() else d  # noqa: E731
                    cam = CameraPose(row["name"], int(g("width")), int(g("height")), g("fx"), g("fy"),
                                     g("cx"), g("cy"), np.array([g(k) for k in ("qw", "qx", "qy", "qz")]),
                                     np.array([g(k) for k in ("tx", "ty", "tz")]))
                cov = None
                if registered and all((row.get(k) or "").strip() for k in COV_COLUMNS):
                    cov = np.array([float(row[k]) for k in COV_COLUMNS]).reshape(6, 6)
                out[row["name"]] = PoseRow(row["name"], cam, registered,
                                           int(float(row.get("inliers") or 0)), float(row.get("time_s") or 0),
                                           cov, int(float(row.get("matches") or 0)), (row.get("status") or "").strip(),
                                           (row.get("source") or "").strip())
            except (TypeError, ValueError) as exc:
                raise CamerasFileError(f"{path}:{line}: cannot read row ({exc})") from None
    return out

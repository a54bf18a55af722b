"""On-disk format of a localization map, and the reader the registration uses.

A map is a folder::

    MAP/
      manifest.json            format name + version, parameters, statistics, alignment,
                               sha256 and size of every other file
      reconstruction/          the COLMAP model (cameras/images/points3D ... .bin)
      cameras.csv              database images: intrinsics + pose (cameras.csv format,
                               OpenCV pixel convention, in the map's (aligned) frame)
      points3D.npz             ids (P,), xyz (P, 3) float64, track_length (P,)
      features/<kind>.npz      per database image, concatenated: keypoints, scales,
                               orientations, descriptors (float16), scores, point3D_ids
                               (int64, -1 = none), with names and offsets (n+1,)
      features/<kind>.extras.npz  optional per-keypoint arrays precomputed for matchers
                               (e.g. the paper's context descriptors), same offsets
      retrieval/<kind>.npz     visual vocabulary + tf-idf inverted file (retrieval.py)

The writer builds the folder under a temporary name beside the target and renames it into
place, so a failed build never leaves a half map, and an existing map is replaced only
once the new one is complete. The reader checks the manifest's format and version and every
file's checksum and says what is wrong with an old, partial or damaged map (an array file that
does not load, even with a checksum that matches, is a damaged map too).

A build killed (kill -9) leaves its ``.MAP.building-PID-*`` folder, and one killed between the
two renames of the commit leaves ``.MAP.old-PID`` with no MAP: the next build of MAP, or the
next reader of MAP, removes the leftovers of dead processes and renames the old map back into
place (:func:`recover_leftovers`).
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..geometry import CameraPose
from ..io.cameras import read_cameras_csv, write_cameras_csv
from ..features.base import Features
from ..matchers.base import DbImage

log = logging.getLogger(__name__)

MAP_FORMAT = "egoreg_ros-map"
MAP_FORMAT_VERSION = 1
MANIFEST = "manifest.json"


class MapError(Exception):
    """A map that is missing, partial, damaged or of another format version."""


# ---------------------------------------------------------------- leftovers of killed builds
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _leftover_pid(p: Path, tag: str) -> int | None:
    """The pid in ``.NAME.<tag>-PID[-...]``; None if the name carries none (an older build)."""
    rest = p.name.split(f".{tag}-", 1)[1]
    head = rest.split("-", 1)[0]
    return int(head) if head.isdigit() else None


def recover_leftovers(out) -> None:
    """Remove the ``.building`` folders of dead builds of ``out``; if ``out`` is missing but a
    dead build left ``.NAME.old-PID`` (killed between its two renames), rename it back."""
    out = Path(out)
    parent = out.parent
    if not parent.is_dir():
        return
    dead = lambda p, tag: (lambda pid: pid is None or not _pid_alive(pid))(_leftover_pid(p, tag))  # noqa: E731
    olds = sorted((p for p in parent.glob(f".{out.name}.old-*") if p.is_dir() and dead(p, "old")),
                  key=lambda p: p.stat().st_mtime)
    if olds and not out.exists():
        log.warning("%s: restoring the previous map from %s (a build was interrupted while replacing it)",
                    out, olds[-1].name)
        os.replace(olds.pop(), out)
    for p in olds + [p for p in parent.glob(f".{out.name}.building-*") if p.is_dir() and dead(p, "building")]:
        log.warning("removing %s, left by an interrupted map build", p)
        shutil.rmtree(p, ignore_errors=True)


def _load_npz(path: Path, map_path: Path) -> dict:
    """Every array of an .npz of the map; a file that does not load is a damaged map."""
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise MapError(f"{map_path}: damaged map, {path.relative_to(map_path)} does not load "
                       f"({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------- writing
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def features_to_arrays(names: list[str], feats: list[Features], point3D_ids: list[np.ndarray]) -> dict:
    """Concatenate per-image Features (same kind) into the features/<kind>.npz layout."""
    offsets = np.zeros(len(feats) + 1, np.int64)
    offsets[1:] = np.cumsum([len(f) for f in feats])
    dim = feats[0].descriptors.shape[1] if feats else 0
    cat = (lambda attr, shape, dt: np.concatenate([getattr(f, attr).reshape(shape) for f in feats]).astype(dt)
           if feats else np.zeros((0,) + shape[1:], dt))
    return {
        "names": np.asarray(names),
        "offsets": offsets,
        "image_sizes": np.asarray([f.image_size for f in feats], np.int64).reshape(-1, 2),
        "keypoints": cat("keypoints", (-1, 2), np.float32),
        "scales": cat("scales", (-1,), np.float32),
        "orientations": cat("orientations", (-1,), np.float32),
        "descriptors": cat("descriptors", (-1, dim), np.float16),
        "scores": cat("scores", (-1,), np.float32),
        "point3D_ids": (np.concatenate([np.asarray(p, np.int64) for p in point3D_ids])
                        if point3D_ids else np.zeros(0, np.int64)),
    }


class MapWriter:
    """Write a map into a temporary folder; ``commit()`` renames it into place.

    Use as a context manager: if the block raises, the temporary folder is removed and any
    existing map at ``out`` is left untouched.
    """

    def __init__(self, out, overwrite: bool = False):
        self.out = Path(out)
        recover_leftovers(self.out)
        if self.out.exists() and not overwrite:
            raise MapError(f"{self.out} already exists (use --overwrite to replace it)")
        if self.out.exists() and not self.out.is_dir():
            raise MapError(f"{self.out} is a file, not a map folder: give another --out")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.building-{os.getpid()}-",
                                             dir=self.out.parent))
        except OSError as exc:
            raise MapError(f"cannot write the map beside {self.out}: {exc.strerror or exc}") from None
        self.manifest: dict = {"format": MAP_FORMAT, "version": MAP_FORMAT_VERSION}
        self._committed = False

    def __enter__(self) -> "MapWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._committed:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def path(self, rel: str) -> Path:
        p = self.tmp / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def save_npz(self, rel: str, arrays: dict) -> None:
        with open(self.path(rel), "wb") as f:
            np.savez(f, **arrays)

    def write_reconstruction(self, reconstruction) -> None:
        d = self.path("reconstruction")
        d.mkdir(exist_ok=True)
        reconstruction.write(str(d))

    def write_cameras(self, cameras: list[CameraPose]) -> None:
        write_cameras_csv(self.path("cameras.csv"), cameras)

    def write_features(self, kind: str, names, feats, point3D_ids, extras: dict | None = None) -> None:
        self.save_npz(f"features/{kind}.npz", features_to_arrays(list(names), list(feats), list(point3D_ids)))
        if extras:
            self.save_npz(f"features/{kind}.extras.npz", extras)

    def commit(self, **manifest) -> Path:
        """Checksum every file, write the manifest, and rename the folder into place."""
        self.manifest.update(manifest)
        self.manifest.setdefault("created", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
        from .. import __version__
        self.manifest.setdefault("egoreg_ros_version", __version__)
        files = {}
        for p in sorted(self.tmp.rglob("*")):
            if p.is_file():
                rel = p.relative_to(self.tmp).as_posix()
                files[rel] = {"sha256": _sha256(p), "bytes": p.stat().st_size}
        self.manifest["files"] = files
        (self.tmp / MANIFEST).write_text(json.dumps(self.manifest, indent=2, default=_json_default) + "\n")
        backup = None
        if self.out.exists():
            backup = self.out.parent / f".{self.out.name}.old-{os.getpid()}"
            os.replace(self.out, backup)
        try:
            os.replace(self.tmp, self.out)
        except BaseException:
            if backup is not None:
                os.replace(backup, self.out)
            raise
        self._committed = True
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
        return self.out


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


# ---------------------------------------------------------------- reading
def read_manifest(path) -> dict:
    path = Path(path)
    if not path.exists():
        recover_leftovers(path)
    if not path.exists():
        raise MapError(f"map not found: {path}")
    if not path.is_dir():
        raise MapError(f"not a map folder: {path}")
    mf = path / MANIFEST
    if not mf.is_file():
        hint = " (an interrupted build?)" if any(path.iterdir()) else " (empty folder)"
        raise MapError(f"{path} is not an egoreg map: no {MANIFEST}{hint}")
    try:
        manifest = json.loads(mf.read_text())
    except (OSError, ValueError) as exc:
        raise MapError(f"{mf}: unreadable manifest ({exc})") from None
    if not isinstance(manifest, dict):
        raise MapError(f"{mf}: unreadable manifest (not a JSON object)")
    if manifest.get("format") != MAP_FORMAT:
        raise MapError(f"{path}: not an egoreg map (format {manifest.get('format')!r})")
    if manifest.get("version") != MAP_FORMAT_VERSION:
        raise MapError(f"{path}: map format version {manifest.get('version')}, this egoreg_ros reads "
                       f"version {MAP_FORMAT_VERSION}; rebuild it with `egoreg map build`")
    return manifest


def verify_files(path, manifest: dict, checksums: bool = True) -> None:
    path = Path(path)
    files = manifest.get("files", {})
    kinds = manifest.get("features", [])
    if (not isinstance(files, dict) or not all(isinstance(m, dict) for m in files.values())
            or not isinstance(kinds, list) or not all(isinstance(k, str) for k in kinds)):
        raise MapError(f"{path}: damaged map, the manifest's file or feature list is malformed")
    for rel, meta in files.items():
        p = path / rel
        if not p.is_file():
            raise MapError(f"{path}: partial map, missing {rel}")
        if p.stat().st_size != meta.get("bytes"):
            raise MapError(f"{path}: damaged map, {rel} has {p.stat().st_size} bytes, manifest says {meta.get('bytes')}")
        if checksums and _sha256(p) != meta.get("sha256"):
            raise MapError(f"{path}: damaged map, checksum mismatch for {rel}")
    for required in ("cameras.csv", "points3D.npz"):
        if required not in files:
            raise MapError(f"{path}: partial map, manifest lists no {required}")


def _stat_key(p: Path) -> tuple:
    st = p.stat()
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


class LocalizationMap:
    """A map loaded for registration: database images, their features, 3D points, retrieval."""

    def __init__(self, path, verify_checksums: bool = True):
        self.path = Path(path)
        self.manifest = read_manifest(self.path)
        # which files were there when the manifest was read and checked (see _check_same_build)
        self._stats = {rel: _stat_key(self.path / rel) for rel in self.manifest.get("files", {})
                       if (self.path / rel).is_file()}
        verify_files(self.path, self.manifest, checksums=verify_checksums)
        try:
            self.cameras: dict[str, CameraPose] = read_cameras_csv(self.path / "cameras.csv")
            z = _load_npz(self.path / "points3D.npz", self.path)
            ids, xyz = z["ids"].astype(np.int64), z["xyz"].astype(np.float64)
        except (OSError, ValueError, KeyError) as exc:
            raise MapError(f"{self.path}: damaged map ({exc})") from None
        self.point_ids = ids
        self.points_xyz = xyz
        self._row_of_point = {int(i): r for r, i in enumerate(ids)}
        order = np.argsort(ids)
        self._sorted_ids, self._sorted_rows = ids[order], order
        self._features: dict[str, dict] = {}
        self._extras: dict[str, dict] = {}
        self._retrieval: dict = {}
        self._db_cache: dict = {}

    # --------------------------------------------------------- contents
    @property
    def feature_kinds(self) -> list[str]:
        return list(self.manifest.get("features", []))

    @property
    def db_names(self) -> list[str]:
        return list(self._feature_arrays(self.feature_kinds[0])["names"])

    def _check_same_build(self, rel: str) -> None:
        """Refuse a file loaded after start-up that is not the one the manifest read at start-up
        lists (the map was rebuilt or replaced on disk since): its keypoints would be joined to
        this build's 3D points."""
        meta = self.manifest.get("files", {}).get(rel)
        p = self.path / rel
        if meta is not None and p.is_file() and _stat_key(p) == self._stats.get(rel):
            return          # the very file that was there (and checked) at start-up
        if meta is None or not p.is_file() or p.stat().st_size != meta.get("bytes") or _sha256(p) != meta.get("sha256"):
            raise MapError(f"{self.path}: {rel} is not the file of the map build loaded at start-up (the map "
                           "changed on disk since); reload the map")

    def preload(self, kinds=None) -> "LocalizationMap":
        """Load every lazily read file now (features, extras, retrieval of ``kinds``, default all),
        each checked against the manifest: a map loaded in the background is complete when swapped in."""
        for kind in (kinds or self.feature_kinds):
            self._feature_arrays(kind)
            self._extra_arrays(kind)
            if (self.path / "retrieval" / f"{kind}.npz").is_file():
                self.retrieval(kind)
        return self

    def _feature_arrays(self, kind: str) -> dict:
        if kind not in self._features:
            p = self.path / "features" / f"{kind}.npz"
            if kind not in self.feature_kinds or not p.is_file():
                raise MapError(f"{self.path}: the map has no {kind} features (it has: "
                               f"{', '.join(self.feature_kinds) or 'none'}); rebuild with "
                               f"`egoreg map build --features {kind}`")
            self._check_same_build(f"features/{kind}.npz")
            a = _load_npz(p, self.path)
            a["names"] = [str(n) for n in a["names"]]
            a["index"] = {n: i for i, n in enumerate(a["names"])}
            a["descriptors"] = a["descriptors"].astype(np.float32)
            self._features[kind] = a
        return self._features[kind]

    def _extra_arrays(self, kind: str) -> dict:
        if kind not in self._extras:
            p = self.path / "features" / f"{kind}.extras.npz"
            if p.is_file():
                self._check_same_build(f"features/{kind}.extras.npz")
                self._extras[kind] = {k: v.astype(np.float32) for k, v in _load_npz(p, self.path).items()}
            else:
                self._extras[kind] = {}
        return self._extras[kind]

    def db_image(self, name_or_index, kind: str = "sift") -> DbImage:
        a = self._feature_arrays(kind)
        i = a["index"][name_or_index] if isinstance(name_or_index, str) else int(name_or_index)
        key = (kind, i)
        if key not in self._db_cache:
            s, e = int(a["offsets"][i]), int(a["offsets"][i + 1])
            name = a["names"][i]
            f = Features(a["keypoints"][s:e], a["scales"][s:e], a["orientations"][s:e],
                         a["descriptors"][s:e], a["scores"][s:e], tuple(int(v) for v in a["image_sizes"][i]), kind)
            extras = {k: v[s:e] for k, v in self._extra_arrays(kind).items()}
            self._db_cache[key] = DbImage(name=name, features=f, point3D_ids=a["point3D_ids"][s:e],
                                          camera=self.cameras.get(name), extras=extras)
        return self._db_cache[key]

    def xyz(self, point3D_ids: np.ndarray) -> np.ndarray:
        """World coordinates of the given 3D point ids (all must exist)."""
        ids = np.asarray(point3D_ids, np.int64)
        pos = np.searchsorted(self._sorted_ids, ids)
        pos = np.clip(pos, 0, len(self._sorted_ids) - 1)
        if len(ids) and not np.all(self._sorted_ids[pos] == ids):
            raise MapError(f"{self.path}: damaged map, features reference unknown 3D points")
        return self.points_xyz[self._sorted_rows[pos]]

    def retrieval(self, kind: str = "sift"):
        if kind not in self._retrieval:
            from ..retrieval.visual_words import RetrievalIndex
            p = self.path / "retrieval" / f"{kind}.npz"
            if not p.is_file():
                raise MapError(f"{self.path}: the map has no retrieval index for {kind} features")
            self._check_same_build(f"retrieval/{kind}.npz")
            try:
                self._retrieval[kind] = RetrievalIndex.from_arrays(_load_npz(p, self.path))
            except (KeyError, ValueError, IndexError) as exc:
                raise MapError(f"{self.path}: damaged map, retrieval/{kind}.npz ({exc})") from None
        return self._retrieval[kind]

    def reconstruction(self):
        import pycolmap
        return pycolmap.Reconstruction(str(self.path / "reconstruction"))

    def summary(self) -> dict:
        """What `egoreg map info` prints."""
        m = self.manifest
        out = {"path": str(self.path), "format version": m.get("version"), "created": m.get("created"),
               "database images": len(self.cameras), "3D points": int(len(self.point_ids)),
               "features": {}}
        for kind in self.feature_kinds:
            a = self._feature_arrays(kind)
            pid = a["point3D_ids"]
            out["features"][kind] = {"keypoints": int(len(pid)), "with 3D point": int((pid >= 0).sum()),
                                     "dim": int(a["descriptors"].shape[1]) if a["descriptors"].ndim == 2 else 0,
                                     "extras": sorted(self._extra_arrays(kind))}
        out.update({k: m[k] for k in ("stats", "alignment", "retrieval", "parameters") if k in m})
        return out

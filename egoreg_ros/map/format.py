"""On-disk format of a localization map, and the reader the registration uses.

A map is a folder (format version 2)::

    MAP/
      manifest.json            format name + version, parameters, statistics,
                               alignment, sha256 and size of every other file
      reconstruction/          the COLMAP model (cameras/images/points3D ... .bin)
      cameras.csv              database images: intrinsics + pose (cameras.csv format,
                               OpenCV pixel convention, in the map's (aligned) frame)
      points3D.npz             ids (P,), xyz (P, 3) float64, track_length (P,)
      features/<kind>/         one .npy per array, per database image concatenated:
                               keypoints (K, 2) f4, scales, orientations, scores (K,) f4,
                               descriptors (K, D) f2, point3D_ids (K,) i8 (-1 = none),
                               names (n,), offsets (n+1,) i8, image_sizes (n, 2) i8
      features/<kind>/extra.<name>.npy (+ extra.<name>.scale.npy)
                               per-keypoint arrays precomputed for matchers (the paper's
                               context descriptors), same offsets; float arrays are stored
                               as int8 with one float16 scale per row (``quantize_rows``)
      retrieval/<kind>.npz     visual vocabulary + tf-idf inverted file (retrieval.py; a
                               two-level vocabulary for large maps, retrieval/vocab_tree.py)

Version 1 (still read) kept each kind's arrays in one ``features/<kind>.npz`` (+
``.extras.npz``, float16), which a reader must decompress whole. Version 2's .npy files are
memory-mapped: loading a 1,000-photo map touches only the manifest, cameras, 3D points and
the retrieval index, and a database image's arrays are read when it is first retrieved
(then kept in an LRU cache of ``cache_images`` images).

The writer builds the folder under a temporary name beside the target and renames it into
place, so a failed build never leaves a half map, and an existing map is replaced only
once the new one is complete. The reader checks the manifest's format and version and every
file's size and checksum, and says what is wrong with an old, partial or damaged map (an array
file that does not load, even with a checksum that matches, is a damaged map too).

A map replaced on disk while it is loaded is never mixed into the loaded one: the per-image
arrays of a version-2 map are memory-mapped at load (the maps hold the files of the build
loaded), and every file read after load (a database image's arrays on a cache miss, a
retrieval index, version 1's nothing) is first checked to be the file the manifest read at
load lists (its stat, else its sha256): one of another build is refused ("reload the map").
``preload`` reads the retrieval indexes up front and pins the memory maps, after which the
loaded map no longer touches the folder's current contents.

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
from collections import OrderedDict
from collections.abc import MutableMapping
from pathlib import Path

import numpy as np

from ..geometry import CameraPose
from ..io.cameras import read_cameras_csv, write_cameras_csv
from ..features.base import Features
from ..matchers.base import DbImage

log = logging.getLogger(__name__)

MAP_FORMAT = "egoreg_ros-map"
MAP_FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
MANIFEST = "manifest.json"
FEATURE_ARRAYS = ("names", "offsets", "image_sizes", "keypoints", "scales", "orientations", "descriptors",
                  "scores", "point3D_ids")
DEFAULT_CACHE_IMAGES = 128   # database images whose arrays stay decoded (LRU)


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


QUANTIZE_CHUNK_ROWS = 65536     # rows quantised at a time (the float32 temporaries stay ~35 MB each)


def quantize_rows(x: np.ndarray, chunk_rows: int = QUANTIZE_CHUNK_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """float rows -> (int8 rows, float16 scale per row) with x ~ q * scale / 127 (error at
    most 1/254 of the row's largest magnitude).

    Row by row independent, so done ``chunk_rows`` at a time: the map build's write stage
    quantises the context descriptors of a whole map at once (3.2 M x 136 at 1,000 photos), where
    the float32 copy and the temporaries of the whole array took +3.4 GB over the input."""
    n = len(x)
    q = np.empty(np.shape(x), np.int8)
    scale = np.empty(n, np.float16)
    for s in range(0, n, max(1, int(chunk_rows))):
        c = np.array(x[s:s + chunk_rows], np.float32)      # a copy: worked on in place
        sc = np.abs(c).max(axis=1).astype(np.float16).astype(np.float32)
        sc[sc == 0] = 1.0
        c *= 127.0 / sc[:, None]
        np.round(c, out=c)
        np.clip(c, -127, 127, out=c)
        q[s:s + len(c)] = c
        scale[s:s + len(c)] = sc
    return q, scale


def dequantize_rows(q: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return np.asarray(q, np.float32) * (np.asarray(scale, np.float32)[:, None] / 127.0)


class _LazyExtras(MutableMapping):
    """A database image's extras (name -> float32 rows), each decoded from the map's arrays when
    first read: a method that does not use an extra (``sift`` and the context descriptors of
    the embedding methods) does not pay for it on every retrieved image. Values set by a
    matcher (``extras[k] = ...``) are kept as given."""

    def __init__(self, sources: dict):
        self._sources = dict(sources)       # name -> (values, per-row scale or None), this image's rows
        self._decoded: dict = {}

    def __getitem__(self, key):
        if key not in self._decoded:
            values, scale = self._sources[key]      # KeyError for an extra the map does not have
            self._decoded[key] = (np.asarray(values, np.float32) if scale is None
                                  else dequantize_rows(values, scale))
        return self._decoded[key]

    def __setitem__(self, key, value):
        self._decoded[key] = value

    def __delitem__(self, key):
        if key not in self._decoded and key not in self._sources:
            raise KeyError(key)
        self._decoded.pop(key, None)
        self._sources.pop(key, None)

    def __iter__(self):
        return iter(list(self._sources) + [k for k in self._decoded if k not in self._sources])

    def __len__(self):
        return len(set(self._sources) | set(self._decoded))

    def __repr__(self):
        return f"_LazyExtras({sorted(self)})"


class MapWriter:
    """Write a map into a temporary folder; ``commit()`` renames it into place.

    Use as a context manager: if the block raises, the temporary folder is removed and any
    existing map at ``out`` is left untouched. ``version=1`` writes the old feature layout
    (tests of the version-1 reader).
    """

    def __init__(self, out, overwrite: bool = False, version: int = MAP_FORMAT_VERSION):
        self.out = Path(out)
        recover_leftovers(self.out)
        if self.out.exists() and not overwrite:
            raise MapError(f"{self.out} already exists (use --overwrite to replace it)")
        if self.out.exists() and not self.out.is_dir():
            raise MapError(f"{self.out} is a file, not a map folder: give another --out")
        if version not in READABLE_VERSIONS:
            raise ValueError(f"cannot write map format version {version}")
        self.version = version
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.building-{os.getpid()}-",
                                             dir=self.out.parent))
        except OSError as exc:
            raise MapError(f"cannot write the map beside {self.out}: {exc.strerror or exc}") from None
        self.manifest: dict = {"format": MAP_FORMAT, "version": version}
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

    def save_npy(self, rel: str, array: np.ndarray) -> None:
        with open(self.path(rel), "wb") as f:
            np.save(f, np.ascontiguousarray(array), allow_pickle=False)

    def write_reconstruction(self, reconstruction) -> None:
        d = self.path("reconstruction")
        d.mkdir(exist_ok=True)
        reconstruction.write(str(d))

    def write_cameras(self, cameras: list[CameraPose]) -> None:
        write_cameras_csv(self.path("cameras.csv"), cameras)

    def write_features(self, kind: str, names, feats, point3D_ids, extras: dict | None = None) -> None:
        arrays = features_to_arrays(list(names), list(feats), list(point3D_ids))
        if self.version == 1:
            self.save_npz(f"features/{kind}.npz", arrays)
            if extras:
                self.save_npz(f"features/{kind}.extras.npz", extras)
            return
        for k, a in arrays.items():
            self.save_npy(f"features/{kind}/{k}.npy", a.astype(str) if k == "names" else a)
        for k, a in (extras or {}).items():
            a = np.asarray(a)
            if a.ndim == 2 and a.dtype.kind == "f":
                q, scale = quantize_rows(a)
                self.save_npy(f"features/{kind}/extra.{k}.npy", q)
                self.save_npy(f"features/{kind}/extra.{k}.scale.npy", scale)
            else:
                self.save_npy(f"features/{kind}/extra.{k}.npy", a)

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
    if manifest.get("version") not in READABLE_VERSIONS:
        raise MapError(f"{path}: map format version {manifest.get('version')}, this egoreg_ros reads "
                       f"versions {' and '.join(map(str, READABLE_VERSIONS))}; rebuild it with `egoreg map build`")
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


class _Kind:
    """The feature arrays of one kind (memory-mapped for version 2 when lazy, else in memory).
    ``files``: the map files its arrays are read from after load (memory-mapped ones)."""

    def __init__(self, arrays: dict, extras: dict, files=()):
        self.arrays = arrays
        self.files = tuple(files)
        self.names = [str(n) for n in arrays["names"]]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.offsets = np.asarray(arrays["offsets"], np.int64)
        self.image_sizes = np.asarray(arrays["image_sizes"], np.int64).reshape(-1, 2)
        self.extras = extras            # name -> (values, per-row scale or None)

    def slice(self, key: str, s: int, e: int) -> np.ndarray:
        return np.array(self.arrays[key][s:e])


class LocalizationMap:
    """A map loaded for registration: database images, their features, 3D points, retrieval.

    ``lazy`` (default): the per-image arrays of a version-2 map are memory-mapped when the map
    is loaded (so a map renamed into place later is never mixed in: the maps hold the loaded
    files) and an image's arrays are decoded when it is first retrieved; ``cache_images``
    decoded images per feature kind are kept, least recently used dropped first. A cache miss
    after the map changed on disk is refused (MapError "reload the map"), as any file read
    after load, unless ``preload`` pinned the kind. ``lazy=False`` reads every array into
    memory at load (the same values)."""

    def __init__(self, path, verify_checksums: bool = True, cache_images: int = DEFAULT_CACHE_IMAGES,
                 lazy: bool = True):
        self.path = Path(path)
        self.manifest = read_manifest(self.path)
        # which files were there when the manifest was read and checked (see _check_same_build)
        files = self.manifest.get("files", {})
        self._stats = {rel: _stat_key(self.path / rel) for rel in (files if isinstance(files, dict) else ())
                       if isinstance(rel, str) and (self.path / rel).is_file()}
        verify_files(self.path, self.manifest, checksums=verify_checksums)
        self.version = int(self.manifest["version"])
        self.lazy = bool(lazy)
        self.cache_images = max(1, int(cache_images))
        try:
            self.cameras: dict[str, CameraPose] = read_cameras_csv(self.path / "cameras.csv")
            z = _load_npz(self.path / "points3D.npz", self.path)
            ids, xyz = z["ids"].astype(np.int64), z["xyz"].astype(np.float64)
            self._kinds = {k: self._open_kind(k) for k in self.feature_kinds}
        except (OSError, ValueError, KeyError) as exc:
            raise MapError(f"{self.path}: damaged map ({exc})") from None
        self.point_ids = ids
        self.points_xyz = xyz
        order = np.argsort(ids, kind="stable")
        self._sorted_ids, self._sorted_rows = ids[order], order
        self._retrieval: dict = {}
        self._db_cache: OrderedDict = OrderedDict()
        self.cache_misses = 0

    def _npy(self, rel: str, mmap: bool, mapped: list) -> np.ndarray:
        if rel not in self.manifest.get("files", {}):
            raise MapError(f"{self.path}: partial map, manifest lists no {rel}")
        self._check_same_build(rel)
        try:
            a = np.load(self.path / rel, mmap_mode="r" if mmap else None, allow_pickle=False)
        except Exception as exc:    # noqa: BLE001 - a garbled .npy header raises ValueError, SyntaxError, TokenError...
            raise MapError(f"{self.path}: damaged map, {rel} does not load ({type(exc).__name__}: {exc})") from None
        if mmap:
            mapped.append(rel)
        return a

    def _open_kind(self, kind: str) -> _Kind:
        files = self.manifest.get("files", {})
        if self.version == 1:
            rel = f"features/{kind}.npz"
            if rel not in files:
                raise MapError(f"{self.path}: partial map, manifest lists no {rel}")
            self._check_same_build(rel)
            a = _load_npz(self.path / rel, self.path)
            a["descriptors"] = a["descriptors"].astype(np.float32)
            extras = {}
            if f"features/{kind}.extras.npz" in files:
                self._check_same_build(f"features/{kind}.extras.npz")
                extras = {k: (v.astype(np.float32), None)
                          for k, v in _load_npz(self.path / f"features/{kind}.extras.npz", self.path).items()}
            k = _Kind(a, extras)
        else:
            mapped: list = []
            a = {k: self._npy(f"features/{kind}/{k}.npy", self.lazy and k not in ("names", "offsets", "image_sizes"),
                              mapped)
                 for k in FEATURE_ARRAYS}
            extras = {}
            prefix = f"features/{kind}/extra."
            for rel in files:
                if rel.startswith(prefix) and not rel.endswith(".scale.npy"):
                    name = rel[len(prefix):-len(".npy")]
                    scale_rel = f"{prefix}{name}.scale.npy"
                    scale = self._npy(scale_rel, False, mapped) if scale_rel in files else None
                    extras[name] = (self._npy(rel, self.lazy, mapped), scale)
            k = _Kind(a, extras, files=mapped)
        n = len(k.names)
        if (len(k.offsets) != n + 1 or int(k.offsets[-1]) != len(a["keypoints"]) or len(k.image_sizes) != n
                or any(len(a[f]) != len(a["keypoints"]) for f in FEATURE_ARRAYS[3:])
                or np.any(np.diff(k.offsets) < 0)):
            raise MapError(f"{self.path}: damaged map, {kind} offsets do not match its arrays")
        return k

    # --------------------------------------------------------- contents
    @property
    def feature_kinds(self) -> list[str]:
        return list(self.manifest.get("features", []))

    @property
    def db_names(self) -> list[str]:
        return list(self._kind(self.feature_kinds[0]).names)

    def _kind(self, kind: str) -> _Kind:
        k = getattr(self, "_kinds", {}).get(kind)
        if k is None:
            raise MapError(f"{self.path}: the map has no {kind} features (it has: "
                           f"{', '.join(self.feature_kinds) or 'none'}); rebuild with "
                           f"`egoreg map build --features {kind}`")
        return k

    def _check_same_build(self, rel: str) -> None:
        """Refuse a file read after load that is not the one the manifest read at load lists
        (the map was rebuilt or replaced on disk since): its keypoints would be joined to this
        build's 3D points."""
        meta = self.manifest.get("files", {}).get(rel)
        p = self.path / rel
        if meta is not None and p.is_file() and _stat_key(p) == self._stats.get(rel):
            return          # the very file that was there (and checked) at load
        if meta is None or not p.is_file() or p.stat().st_size != meta.get("bytes") or _sha256(p) != meta.get("sha256"):
            raise MapError(f"{self.path}: {rel} is not the file of the map build loaded at start-up (the map "
                           "changed on disk since); reload the map")

    def preload(self, kinds=None) -> "LocalizationMap":
        """Read every lazily read file now (the retrieval indexes of ``kinds``, default all), each
        checked against the manifest, and pin the kinds' memory-mapped arrays (they hold the
        files of this build: later reads are not checked against the folder, which may by then
        hold another build): a map loaded in the background is complete when swapped in. The
        per-image arrays stay memory-mapped, so a landmark-size map is not read into memory."""
        for kind in (kinds or self.feature_kinds):
            K = self._kind(kind)
            for rel in K.files:
                self._check_same_build(rel)
            K.files = ()
            if f"retrieval/{kind}.npz" in self.manifest.get("files", {}):
                self.retrieval(kind)
        return self

    def db_image(self, name_or_index, kind: str = "sift") -> DbImage:
        K = self._kind(kind)
        i = K.index[name_or_index] if isinstance(name_or_index, str) else int(name_or_index)
        key = (kind, i)
        db = self._db_cache.get(key)
        if db is not None:
            self._db_cache.move_to_end(key)
            return db
        self.cache_misses += 1
        for rel in K.files:             # read from disk now: still the files of the loaded build?
            self._check_same_build(rel)
        s, e = int(K.offsets[i]), int(K.offsets[i + 1])
        name = K.names[i]
        f = Features(K.slice("keypoints", s, e), K.slice("scales", s, e), K.slice("orientations", s, e),
                     np.asarray(K.arrays["descriptors"][s:e], np.float32), K.slice("scores", s, e),
                     tuple(int(v) for v in K.image_sizes[i]), kind)
        extras = _LazyExtras({k: (values[s:e], None if scale is None else scale[s:e])
                              for k, (values, scale) in K.extras.items()})
        db = DbImage(name=name, features=f, point3D_ids=np.asarray(K.arrays["point3D_ids"][s:e], np.int64),
                     camera=self.cameras.get(name), extras=extras)
        self._db_cache[key] = db
        while len(self._db_cache) > self.cache_images:
            self._db_cache.popitem(last=False)
        return db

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
            from ..retrieval.vocab_tree import index_from_arrays
            rel = f"retrieval/{kind}.npz"
            if rel not in self.manifest.get("files", {}):
                raise MapError(f"{self.path}: the map has no retrieval index for {kind} features")
            self._check_same_build(rel)
            try:
                self._retrieval[kind] = index_from_arrays(_load_npz(self.path / rel, self.path))
            except (KeyError, ValueError, IndexError) as exc:
                raise MapError(f"{self.path}: damaged map, {rel} ({exc})") from None
        return self._retrieval[kind]

    def reconstruction(self):
        import pycolmap
        return pycolmap.Reconstruction(str(self.path / "reconstruction"))

    def summary(self) -> dict:
        """What `egoreg map info` prints."""
        m = self.manifest
        out = {"path": str(self.path), "format version": m.get("version"), "created": m.get("created"),
               "database images": len(self.cameras), "3D points": int(len(self.point_ids)),
               "bytes on disk": int(sum(v.get("bytes", 0) for v in m.get("files", {}).values())),
               "features": {}}
        for kind in self.feature_kinds:
            K = self._kind(kind)
            pid = np.asarray(K.arrays["point3D_ids"])
            d = K.arrays["descriptors"]
            out["features"][kind] = {"keypoints": int(len(pid)), "with 3D point": int((pid >= 0).sum()),
                                     "dim": int(d.shape[1]) if d.ndim == 2 else 0,
                                     "extras": sorted(K.extras)}
        out.update({k: m[k] for k in ("stats", "alignment", "retrieval", "parameters") if k in m})
        return out

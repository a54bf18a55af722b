"""Build a localization map from daytime photos with pycolmap, one function per stage.

Stages (``build_map`` runs them in order; each reports progress and its time):

1. ``extract``: per image, SIFT (our extractor, so that map and query descriptors are the
   same), XFeat when asked, and the matchers' precomputed extras (the paper's context
   descriptors) -- one task per image.
2. ``match``: pair selection (exhaustive for small sets, retrieval-based for large ones: each
   image with its ``retrieval_pairs`` nearest images by visual words; sequential for videos),
   then SIFT matching and geometric verification of each pair -- tasks of ``pair_chunk`` pairs.
3. ``reconstruct``: the COLMAP database from the stored features and verified pairs,
   incremental mapping with pycolmap on this node (retried with a relaxed initialisation when
   the default one fails, as on a forward-moving camera), then XFeat keypoints triangulated
   at the SfM poses from XFeat matches of covisible pairs (matching as tasks; mutual nearest
   neighbours, or LighterGlue up to ``lighterglue_max_images`` images with ``--xfeat-matcher
   auto``).
4. ``align``: optional similarity onto ground-truth cameras (centres and orientations).
5. ``write``: per registered image its keypoints, descriptors, 3D point ids and extras, the
   retrieval index per feature set, the manifest (``format.MapWriter``, atomic).

An unreadable photo (empty, corrupt, a header claiming a huge image) costs that photo: it
is logged ("skipping NAME: why") and left out; fewer than 2 readable photos is an error.
Inputs are checked before any work starts (``_check_inputs``), and a killed earlier build
of the same map is cleaned up first (``format.recover_leftovers``).

Tasks run on an executor (``egoreg_ros.parallel``): in-process, or Ray (local instance or a
cluster); the results are the same. Everything a stage finishes is kept in a work folder
(``<out>.work`` by default): per-image feature files, the pair list and verified matches in
chunks, the SfM model, XFeat matches. With ``resume=True`` an interrupted build continues:
finished images, pairs and models are read back, never recomputed (the counts are in the
manifest's ``stats.work``). The work folder records what it was made from (image names,
sizes and times, the options that shape each stage); a resume against other inputs is
refused. It is removed once the map is written (``keep_work`` keeps it).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import resource
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..geometry import COLMAP_PIXEL_OFFSET, CameraPose, rotmat_to_quat
from ..io.cameras import read_cameras_csv
from ..features import FEATURE_KINDS
from ..features.base import Features
from ..parallel import LocalExecutor
from ..io.files import InputError
from ..io.images import list_images
from .format import MapError, MapWriter, recover_leftovers

log = logging.getLogger(__name__)

STAGES = ("extract", "match", "reconstruct", "align", "write")
VERIFY_MIN_INLIERS = 15      # pairs stored by the match stage (the database gets min_num_inliers)
RETRIEVAL_MIN_INLIERS = 30


class BuildInterrupted(Exception):
    """Raised by ``stop_after``: the build stopped after a stage, its work folder kept."""


@dataclass
class MapBuildOptions:
    features: list = field(default_factory=lambda: ["sift"])
    sift_max_keypoints: int = 4000
    matching: str = "auto"            # auto | exhaustive | sequential | retrieval
    exhaustive_max_images: int = 100  # auto: exhaustive up to this many images
    sequential_overlap: int = 10
    retrieval_pairs: int = 20         # neighbours per image for retrieval-based matching
    single_camera: bool = False       # one shared camera for all images (a video); else per image
    num_threads: int = -1
    seed: int = 0
    min_registered_fraction: float = 0.8  # below this the relaxed initialisation is tried too
    # with ground-truth cameras (--align), the other models of the SfM (incremental mapping ends a
    # weakly linked collection in several) are aligned one by one and merged into the largest;
    # a model whose cameras do not fit the ground truth within this centre RMS (m) is dropped
    merge_models: bool = True
    merge_max_rms_m: float = 1.0
    xfeat_max_keypoints: int = 4096
    xfeat_max_size: int = 1024        # offline: the finer resolution matches better at night
    xfeat_matcher: str = "auto"       # xfeat_lg | xfeat (mutual NN) | auto: LighterGlue up to lighterglue_max_images
    lighterglue_max_images: int = 50
    xfeat_min_shared_points: int = 15  # match map image pairs sharing this many SIFT points
    xfeat_pairs_per_image: int = 20    # ... each image with its this many most covisible ones (0: all such pairs)
    match_max_ratio: float = 0.8      # COLMAP's SiftMatchingOptions
    match_max_distance: float = 0.7
    min_num_matches: int = 15
    # verified pairs need this many inliers; None: COLMAP's 15 for exhaustive and sequential
    # pairs, RETRIEVAL_MIN_INLIERS for retrieval pairs (which test many pairs that do not
    # overlap: on the 100-photo site, 571 of 1269 pairs verified at 15 were false, all with
    # <= 26 inliers; at 30 none is left and 685 of the 698 true pairs stay)
    min_num_inliers: int | None = None
    pair_chunk: int = 32              # pairs per matching task (and per checkpoint)
    resume: bool = False
    work_dir: str | None = None       # default: <out>.work
    keep_work: bool = False
    stop_after: str | None = None     # extract | match | reconstruct: stop there, keep the work folder


@dataclass
class BuildContext:
    """What every stage shares: inputs, options, the work folder, the executor, counters."""
    images_dir: Path
    names: list
    known_cams: dict | None
    gt_cams: dict | None
    cameras_csv: str | None
    align_csv: str | None
    opts: MapBuildOptions
    work: Path
    executor: object
    timings: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    cpu_write_start: float = 0.0
    # name -> number of its feature file in the work folder, over every listed image (the
    # extract stage drops unreadable photos from ``names``; the file numbers stay)
    file_index: dict = field(default_factory=dict)

    def __post_init__(self):
        self.file_index = self.file_index or {n: i for i, n in enumerate(self.names)}

    def count(self, stage: str, what: str, n: int = 1) -> None:
        c = self.counters.setdefault(stage, {})
        c[what] = c.get(what, 0) + n


def _rss_mb() -> dict:
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {"peak_rss_mb": round(me, 1), "peak_rss_children_mb": round(kids, 1)}


def _atomic_save_npz(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=str))
    os.replace(tmp, path)


class _Progress:
    def __init__(self, label: str, total: int, every_s: float = 10.0):
        self.label, self.total, self.every = label, total, every_s
        self.t0 = self.last = time.perf_counter()
        self.done = 0

    def step(self, n: int = 1, force: bool = False) -> None:
        self.done += n
        now = time.perf_counter()
        if force or now - self.last >= self.every or self.done == self.total:
            self.last = now
            el = now - self.t0
            rate = self.done / el if el > 0 else 0.0
            eta = (self.total - self.done) / rate if rate > 0 else float("nan")
            log.info("  %s: %d/%d (%.1f s, %.2f/s, ~%.0f s left)", self.label, self.done, self.total, el, rate, eta)


# ---------------------------------------------------------------- plan and work folder
def _fingerprints(ctx: BuildContext) -> dict:
    o = ctx.opts
    st = [(n, *(lambda s: (s.st_size, s.st_mtime_ns))((ctx.images_dir / n).stat())) for n in ctx.names]
    cams = hashlib.sha256(Path(ctx.cameras_csv).read_bytes()).hexdigest() if ctx.cameras_csv else None
    images = hashlib.sha256(json.dumps([str(ctx.images_dir.resolve()), st]).encode()).hexdigest()
    # the SfM model kept in the work folder is the merged one when the ground truth merges models
    merge = ([o.merge_models, o.merge_max_rms_m, hashlib.sha256(Path(ctx.align_csv).read_bytes()).hexdigest()]
             if ctx.align_csv and o.merge_models else None)
    return {
        "extract": {"images": images, "features": sorted(o.features), "sift_max_keypoints": o.sift_max_keypoints,
                    "xfeat_max_keypoints": o.xfeat_max_keypoints, "xfeat_max_size": o.xfeat_max_size},
        "match": {"matching": o.matching, "exhaustive_max_images": o.exhaustive_max_images,
                  "sequential_overlap": o.sequential_overlap, "retrieval_pairs": o.retrieval_pairs, "seed": o.seed,
                  "cameras": cams, "single_camera": o.single_camera, "ratio": o.match_max_ratio,
                  "distance": o.match_max_distance, "min_matches": o.min_num_matches,
                  "pair_chunk": o.pair_chunk, "verify_floor": _verify_floor(o)},
        "reconstruct": {"min_inliers": o.min_num_inliers, "min_registered_fraction": o.min_registered_fraction,
                        "num_threads": o.num_threads, "merge_models": merge},
        # the XFeat pairs' options: a change re-matches XFeat pairs over the kept SfM model
        "xfeat": {"xfeat_matcher": o.xfeat_matcher, "lighterglue_max_images": o.lighterglue_max_images,
                  "xfeat_min_shared_points": o.xfeat_min_shared_points,
                  "xfeat_pairs_per_image": o.xfeat_pairs_per_image},
    }


def _verify_floor(o: MapBuildOptions) -> int:
    return min(VERIFY_MIN_INLIERS, o.min_num_inliers or VERIFY_MIN_INLIERS)


def _open_work(ctx: BuildContext) -> None:
    """Create the work folder, or (resume) check that it belongs to this build."""
    state_path = ctx.work / "state.json"
    fp = _fingerprints(ctx)
    if ctx.work.exists() and any(ctx.work.iterdir()):
        if not ctx.opts.resume:
            raise InputError(f"{ctx.work} holds an unfinished build: continue it with --resume, or remove the folder")
        try:
            state = json.loads(state_path.read_text())
        except (OSError, ValueError):
            raise InputError(f"{ctx.work}: not a map-build work folder (no readable state.json)") from None
        if state.get("names") != ctx.names:
            raise InputError(f"{ctx.work} was made from other images ({len(state.get('names', []))} names); "
                             "remove it or build without --resume")
        stages = ("extract", "match", "reconstruct", "xfeat")
        for k, stage in enumerate(stages):
            old = state.get("fingerprints", {}).get(stage)
            if old != fp[stage]:
                changed = sorted(x for x in set(old or {}) | set(fp[stage]) if (old or {}).get(x) != fp[stage].get(x))
                if stage == "extract" and "images" in changed:
                    raise InputError(f"{ctx.work} was made from other image files (changed sizes or times); "
                                     "remove it or build without --resume")
                # other options of this stage: its work and every later stage's is dropped, the
                # earlier stages' kept (e.g. new pair selection over the finished features)
                log.warning("resume: %s options changed (%s): recomputing %s", stage, ", ".join(changed),
                            " and ".join(stages[k:]))
                _drop_work(ctx.work, stages[k:])
                _atomic_json(state_path, {"names": ctx.names, "fingerprints": fp})
                break
        log.info("resuming the build in %s", ctx.work)
    else:
        try:
            ctx.work.mkdir(parents=True, exist_ok=True)
            _atomic_json(state_path, {"names": ctx.names, "fingerprints": fp})
        except OSError as exc:
            raise MapError(f"cannot write the build's work folder {ctx.work}: {exc.strerror or exc}") from None
    for d in ("features", "matches", "xfeat_matches"):
        (ctx.work / d).mkdir(exist_ok=True)


_STAGE_WORK = {"extract": ["features"], "match": ["pairs.txt", "matches", "database.db"],
               "reconstruct": ["sfm", "xfeat_matches"], "xfeat": ["xfeat_matches"]}


def _drop_work(work: Path, stages) -> None:
    for stage in stages:
        for rel in _STAGE_WORK[stage]:
            for p in work.glob(rel + "*"):
                shutil.rmtree(p) if p.is_dir() else p.unlink()


def _stopped(ctx: BuildContext, stage: str) -> None:
    if ctx.opts.stop_after == stage:
        raise BuildInterrupted(f"stopped after {stage}; continue with --resume (work folder {ctx.work})")


def _intrinsics_key(c: CameraPose):
    return (c.width, c.height, round(c.fx, 6), round(c.fy, 6), round(c.cx, 6), round(c.cy, 6))


# ---------------------------------------------------------------- 1. extract
def _feature_file(ctx: BuildContext, i: int) -> Path:
    return ctx.work / "features" / f"{i:06d}.npz"


def _extract_conf(ctx: BuildContext) -> dict:
    o = ctx.opts
    conf = {"kinds": list(o.features), "sift": {"max_keypoints": o.sift_max_keypoints}}
    if "xfeat" in o.features:
        conf["xfeat"] = {"max_keypoints": o.xfeat_max_keypoints, "max_image_size": o.xfeat_max_size,
                         "num_threads": 1}
    return conf


def _features_from(arrays, kind: str, size) -> Features:
    return Features(arrays[f"{kind}.keypoints"], arrays[f"{kind}.scales"], arrays[f"{kind}.orientations"],
                    arrays[f"{kind}.descriptors"], arrays[f"{kind}.scores"], tuple(int(v) for v in size), kind)


def extract(ctx: BuildContext) -> dict:
    """Stage 1: features of every image (read back from the work folder where done).
    Returns name -> {kind: Features (descriptors float16)} without the extras. An unreadable
    photo (empty, corrupt, a lying header) costs that photo, not the build: it is logged and
    dropped from ``ctx.names``; fewer than 2 readable photos is an InputError."""
    from .tasks import extract_task
    t0 = time.perf_counter()
    conf = _extract_conf(ctx)
    ctx.count("extract", "reused", 0)
    ctx.count("extract", "computed", 0)
    feats: dict = {}
    todo = []
    for n in ctx.names:
        i = ctx.file_index[n]
        p = _feature_file(ctx, i)
        if p.is_file():
            try:
                feats[n] = _load_features(p, n, ctx.opts.features)
                ctx.count("extract", "reused")
                continue
            except (OSError, ValueError, KeyError):
                log.warning("  %s: unreadable feature file, extracting again", p.name)
        todo.append(i)
    if feats:
        log.info("extract: %d/%d images already done (work folder)", len(feats), len(ctx.names))
    log.info("extract: %s features of %d images (%s)", "+".join(conf["kinds"]), len(todo), ctx.executor.describe())
    prog = _Progress("extract", len(todo))

    names = {i: n for n, i in ctx.file_index.items()}
    skipped = []

    def jobs():
        for i in todo:
            path = ctx.images_dir / names[i]
            yield (str(path), path.read_bytes(), conf)   # an empty file: the task's error

    for k, out in ctx.executor.map_unordered(extract_task, jobs()):
        i = todo[k]
        n = names[i]
        if "error" in out:
            log.warning("skipping %s: %s", n, out["error"])
            skipped.append(n)
            prog.step()
            continue
        w, h = (int(v) for v in out["size"])
        if ctx.known_cams is not None and (w, h) != (ctx.known_cams[n].width, ctx.known_cams[n].height):
            raise InputError(f"{n}: image is {w}x{h} but cameras file says "
                             f"{ctx.known_cams[n].width}x{ctx.known_cams[n].height}")
        out["name"] = np.array(n)
        _atomic_save_npz(_feature_file(ctx, i), out)
        feats[n] = {kind: _features_from(out, kind, out["size"]) for kind in ctx.opts.features}
        ctx.count("extract", "computed")
        prog.step()
    if skipped:
        ctx.names = [n for n in ctx.names if n not in set(skipped)]
        ctx.counters["skipped_images"] = sorted(skipped)
    if len(ctx.names) < 2:
        raise InputError(f"a map needs at least 2 readable photos, {ctx.images_dir} has {len(ctx.names)}")
    ctx.timings["extract_s"] = time.perf_counter() - t0
    log.info("extract: done in %.1f s", ctx.timings["extract_s"])
    return feats


def _load_features(path: Path, name: str, kinds) -> dict:
    with np.load(path) as z:
        if str(z["name"]) != name:
            raise ValueError("feature file of another image")
        a = {k: z[k] for k in z.files if ".extra." not in k}
    return {kind: _features_from(a, kind, a["size"]) for kind in kinds}


def _load_extras(ctx: BuildContext, i: int, kind: str) -> dict:
    with np.load(_feature_file(ctx, i)) as z:
        pre = f"{kind}.extra."
        return {k[len(pre):]: z[k] for k in z.files if k.startswith(pre)}


def _stacked_extras(ctx: BuildContext, rows: list, kind: str, counts: list) -> dict:
    """The extras (per-keypoint arrays, e.g. context descriptors) of the images ``rows`` (their
    file indexes; ``counts`` keypoints each), read back from the work folder into one array per
    key, filled image by image (one copy in memory, not the per-image arrays plus their
    concatenation)."""
    out: dict = {}
    start = 0
    for i, n in zip(rows, counts):
        e = _load_extras(ctx, i, kind)
        if not out:
            if not e:
                return {}
            out = {k: np.empty((sum(counts),) + v.shape[1:], v.dtype) for k, v in e.items()}
        if set(e) != set(out):
            raise MapError(f"work folder: image {i} has {kind} extras {sorted(e)}, the others {sorted(out)}")
        for k, v in e.items():
            if len(v) != n:
                raise MapError(f"work folder: {kind} extras {k!r} of image {i} have {len(v)} rows for {n} keypoints")
            out[k][start:start + n] = v
        start += n
    return out


# ---------------------------------------------------------------- 2. match
def _database(ctx: BuildContext, feats: dict) -> tuple[Path, dict, dict]:
    """A fresh COLMAP database of the images (cameras as given or guessed) with their SIFT
    keypoints and descriptors; returns its path, name -> image id, name -> camera tuple."""
    import pycolmap
    from ..features.sift import to_colmap_uint8
    db_path = ctx.work / "database.db"
    for p in ctx.work.glob("database.db*"):
        p.unlink()
    reader = pycolmap.ImageReaderOptions()
    mode = pycolmap.CameraMode.SINGLE if ctx.opts.single_camera else pycolmap.CameraMode.PER_IMAGE
    kc = ctx.known_cams
    if kc is not None:
        if len({_intrinsics_key(kc[n]) for n in ctx.names}) == 1:
            mode = pycolmap.CameraMode.SINGLE
        reader.camera_model = "PINHOLE"
    pycolmap.Database.open(db_path).close()  # import_images needs an existing database
    pycolmap.import_images(db_path, ctx.images_dir, mode, ctx.names, reader)
    db = pycolmap.Database.open(db_path)
    try:
        images = {im.name: im for im in db.read_all_images()}
        done_cams = set()
        ids, cams = {}, {}
        for n in ctx.names:
            im = images[n]
            if kc is not None and im.camera_id not in done_cams:
                c = kc[n]
                cam = db.read_camera(im.camera_id)
                cam.model = "PINHOLE"
                cam.params = [c.fx, c.fy, c.cx + COLMAP_PIXEL_OFFSET, c.cy + COLMAP_PIXEL_OFFSET]
                cam.has_prior_focal_length = True
                db.update_camera(cam)
                done_cams.add(im.camera_id)
            f = feats[n]["sift"]
            kp = np.column_stack([f.keypoints + COLMAP_PIXEL_OFFSET, f.scales, f.orientations]).astype(np.float32)
            db.write_keypoints(im.image_id, kp)
            db.write_descriptors(im.image_id, pycolmap.FeatureDescriptors(
                pycolmap.FeatureExtractorType.SIFT, to_colmap_uint8(np.asarray(f.descriptors, np.float32))))
            ids[n] = int(im.image_id)
        for n in ctx.names:
            cam = db.read_camera(images[n].camera_id)
            cams[n] = (cam.model.name, int(cam.width), int(cam.height), [float(v) for v in cam.params],
                       bool(cam.has_prior_focal_length))
    finally:
        db.close()
    return db_path, ids, cams


def select_pairs(ctx: BuildContext, feats: dict, method: str) -> list[tuple[str, str]]:
    names = ctx.names
    n = len(names)
    if method == "exhaustive":
        return [(names[i], names[j]) for i in range(n) for j in range(i + 1, n)]
    if method == "sequential":
        pairs = set()
        for i in range(n):
            for j in list(range(i + 1, i + 1 + ctx.opts.sequential_overlap)) + [i + 2 ** k for k in range(1, 12)]:
                if j < n:
                    pairs.add((i, j))
        return [(names[i], names[j]) for i, j in sorted(pairs)]
    if method == "retrieval":
        return retrieval_pairs(names, [feats[m]["sift"].descriptors for m in names],
                               ctx.opts.retrieval_pairs, ctx.opts.seed)
    raise InputError(f"unknown matching mode {ctx.opts.matching!r}")


def stacked_float32(arrays: list) -> tuple[np.ndarray, list]:
    """Rows of every array in one float32 array, and each array's rows as a view of it: one
    float32 copy of a map's descriptors where ``np.concatenate`` of float32 copies made two
    (at 1,000 photos, 2 GB of SIFT descriptors each: the vocabulary's training data)."""
    sizes = [len(a) for a in arrays]
    out = np.empty((sum(sizes), arrays[0].shape[1] if arrays else 0), np.float32)
    views, start = [], 0
    for a, n in zip(arrays, sizes):
        out[start:start + n] = a
        views.append(out[start:start + n])
        start += n
    return out, views


def retrieval_pairs(names: list, descs: list, per_image: int, seed: int) -> list[tuple[str, str]]:
    """Each image with its ``per_image`` most similar images by visual words (tf-idf cosine)."""
    from ..retrieval import RetrievalIndex
    from ..retrieval.vocab_tree import train_vocabulary
    t0 = time.perf_counter()
    every, descs = stacked_float32(descs)
    index = RetrievalIndex.build(train_vocabulary(every, seed=seed), descs)
    V = index.db_vectors
    S = np.asarray((V @ V.T).todense())
    np.fill_diagonal(S, -np.inf)
    pairs = set()
    k = min(per_image, len(names) - 1)
    for i in range(len(names)):
        top = np.argpartition(-S[i], k - 1)[:k] if k > 0 else []
        for j in top:
            pairs.add((min(i, int(j)), max(i, int(j))))
    log.info("  retrieval pairs: %d images x %d neighbours -> %d pairs (%d words, %.1f s)", len(names), k,
             len(pairs), index.vocabulary.num_words, time.perf_counter() - t0)
    return [(names[i], names[j]) for i, j in sorted(pairs)]


def match(ctx: BuildContext, feats: dict) -> tuple[Path, dict]:
    """Stage 2: pair selection, SIFT matching and geometric verification (chunks of pairs,
    kept in the work folder). Returns the database (with the verified pairs written) and
    the verified pairs (a, b) -> number of inliers."""
    import pycolmap
    from .tasks import match_pairs_task, tvg_from_dict
    t0 = time.perf_counter()
    method = ctx.opts.matching
    if method == "auto":
        method = "exhaustive" if len(ctx.names) <= ctx.opts.exhaustive_max_images else "retrieval"
    ctx.counters["match_method"] = method
    min_inliers = ctx.opts.min_num_inliers
    if min_inliers is None:
        min_inliers = RETRIEVAL_MIN_INLIERS if method == "retrieval" else VERIFY_MIN_INLIERS
    ctx.counters["min_num_inliers"] = min_inliers
    db_path, ids, cams = _database(ctx, feats)
    pairs_file = ctx.work / "pairs.txt"
    if pairs_file.is_file():
        pairs = [tuple(ln.split("\t")) for ln in pairs_file.read_text().splitlines() if ln]
        log.info("match: %d pairs (%s, from the work folder)", len(pairs), method)
    else:
        pairs = select_pairs(ctx, feats, method)
        pairs = [(a, b) if ids[a] < ids[b] else (b, a) for a, b in pairs]
        tmp = pairs_file.with_name("pairs.txt.tmp")
        tmp.write_text("".join(f"{a}\t{b}\n" for a, b in pairs))
        os.replace(tmp, pairs_file)
        log.info("match: %d pairs (%s)", len(pairs), method)
    ch = max(1, ctx.opts.pair_chunk)
    chunks = [pairs[i:i + ch] for i in range(0, len(pairs), ch)]
    conf = {"max_ratio": ctx.opts.match_max_ratio, "max_distance": ctx.opts.match_max_distance,
            "min_num_matches": ctx.opts.min_num_matches, "min_num_inliers": _verify_floor(ctx.opts),
            "seed": ctx.opts.seed}
    results: dict = {}
    todo = []
    ctx.count("match", "pairs_reused", 0)
    ctx.count("match", "pairs_computed", 0)
    for c, chunk in enumerate(chunks):
        p = ctx.work / "matches" / f"{c:06d}.npz"
        if p.is_file():
            try:
                results[c] = _load_match_chunk(p, chunk)
                ctx.count("match", "pairs_reused", len(chunk))
                continue
            except (OSError, ValueError, KeyError):
                log.warning("  %s: unreadable match chunk, matching again", p.name)
        todo.append(c)
    if results:
        log.info("match: %d/%d pairs already matched (work folder)", sum(len(chunks[c]) for c in results), len(pairs))
    handles: dict = {}

    def handle(n):
        if n not in handles:
            f = feats[n]["sift"]
            handles[n] = ctx.executor.put((f.keypoints, f.descriptors))
        return handles[n]

    def jobs():
        for c in todo:
            chunk = chunks[c]
            names = sorted({x for pr in chunk for x in pr})
            yield (chunk, {m: cams[m] for m in names}, [(m, handle(m)) for m in names], conf)

    prog = _Progress("match (pairs)", sum(len(chunks[c]) for c in todo))
    for k, res in ctx.executor.map_unordered(match_pairs_task, jobs()):
        c = todo[k]
        _save_match_chunk(ctx.work / "matches" / f"{c:06d}.npz", res)
        results[c] = res
        ctx.count("match", "pairs_computed", len(res))
        prog.step(len(res))
    handles.clear()
    # write matches and verified geometries into the database
    db = pycolmap.Database.open(db_path)
    verified = {}
    try:
        for c in range(len(chunks)):
            for a, b, m, g in results[c]:
                if len(m):
                    db.write_matches(ids[a], ids[b], np.asarray(m, np.uint32))
                if g is not None and len(g["inlier_matches"]) >= min_inliers:
                    db.write_two_view_geometry(ids[a], ids[b], tvg_from_dict(g))
                    verified[(a, b)] = int(len(g["inlier_matches"]))
    finally:
        db.close()
    ctx.counters["pairs"] = len(pairs)
    ctx.counters["verified_pairs"] = len(verified)
    ctx.timings["match_s"] = time.perf_counter() - t0
    log.info("match: %d of %d pairs verified, done in %.1f s", len(verified), len(pairs), ctx.timings["match_s"])
    return db_path, verified


def _save_match_chunk(path: Path, res: list) -> None:
    a = {}
    for k, (x, y, m, g) in enumerate(res):
        a[f"{k}.pair"] = np.array([x, y])
        a[f"{k}.matches"] = np.asarray(m, np.int64)
        if g is not None:
            for key, v in g.items():
                a[f"{k}.g.{key}"] = np.asarray(v)
    a["count"] = np.array(len(res))
    _atomic_save_npz(path, a)


def _load_match_chunk(path: Path, chunk: list) -> list:
    out = []
    with np.load(path) as z:
        if int(z["count"]) != len(chunk):
            raise ValueError("chunk size differs")
        for k, (a, b) in enumerate(chunk):
            if tuple(str(v) for v in z[f"{k}.pair"]) != (a, b):
                raise ValueError("chunk of other pairs")
            pre = f"{k}.g."
            g = {key[len(pre):]: z[key] for key in z.files if key.startswith(pre)}
            if g:
                g["config"] = int(g["config"])
                g["tri_angle"] = float(g["tri_angle"])
            out.append((a, b, z[f"{k}.matches"], g or None))
    return out


# ---------------------------------------------------------------- 3. reconstruct
def reconstruct(ctx: BuildContext, db_path: Path, feats: dict):
    """Stage 3: incremental mapping (pycolmap, this node; the model kept in the work folder)
    and, with XFeat, its keypoints triangulated at the SfM poses. Returns (reconstruction,
    initialisation, xfeat result or None)."""
    import pycolmap
    t0 = time.perf_counter()
    sfm = ctx.work / "sfm"
    rec, attempt = None, None
    ctx.count("reconstruct", "models_reused", 0)
    ctx.count("reconstruct", "models_computed", 0)
    if (sfm / "model" / "images.bin").is_file() and (sfm / "attempt.txt").is_file():
        rec = pycolmap.Reconstruction(str(sfm / "model"))
        attempt = (sfm / "attempt.txt").read_text().strip()
        if (sfm / "models.json").is_file():
            ctx.counters["models"] = json.loads((sfm / "models.json").read_text())
        ctx.count("reconstruct", "models_reused")
        log.info("reconstruct: SfM model from the work folder (%d images)", rec.num_reg_images())
    else:
        shutil.rmtree(sfm, ignore_errors=True)
        sfm.mkdir()
        models, attempt = _incremental_mapping(db_path, ctx.images_dir, sfm, len(ctx.names),
                                               ctx.known_cams is not None, ctx.opts)
        rec = models[0]
        if len(models) > 1 and ctx.gt_cams is not None and ctx.opts.merge_models:
            rec, report = merge_aligned_models(models, ctx.gt_cams, ctx.opts.merge_max_rms_m)
            ctx.counters["models"] = report
            _atomic_json(sfm / "models.json", report)
            log.info("reconstruct: %d models aligned to the ground truth and merged: %d images (%s)", len(models),
                     rec.num_reg_images(), "; ".join(
                         f"{e['images']} {'merged' if e['merged'] else 'dropped: ' + e['why']}" for e in report))
        tmp = sfm / "model.tmp"
        tmp.mkdir()
        rec.write(str(tmp))
        os.replace(tmp, sfm / "model")
        (sfm / "attempt.txt").write_text(attempt + "\n")
        ctx.count("reconstruct", "models_computed")
    ctx.timings["mapping_s"] = time.perf_counter() - t0
    reg = sorted(rec.images[i].name for i in rec.reg_image_ids())
    log.info("reconstruct: %d/%d images registered, %d 3D points (%s initialisation, %.1f s)",
             len(reg), len(ctx.names), rec.num_points3D(), attempt, ctx.timings["mapping_s"])
    if len(reg) < 2:
        raise MapError("structure from motion failed: fewer than 2 images registered; check that the "
                       "photos overlap and are sharp")
    _stopped(ctx, "reconstruct_sfm")
    xf = None
    if "xfeat" in ctx.opts.features:
        t1 = time.perf_counter()
        xf = _xfeat_points(ctx, rec, reg, feats)
        ctx.timings["xfeat_s"] = time.perf_counter() - t1
    ctx.timings["reconstruct_s"] = time.perf_counter() - t0
    return rec, attempt, xf


def _xfeat_matcher(ctx: BuildContext, n_images: int) -> str:
    m = ctx.opts.xfeat_matcher
    if m == "auto":
        return "xfeat_lg" if n_images <= ctx.opts.lighterglue_max_images else "xfeat"
    return m


def _xfeat_points(ctx: BuildContext, rec, names: list, feats: dict) -> dict:
    """XFeat keypoints of the registered images and their 3D points, triangulated with the SfM
    poses held fixed from XFeat matches between covisible map images."""
    from .tasks import xfeat_match_task
    from .triangulation import covisible_pairs, triangulate_features
    matcher = _xfeat_matcher(ctx, len(names))
    pairs = [(a, b) for a, b, _ in covisible_pairs(rec, min_shared=ctx.opts.xfeat_min_shared_points,
                                                   per_image=ctx.opts.xfeat_pairs_per_image)]
    ch = max(1, ctx.opts.pair_chunk)
    chunks = [pairs[i:i + ch] for i in range(0, len(pairs), ch)]
    key = hashlib.sha256(json.dumps([matcher, pairs]).encode()).hexdigest()[:16]
    folder = ctx.work / "xfeat_matches" / key
    folder.mkdir(parents=True, exist_ok=True)
    matches: dict = {}
    todo = []
    ctx.count("xfeat_match", "pairs_reused", 0)
    ctx.count("xfeat_match", "pairs_computed", 0)
    for c, chunk in enumerate(chunks):
        p = folder / f"{c:06d}.npz"
        if p.is_file():
            try:
                with np.load(p) as z:
                    for k, (a, b) in enumerate(chunk):
                        matches[(a, b)] = z[f"{k}"]
                ctx.count("xfeat_match", "pairs_reused", len(chunk))
                continue
            except (OSError, ValueError, KeyError):
                pass
        todo.append(c)
    log.info("reconstruct: XFeat matching (%s) of %d covisible pairs, %d to do", matcher, len(pairs),
             sum(len(chunks[c]) for c in todo))
    handles: dict = {}

    def handle(n):
        if n not in handles:
            f = feats[n]["xfeat"]
            handles[n] = ctx.executor.put((f.keypoints, f.descriptors, f.image_size))
        return handles[n]

    def jobs():
        for c in todo:
            chunk = chunks[c]
            ns = sorted({x for pr in chunk for x in pr})
            yield (chunk, [(m, handle(m)) for m in ns], matcher)

    prog = _Progress("XFeat matching (pairs)", sum(len(chunks[c]) for c in todo))
    for k, res in ctx.executor.map_unordered(xfeat_match_task, jobs()):
        c = todo[k]
        _atomic_save_npz(folder / f"{c:06d}.npz", {f"{i}": m for i, (_, _, m) in enumerate(res)})
        for a, b, m in res:
            matches[(a, b)] = m
        ctx.count("xfeat_match", "pairs_computed", len(res))
        prog.step(len(res))
    handles.clear()
    xfe = {n: feats[n]["xfeat"] for n in names}
    t0 = time.perf_counter()
    tri = triangulate_features(rec, xfe, matches, seed=ctx.opts.seed)
    total = sum(len(f) for f in xfe.values())
    log.info("reconstruct: %d of %d XFeat keypoints got a 3D point (%d points, triangulation %.1f s)",
             tri.num_observations, total, len(tri.xyz), time.perf_counter() - t0)
    stats = {"keypoints": int(total), "with_3D_point": tri.num_observations, "points3D": int(len(tri.xyz)),
             "pairs_matched": len(pairs), "verified_matches": int(tri.verified_matches),
             "matcher": matcher, "max_image_size": ctx.opts.xfeat_max_size}
    return {"point3D_ids": tri.point3D_ids, "xyz": tri.xyz, "track": tri.track_lengths, "stats": stats}


# ---------------------------------------------------------------- 4. align
def align(ctx: BuildContext, rec, xf: dict | None) -> dict | None:
    """Stage 4: the similarity onto the ground-truth cameras (``align_csv``), applied to the
    model and to the XFeat points. None without ground truth."""
    if ctx.gt_cams is None:
        return None
    t0 = time.perf_counter()
    alignment, sim = _align(rec, ctx.gt_cams)
    if xf is not None and len(xf["xyz"]):
        M = np.asarray(sim.matrix(), np.float64)
        xf["xyz"] = xf["xyz"] @ M[:, :3].T + M[:, 3]
    ctx.timings["align_s"] = time.perf_counter() - t0
    log.info("align: to %s, centre RMS %.3f m, median rotation %.2f deg over %d cameras", ctx.align_csv,
             alignment["center_rms_m"], alignment.get("rotation_median_deg", float("nan")), alignment["cameras"])
    return alignment


# ---------------------------------------------------------------- 5. write
def write(ctx: BuildContext, out, overwrite: bool, rec, attempt: str, xf: dict | None, feats: dict,
          alignment: dict | None, t_start: float) -> Path:
    """Stage 5: the map folder (features of the registered images with their 3D point ids and
    extras, 3D points, cameras, retrieval indexes, manifest), written atomically."""
    from ..retrieval import RetrievalIndex
    from ..retrieval.vocab_tree import index_to_arrays, train_vocabulary
    t0 = time.perf_counter()
    reg = sorted(rec.images[i].name for i in rec.reg_image_ids())
    row = ctx.file_index
    db_cams, point_ids = [], {}
    for n in reg:
        im = rec.find_image_with_name(n)
        db_cams.append(_recon_camera_to_pose(n, rec.cameras[im.camera_id], im.cam_from_world()))
        pid = np.full(len(feats[n]["sift"]), -1, np.int64)
        for j, p2 in enumerate(im.points2D):
            if p2.has_point3D():
                pid[j] = p2.point3D_id
        point_ids[n] = pid
    ids = np.array(sorted(rec.point3D_ids()), np.int64)
    xyz = np.array([rec.points3D[int(i)].xyz for i in ids], np.float64).reshape(-1, 3)
    track = np.array([rec.points3D[int(i)].track.length() for i in ids], np.int64)
    kinds = {"sift": [point_ids[n] for n in reg]}
    if xf is not None:
        first = int(ids.max(initial=0)) + 1
        kinds["xfeat"] = [np.where(xf["point3D_ids"][n] >= 0, xf["point3D_ids"][n] + first, -1).astype(np.int64)
                          for n in reg]
        ids = np.concatenate([ids, np.arange(len(xf["xyz"]), dtype=np.int64) + first])
        xyz = np.concatenate([xyz, xf["xyz"]])
        track = np.concatenate([track, xf["track"]])
    retrieval_info = {}
    with MapWriter(out, overwrite=overwrite) as writer:
        writer.write_reconstruction(rec)
        writer.write_cameras(db_cams)
        writer.save_npz("points3D.npz", {"ids": ids, "xyz": xyz, "track_length": track})
        for kind, pids in kinds.items():
            fl = [feats[n][kind] for n in reg]
            extras = _stacked_extras(ctx, [row[n] for n in reg], kind, [len(f) for f in fl])
            writer.write_features(kind, reg, fl, pids, extras=extras)
            del extras
            t1 = time.perf_counter()
            every, descs = stacked_float32([f.descriptors for f in fl])
            vocab = train_vocabulary(every, seed=ctx.opts.seed)
            index = RetrievalIndex.build(vocab, descs)
            writer.save_npz(f"retrieval/{kind}.npz", index_to_arrays(index))
            retrieval_info[kind] = {"words": vocab.num_words,
                                    "vocabulary": ("two-level tree, " if hasattr(vocab, "coarse") else "")
                                    + "k-means on this map's own database descriptors",
                                    "weighting": "tf-idf, L2-normalised, cosine score (inverted file)"}
            log.info("write: %s features of %d images, retrieval index of %d words (%.1f s)", kind, len(reg),
                     vocab.num_words, time.perf_counter() - t1)
            del every, descs, index
        ctx.timings["write_s"] = time.perf_counter() - t0
        ctx.timings["write_cpu_s"] = time.process_time() - ctx.cpu_write_start
        ctx.timings["total_s"] = time.perf_counter() - t_start
        stats = {
            "input_images": len(ctx.names), "registered_images": len(reg),
            "unregistered": sorted(set(ctx.names) - set(reg)),
            "skipped_unreadable": ctx.counters.get("skipped_images", []),
            "points3D": int(len(ids)), "mean_track_length": float(track.mean()) if len(track) else 0.0,
            "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "initialisation": attempt, "matching": ctx.counters.get("match_method"),
            "sfm_models": ctx.counters.get("models"),
            "pairs": ctx.counters.get("pairs"), "verified_pairs": ctx.counters.get("verified_pairs"),
            "min_num_inliers": ctx.counters.get("min_num_inliers"),
            "timings": dict(ctx.timings), "executor": ctx.executor.describe(),
            "work": {k: v for k, v in ctx.counters.items() if isinstance(v, dict)}, **_rss_mb(),
        }
        if xf is not None:
            stats["xfeat"] = xf["stats"]
        o = ctx.opts
        params = {**{k: v for k, v in asdict(o).items() if k not in ("resume", "work_dir", "keep_work", "stop_after")},
                  "images": str(ctx.images_dir), "cameras": str(ctx.cameras_csv) if ctx.cameras_csv else None,
                  "intrinsics": "fixed from cameras file" if ctx.known_cams is not None else "estimated (SfM)",
                  "align": str(ctx.align_csv) if ctx.align_csv else None}
        path = writer.commit(features=list(kinds), parameters=params, stats=stats,
                             alignment=alignment, retrieval=retrieval_info,
                             frame="ground truth (aligned)" if alignment else "SfM (arbitrary similarity)")
    return path


# ---------------------------------------------------------------- all stages
def build_map(images_dir, out, names_file=None, cameras_csv=None, align_csv=None,
              options: MapBuildOptions | None = None, overwrite: bool = False, executor=None) -> Path:
    """Run the five stages; ``executor`` (egoreg_ros.parallel) runs the tasks (default: in-process)."""
    opts = options or MapBuildOptions()
    images_dir = Path(images_dir)
    out = Path(out)
    t_start = time.perf_counter()
    names = list_images(images_dir, names_file)
    known_cams, gt_cams = _check_inputs(images_dir, names, names_file, cameras_csv, align_csv, opts)
    recover_leftovers(out)           # a killed earlier build's folders; its old map put back
    if out.exists() and not out.is_dir():
        raise MapError(f"{out} is a file, not a map folder: give another --out")
    if out.exists() and not overwrite:
        raise MapError(f"{out} already exists (use --overwrite to replace it)")
    work = Path(opts.work_dir) if opts.work_dir else out.with_name(out.name + ".work")
    ctx = BuildContext(images_dir, names, known_cams, gt_cams, cameras_csv, align_csv, opts, work,
                       executor or LocalExecutor())
    created = not (work.exists() and any(work.iterdir()))
    _open_work(ctx)
    log.info("building a map from %d images in %s (%s; work folder %s)", len(names), images_dir,
             ctx.executor.describe(), work)
    # CPU seconds of this process per stage beside the wall times: on a shared machine the
    # wall time depends on the load, the CPU time much less (in-process tasks only; Ray
    # workers' CPU is not in it)
    c0 = time.process_time()
    try:
        feats = extract(ctx)
    except InputError:
        # bad input (an undecodable or empty image, a size that contradicts the cameras
        # file): the inputs must change, so a work folder this run created goes, as a failed
        # build leaves nothing; an interrupted or resumed build keeps its own
        if created:
            shutil.rmtree(work, ignore_errors=True)
        raise
    ctx.timings["extract_cpu_s"], c0 = time.process_time() - c0, time.process_time()
    _stopped(ctx, "extract")
    db_path, _ = match(ctx, feats)
    ctx.timings["match_cpu_s"], c0 = time.process_time() - c0, time.process_time()
    _stopped(ctx, "match")
    rec, attempt, xf = reconstruct(ctx, db_path, feats)
    ctx.timings["reconstruct_cpu_s"], c0 = time.process_time() - c0, time.process_time()
    _stopped(ctx, "reconstruct")
    alignment = align(ctx, rec, xf)
    ctx.cpu_write_start = time.process_time()
    path = write(ctx, out, overwrite, rec, attempt, xf, feats, alignment, t_start)
    if not opts.keep_work:
        shutil.rmtree(work, ignore_errors=True)
    t = ctx.timings
    log.info("map written to %s in %.1f s (extract %.1f, match %.1f, reconstruct %.1f, align %.1f, write %.1f s)",
             path, t["total_s"], t.get("extract_s", 0), t.get("match_s", 0), t.get("reconstruct_s", 0),
             t.get("align_s", 0), t.get("write_s", 0))
    return path


def _check_inputs(images_dir: Path, names: list, names_file, cameras_csv, align_csv, opts: MapBuildOptions):
    """(intrinsics by name or None, ground-truth cameras or None); InputError on bad input,
    before any work folder exists."""
    unknown = [k for k in opts.features if k not in FEATURE_KINDS]
    if unknown or "sift" not in opts.features:
        raise InputError(f"--features must include sift (the SfM runs on it); unknown: {unknown}")
    if opts.xfeat_matcher not in ("auto", "xfeat", "xfeat_lg"):
        raise InputError(f"unknown XFeat matcher {opts.xfeat_matcher!r}")
    if opts.matching not in ("auto", "exhaustive", "sequential", "retrieval"):
        raise InputError(f"unknown matching mode {opts.matching!r}")
    if opts.stop_after not in (None, "extract", "match", "reconstruct_sfm", "reconstruct"):
        raise InputError(f"unknown stage {opts.stop_after!r} for stop_after")
    known_cams = read_cameras_csv(cameras_csv) if cameras_csv else None
    if known_cams is not None:
        missing = [n for n in names if n not in known_cams]
        if missing:
            raise InputError(f"{cameras_csv}: no intrinsics for {len(missing)} image(s): {', '.join(missing[:5])}")
    gt_cams = read_cameras_csv(align_csv) if align_csv else None
    if gt_cams is not None and sum(n in gt_cams for n in names) < 3:
        raise InputError(f"{align_csv}: alignment needs ground truth for at least 3 of the images, it has "
                         f"{sum(n in gt_cams for n in names)} of {len(names)}")
    if len(names) < 2:
        raise InputError(f"a map needs at least 2 overlapping photos, {images_dir} has {len(names)}"
                         + (" listed" if names_file else ""))
    return known_cams, gt_cams


# ---------------------------------------------------------------- helpers
def _recon_camera_to_pose(name: str, cam, cam_from_world) -> CameraPose:
    """pycolmap camera + pose -> CameraPose (pinhole part, OpenCV pixel convention)."""
    p = list(cam.params)
    model = cam.model.name
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    else:  # PINHOLE, OPENCV, FULL_OPENCV, ...: fx, fy, cx, cy first
        fx, fy, cx, cy = p[:4]
    R = cam_from_world.rotation.matrix()
    return CameraPose(name, int(cam.width), int(cam.height), float(fx), float(fy),
                      float(cx) - COLMAP_PIXEL_OFFSET, float(cy) - COLMAP_PIXEL_OFFSET,
                      rotmat_to_quat(R), np.asarray(cam_from_world.translation, np.float64))



def _mapping_options(n_images: int, fixed_intrinsics: bool, opts: MapBuildOptions, relaxed: bool):
    import pycolmap
    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = opts.num_threads
    o.random_seed = opts.seed
    o.mapper.random_seed = opts.seed
    o.min_model_size = min(o.min_model_size, max(2, n_images // 2))
    o.extract_colors = False
    if fixed_intrinsics:
        o.ba_refine_focal_length = False
        o.ba_refine_principal_point = False
        o.ba_refine_extra_params = False
        o.mapper.abs_pose_refine_focal_length = False
        o.mapper.abs_pose_refine_extra_params = False
    if relaxed:
        # A forward-moving camera (a car, a walker looking ahead) has small triangulation
        # angles and pure forward motion between neighbours: COLMAP's default initial-pair
        # tests reject every pair.
        o.mapper.init_min_tri_angle = 2.0
        o.mapper.init_max_forward_motion = 1.0
        o.mapper.init_min_num_inliers = 50
        o.init_num_trials = 400
    return o


def _incremental_mapping(db_path, images_dir, work: Path, n_images: int, fixed: bool, opts: MapBuildOptions):
    import pycolmap
    best, best_attempt = None, None
    for attempt in ("default", "relaxed"):
        out = work / f"sfm-{attempt}"
        out.mkdir()
        log.info("incremental mapping (%s initialisation)", attempt)
        recs = pycolmap.incremental_mapping(db_path, images_dir, out,
                                            _mapping_options(n_images, fixed, opts, attempt == "relaxed"))
        if recs:
            models = sorted(recs.values(), key=lambda r: -r.num_reg_images())
            if best is None or models[0].num_reg_images() > best[0].num_reg_images():
                best, best_attempt = models, attempt
        if best is not None and best[0].num_reg_images() >= opts.min_registered_fraction * n_images:
            break
        log.info("  %s initialisation registered %d/%d images in its largest model", attempt,
                 best[0].num_reg_images() if best else 0, n_images)
    if best is None:
        raise MapError("structure from motion failed: no initial image pair found, even with a relaxed "
                       "initialisation; the photos may not overlap enough")
    if len(best) > 1:
        log.info("  %d models: %s registered images", len(best), ", ".join(str(r.num_reg_images()) for r in best))
    return best, best_attempt


def merge_aligned_models(models: list, gt_cams: dict, max_rms_m: float) -> tuple[object, list]:
    """One reconstruction from the models of one SfM run, each first aligned on its own onto the
    ground-truth cameras (the similarity of :func:`_align`), so that they share the ground-truth
    frame. The first (largest) model is the base; a later model is merged only when at least 3 of
    its images have ground truth and its aligned centres fit them within ``max_rms_m`` (RMS);
    its images registered in an earlier model keep the earlier pose (their observations in the
    later model are dropped). Returns (merged reconstruction, per-model report)."""
    import pycolmap
    out = pycolmap.Reconstruction()
    report = []
    for k, m in enumerate(models):
        entry = {"model": k, "images": int(m.num_reg_images()), "points3D": int(m.num_points3D())}
        try:
            res, _ = _align(m, gt_cams)
        except InputError as exc:
            entry.update(merged=False, why=str(exc))
            report.append(entry)
            continue
        entry["center_rms_m"] = float(res["center_rms_m"])
        if k > 0 and res["center_rms_m"] > max_rms_m:
            entry.update(merged=False, why=f"centre RMS {res['center_rms_m']:.2f} m > {max_rms_m} m after alignment")
            report.append(entry)
            continue
        for cid, cam in m.cameras.items():
            if not out.exists_camera(cid):
                out.add_camera_with_trivial_rig(cam)
        added = set()
        for iid in m.reg_image_ids():
            im = m.images[iid]
            if out.exists_image(iid):
                continue
            pts = pycolmap.Point2DList([pycolmap.Point2D(p.xy) for p in im.points2D])
            out.add_image_with_trivial_frame(pycolmap.Image(name=im.name, points2D=pts, camera_id=im.camera_id,
                                                            image_id=iid), im.cam_from_world())
            added.add(iid)
        n_pts = 0
        for p3 in m.points3D.values():
            els = [e for e in p3.track.elements if e.image_id in added]
            if len(els) >= 2:
                out.add_point3D(p3.xyz, pycolmap.Track(els), p3.color)
                n_pts += 1
        entry.update(merged=True, images_added=len(added), points3D_added=n_pts)
        report.append(entry)
    if out.num_reg_images() == 0:
        raise InputError("alignment needs at least 3 registered images with ground truth in the largest model")
    return out, report



def _align(rec, gt_cams: dict) -> dict:
    import pycolmap
    from ..pose.alignment import alignment_residuals, estimate_similarity
    names = [rec.images[i].name for i in rec.reg_image_ids() if rec.images[i].name in gt_cams]
    if len(names) < 3:
        raise InputError(f"alignment needs at least 3 registered images with ground truth, found {len(names)}")
    ims = [rec.find_image_with_name(n) for n in names]
    c_src = np.array([im.projection_center() for im in ims])
    R_src = np.array([im.cam_from_world().rotation.matrix() for im in ims])
    c_dst = np.array([gt_cams[n].center for n in names])
    R_dst = np.array([gt_cams[n].R for n in names])
    sim = estimate_similarity(c_src, c_dst, R_src, R_dst)
    s3 = pycolmap.Sim3d(sim.matrix())
    rec.transform(s3)
    res = alignment_residuals(sim, c_src, c_dst, R_src, R_dst)
    res["scale"] = float(sim.scale)
    return res, sim



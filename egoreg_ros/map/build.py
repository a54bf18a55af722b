"""Build a localization map from daytime photos with pycolmap.

Steps: SIFT (our extractor, so that map and query descriptors are the same) -> COLMAP
database -> pair matching with geometric verification (exhaustive for small sets,
sequential for videos, retrieval-based pairs for large collections) -> incremental
mapping (retried with a relaxed initialisation when the default one fails, as on a
forward-moving camera) -> optional similarity alignment to ground-truth cameras ->
per-image keypoints/descriptors with their 3D point ids -> retrieval index -> map folder
(written atomically by ``format.MapWriter``).
"""
from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..geometry import COLMAP_PIXEL_OFFSET, CameraPose, rotmat_to_quat
from ..io.cameras import read_cameras_csv
from ..features import FEATURE_KINDS, get_extractor
from ..features.sift import to_colmap_uint8
from ..io.files import InputError
from ..io.images import list_images, read_gray
from .format import MapError, MapWriter

log = logging.getLogger(__name__)


@dataclass
class MapBuildOptions:
    features: list = field(default_factory=lambda: ["sift"])
    sift_max_keypoints: int = 4000
    matching: str = "auto"            # auto | exhaustive | sequential | retrieval
    exhaustive_max_images: int = 100  # auto: exhaustive up to this many images
    sequential_overlap: int = 10
    retrieval_pairs: int = 20         # pairs per image for retrieval-based matching
    single_camera: bool = False       # one shared camera for all images (a video); else per image
    num_threads: int = -1
    seed: int = 0
    min_registered_fraction: float = 0.8  # below this the relaxed initialisation is tried too
    xfeat_max_keypoints: int = 4096
    xfeat_max_size: int = 1024        # offline: the finer resolution matches better at night
    xfeat_matcher: str = "xfeat_lg"   # pairwise matching of map images for triangulation
    xfeat_min_shared_points: int = 15  # match map image pairs sharing this many SIFT points


def _intrinsics_key(c: CameraPose):
    return (c.width, c.height, round(c.fx, 6), round(c.fy, 6), round(c.cx, 6), round(c.cy, 6))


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


def build_map(images_dir, out, names_file=None, cameras_csv=None, align_csv=None,
              options: MapBuildOptions | None = None, overwrite: bool = False) -> Path:
    """Photos -> a map folder, in five stages (each a function below, each timed): extract
    (SIFT per photo), match (COLMAP database + pair matching and verification), reconstruct
    (incremental SfM), align (to ground-truth cameras, optional), write (per-image data, XFeat
    points, retrieval indexes, the manifest)."""
    opts = options or MapBuildOptions()
    images_dir = Path(images_dir)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    names = list_images(images_dir, names_file)
    known_cams, gt_cams = _check_inputs(images_dir, names, names_file, cameras_csv, align_csv, opts)
    log.info("building a map from %d images in %s", len(names), images_dir)

    with MapWriter(out, overwrite=overwrite) as writer, tempfile.TemporaryDirectory(prefix="egoreg-sfm-") as work:
        work = Path(work)
        t0 = time.perf_counter()
        feats, grays, names = extract(images_dir, names, known_cams, opts)
        timings["features_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        db_path = work / "database.db"
        method = match(db_path, images_dir, names, feats, known_cams, opts, work)
        timings["matching_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        rec, attempt, reg_names = reconstruct(db_path, images_dir, work, names, known_cams is not None, opts)
        timings["mapping_s"] = time.perf_counter() - t0

        alignment = None
        if gt_cams is not None:
            alignment = _align(rec, gt_cams)
            log.info("aligned to %s: centre RMS %.3f m, median rotation %.2f deg over %d cameras",
                     align_csv, alignment["center_rms_m"], alignment.get("rotation_median_deg", float("nan")),
                     alignment["cameras"])

        path = write(writer, rec, reg_names, names, feats, grays, opts, timings, t_start, attempt, method,
                     alignment, params={**asdict(opts), "images": str(images_dir),
                                        "cameras": str(cameras_csv) if cameras_csv else None,
                                        "intrinsics": "fixed from cameras file" if known_cams is not None
                                        else "estimated (SfM)",
                                        "align": str(align_csv) if align_csv else None})
    log.info("map written to %s in %.1f s", path, timings["total_s"])
    return path


def _check_inputs(images_dir: Path, names: list, names_file, cameras_csv, align_csv, opts: MapBuildOptions):
    """(intrinsics by name or None, ground-truth cameras or None); InputError on bad input."""
    unknown = [k for k in opts.features if k not in FEATURE_KINDS]
    if unknown or "sift" not in opts.features:
        raise InputError(f"--features must include sift (the SfM runs on it); unknown: {unknown}")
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


def extract(images_dir: Path, names: list, known_cams, opts: MapBuildOptions):
    """Stage 1: SIFT per photo -> (features by name, grey images by name, the readable names)."""
    sift = get_extractor("sift", max_keypoints=opts.sift_max_keypoints)
    feats, grays, names = {}, {}, list(names)
    for i, n in enumerate(list(names)):
        try:
            g = read_gray(images_dir / n)
        except InputError as exc:    # one unreadable photo costs that photo, not the build
            log.warning("skipping %s: %s", n, exc)
            names.remove(n)
            continue
        if known_cams is not None and (g.shape[1], g.shape[0]) != (known_cams[n].width, known_cams[n].height):
            raise InputError(f"{n}: image is {g.shape[1]}x{g.shape[0]} but cameras file says "
                             f"{known_cams[n].width}x{known_cams[n].height}")
        feats[n] = sift.extract(g)
        grays[n] = g  # for XFeat and the matchers' precomputed database extras
        if (i + 1) % 10 == 0 or i + 1 == len(names):
            log.info("  SIFT: %d/%d images (%d keypoints in the last)", i + 1, len(names), len(feats[n]))
    if len(names) < 2:
        raise InputError(f"a map needs at least 2 readable photos, {images_dir} has {len(names)}")
    return feats, grays, names


def _write_database(db_path: Path, images_dir: Path, names: list, feats: dict, known_cams, opts: MapBuildOptions):
    import pycolmap
    reader = pycolmap.ImageReaderOptions()
    mode = pycolmap.CameraMode.SINGLE if opts.single_camera else pycolmap.CameraMode.PER_IMAGE
    if known_cams is not None:
        groups = {_intrinsics_key(known_cams[n]) for n in names}
        if len(groups) == 1:
            mode = pycolmap.CameraMode.SINGLE
        reader.camera_model = "PINHOLE"
    pycolmap.Database.open(db_path).close()  # import_images needs an existing database
    pycolmap.import_images(db_path, images_dir, mode, names, reader)
    db = pycolmap.Database.open(db_path)
    try:
        images = {im.name: im for im in db.read_all_images()}
        done_cams = set()
        for n in names:
            im = images[n]
            if known_cams is not None and im.camera_id not in done_cams:
                c = known_cams[n]
                cam = db.read_camera(im.camera_id)
                cam.model = "PINHOLE"
                cam.params = [c.fx, c.fy, c.cx + COLMAP_PIXEL_OFFSET, c.cy + COLMAP_PIXEL_OFFSET]
                cam.has_prior_focal_length = True
                db.update_camera(cam)
                done_cams.add(im.camera_id)
            f = feats[n]
            kp = np.column_stack([f.keypoints + COLMAP_PIXEL_OFFSET, f.scales, f.orientations]).astype(np.float32)
            db.write_keypoints(im.image_id, kp)
            db.write_descriptors(im.image_id, pycolmap.FeatureDescriptors(
                pycolmap.FeatureExtractorType.SIFT, to_colmap_uint8(f.descriptors)))
    finally:
        db.close()


def match(db_path: Path, images_dir: Path, names: list, feats: dict, known_cams, opts: MapBuildOptions,
          work: Path) -> str:
    """Stage 2: the COLMAP database (cameras, keypoints, descriptors), then pair matching and
    two-view verification; returns the pairing mode used."""
    import pycolmap
    _write_database(db_path, images_dir, names, feats, known_cams, opts)
    method = opts.matching
    if method == "auto":
        method = "exhaustive" if len(names) <= opts.exhaustive_max_images else "retrieval"
    mopt = pycolmap.FeatureMatchingOptions()
    mopt.num_threads = opts.num_threads
    mopt.use_gpu = False
    log.info("matching image pairs (%s)", method)
    if method == "exhaustive":
        pycolmap.match_exhaustive(db_path, matching_options=mopt, device=pycolmap.Device.cpu)
    elif method == "sequential":
        popt = pycolmap.SequentialPairingOptions()
        popt.overlap = opts.sequential_overlap
        pycolmap.match_sequential(db_path, matching_options=mopt, pairing_options=popt,
                                  device=pycolmap.Device.cpu)
    elif method == "retrieval":
        pairs_file = work / "pairs.txt"
        _write_retrieval_pairs(pairs_file, names, [feats[n].descriptors for n in names],
                               opts.retrieval_pairs, opts.seed)
        popt = pycolmap.ImportedPairingOptions()
        popt.match_list_path = str(pairs_file)
        pycolmap.match_image_pairs(db_path, matching_options=mopt, pairing_options=popt,
                                   device=pycolmap.Device.cpu)
    else:
        raise InputError(f"unknown matching mode {opts.matching!r}")
    return method


def reconstruct(db_path: Path, images_dir: Path, work: Path, names: list, fixed: bool, opts: MapBuildOptions):
    """Stage 3: incremental SfM -> (reconstruction, initialisation used, registered names)."""
    rec, attempt = _incremental_mapping(db_path, images_dir, work, len(names), fixed, opts)
    reg_names = sorted(rec.images[i].name for i in rec.reg_image_ids())
    log.info("reconstruction: %d/%d images registered, %d 3D points (%s initialisation)",
             len(reg_names), len(names), rec.num_points3D(), attempt)
    if len(reg_names) < 2:
        raise MapError("structure from motion failed: fewer than 2 images registered; check that the "
                       "photos overlap and are sharp")
    return rec, attempt, reg_names


def write(writer: MapWriter, rec, reg_names: list, names: list, feats: dict, grays: dict, opts: MapBuildOptions,
          timings: dict, t_start: float, attempt: str, method: str, alignment, params: dict) -> Path:
    """Stage 5 (after the optional alignment, stage 4): per-image data (cameras, keypoints with
    their 3D point ids), XFeat points triangulated at the SfM poses, retrieval indexes, manifest."""
    db_cams, point_ids = [], {}
    for n in reg_names:
        im = rec.find_image_with_name(n)
        db_cams.append(_recon_camera_to_pose(n, rec.cameras[im.camera_id], im.cam_from_world()))
        pid = np.full(len(feats[n]), -1, np.int64)
        for j, p2 in enumerate(im.points2D):
            if p2.has_point3D():
                pid[j] = p2.point3D_id
        point_ids[n] = pid
    ids = np.array(sorted(rec.point3D_ids()), np.int64)
    xyz = np.array([rec.points3D[int(i)].xyz for i in ids], np.float64).reshape(-1, 3)
    track = np.array([rec.points3D[int(i)].track.length() for i in ids], np.int64)

    kinds = {"sift": ([feats[n] for n in reg_names], [point_ids[n] for n in reg_names])}
    xfeat_stats = None
    if "xfeat" in opts.features:
        t0 = time.perf_counter()
        xf, xpid, xxyz, xtrack, xfeat_stats = _xfeat_points(rec, reg_names, grays, opts,
                                                            first_id=int(ids.max(initial=0)) + 1)
        kinds["xfeat"] = ([xf[n] for n in reg_names], [xpid[n] for n in reg_names])
        ids = np.concatenate([ids, np.arange(len(xxyz), dtype=np.int64) + int(ids.max(initial=0)) + 1])
        xyz = np.concatenate([xyz, xxyz])
        track = np.concatenate([track, xtrack])
        timings["xfeat_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    writer.write_reconstruction(rec)
    writer.write_cameras(db_cams)
    writer.save_npz("points3D.npz", {"ids": ids, "xyz": xyz, "track_length": track})
    for kind, (fl, pl) in kinds.items():
        writer.write_features(kind, reg_names, fl, pl,
                              extras=_db_extras(kind, [grays[n] for n in reg_names], fl))
    retrieval_info = {}
    for kind, (fl, _) in kinds.items():
        retrieval_info[kind] = _write_retrieval(writer, kind, [f.descriptors for f in fl], opts.seed)
    timings["index_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    stats = {
        "input_images": len(names), "registered_images": len(reg_names),
        "unregistered": sorted(set(names) - set(reg_names)),
        "points3D": int(len(ids)), "mean_track_length": float(track.mean()) if len(track) else 0.0,
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
        "initialisation": attempt, "matching": method, "timings": timings,
    }
    if xfeat_stats is not None:
        stats["xfeat"] = xfeat_stats
    return writer.commit(features=list(kinds), parameters=params, stats=stats,
                         alignment=alignment, retrieval=retrieval_info,
                         frame="ground truth (aligned)" if alignment else "SfM (arbitrary similarity)")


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
            rec = max(recs.values(), key=lambda r: r.num_reg_images())
            if best is None or rec.num_reg_images() > best.num_reg_images():
                best, best_attempt = rec, attempt
        if best is not None and best.num_reg_images() >= opts.min_registered_fraction * n_images:
            break
        log.info("  %s initialisation registered %d/%d images", attempt,
                 best.num_reg_images() if best else 0, n_images)
    if best is None:
        raise MapError("structure from motion failed: no initial image pair found, even with a relaxed "
                       "initialisation; the photos may not overlap enough")
    return best, best_attempt


def _db_extras(kind: str, images: list, feats: list) -> dict:
    """Per-keypoint arrays the matchers want precomputed for database images (the paper's
    context descriptors), concatenated in the features file's order."""
    from ..matchers import get_matcher
    t0 = time.perf_counter()
    per_image = [get_matcher("eq4", features=kind).db_extras(g, f) for g, f in zip(images, feats)]
    if not per_image or not per_image[0]:
        return {}
    out = {k: np.concatenate([e[k] for e in per_image]) for k in per_image[0]}
    log.info("  %s: context descriptors of %d database keypoints (%.1f s)", kind,
             sum(len(f) for f in feats), time.perf_counter() - t0)
    return out


def _xfeat_points(rec, names: list, grays: dict, opts: MapBuildOptions, first_id: int):
    """XFeat keypoints of the map images and their 3D points, triangulated with the SfM poses
    held fixed from XFeat matches between covisible map images. Point ids start at first_id
    (after the SIFT points')."""
    from ..features import get_extractor
    from ..matchers import DbImage, QueryFrame, get_matcher
    from .triangulation import covisible_pairs, triangulate_features
    ext = get_extractor("xfeat", max_keypoints=opts.xfeat_max_keypoints, max_image_size=opts.xfeat_max_size)
    feats = {}
    for i, n in enumerate(names):
        feats[n] = ext.extract(grays[n])
        if (i + 1) % 10 == 0 or i + 1 == len(names):
            log.info("  XFeat: %d/%d images", i + 1, len(names))
    pairs = [(a, b) for a, b, _ in covisible_pairs(rec, min_shared=opts.xfeat_min_shared_points)]
    matcher = get_matcher(opts.xfeat_matcher)
    matches = {}
    for k, (a, b) in enumerate(pairs):
        matches[(a, b)] = matcher.match(QueryFrame(image=grays[a], features=feats[a], name=a),
                                        DbImage(name=b, features=feats[b], image=grays[b],
                                                point3D_ids=np.full(len(feats[b]), -1, np.int64)))
        if (k + 1) % 20 == 0 or k + 1 == len(pairs):
            log.info("  XFeat matching (%s): %d/%d covisible pairs", opts.xfeat_matcher, k + 1, len(pairs))
    tri = triangulate_features(rec, feats, matches)
    pids = {n: np.where(tri.point3D_ids[n] >= 0, tri.point3D_ids[n] + first_id, -1).astype(np.int64)
            for n in names}
    total = sum(len(f) for f in feats.values())
    stats = {"keypoints": int(total), "with_3D_point": tri.num_observations, "points3D": int(len(tri.xyz)),
             "pairs_matched": len(pairs), "verified_matches": int(tri.verified_matches),
             "matcher": opts.xfeat_matcher, "max_image_size": opts.xfeat_max_size}
    log.info("  XFeat: %d of %d keypoints got a 3D point (%d points)", tri.num_observations, total, len(tri.xyz))
    return feats, pids, tri.xyz, tri.track_lengths, stats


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
    rec.transform(pycolmap.Sim3d(sim.matrix()))
    res = alignment_residuals(sim, c_src, c_dst, R_src, R_dst)
    res["scale"] = float(sim.scale)
    return res


def _write_retrieval(writer: MapWriter, kind: str, descs: list, seed: int) -> dict:
    from ..retrieval.visual_words import RetrievalIndex, Vocabulary
    allx = np.concatenate(descs) if descs else np.zeros((0, 1), np.float32)
    vocab = Vocabulary.train(allx, seed=seed)
    index = RetrievalIndex.build(vocab, descs)
    writer.save_npz(f"retrieval/{kind}.npz", index.to_arrays())
    return {"words": vocab.num_words, "vocabulary": "k-means on this map's own database descriptors",
            "weighting": "tf-idf, L2-normalised, cosine score (inverted file)"}


def _write_retrieval_pairs(path: Path, names: list, descs: list, per_image: int, seed: int) -> None:
    """Pairs for large collections: each image with its top-N retrieval neighbours."""
    from ..retrieval.visual_words import RetrievalIndex, Vocabulary
    index = RetrievalIndex.build(Vocabulary.train(np.concatenate(descs), seed=seed), descs)
    pairs = set()
    for i, d in enumerate(descs):
        top, _ = index.query(d, per_image + 1)
        for j in top:
            if j != i:
                pairs.add(tuple(sorted((names[i], names[int(j)]))))
    path.write_text("".join(f"{a} {b}\n" for a, b in sorted(pairs)))

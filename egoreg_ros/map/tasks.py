"""The parallel work of a map build, as plain functions of bytes and arrays (Ray tasks or
in-process calls, see ``egoreg_ros.parallel``): per-image feature extraction, SIFT matching
with geometric verification of image pairs, XFeat matching of covisible pairs.

SIFT pair matching follows COLMAP's CPU matcher (``SiftMatchingOptions``): nearest neighbour
by descriptor angle, kept when the angle is below ``max_distance`` (0.7 rad), below
``max_ratio`` (0.8) times the second-nearest's, and when the two are each other's nearest
(cross check). Verification is pycolmap's ``estimate_two_view_geometry`` (F / E / H in
LO-RANSAC, seeded) with each image's camera as the database holds it, as COLMAP's own
matching commands run it.
"""
from __future__ import annotations

import numpy as np

from ..parallel import resolve_many

COLMAP_PIXEL_OFFSET = 0.5
_MODELS: dict = {}


# ---------------------------------------------------------------- extraction
def extract_task(where: str, data: bytes, conf: dict) -> dict:
    """Decode one image (``where``: its path, for the error) and return its features (and
    matchers' extras) as arrays: ``<kind>.<field>`` for each kind in conf["kinds"],
    ``<kind>.extra.<key>``, ``size``; ``{"error": reason}`` when it does not decode."""
    from ..features import get_extractor
    from ..io.files import InputError
    from ..io.images import decode_gray
    from ..matchers import get_matcher
    try:
        g = decode_gray(data, where)
    except InputError as exc:
        return {"error": str(exc)}
    out = {"size": np.array([g.shape[1], g.shape[0]], np.int64)}
    for kind in conf["kinds"]:
        key = ("extractor", kind, tuple(sorted(conf[kind].items())))
        ext = _MODELS.get(key)
        if ext is None:
            ext = _MODELS[key] = get_extractor(kind, **conf[kind])
        f = _canonical_order(ext.extract(g))
        for fld in ("keypoints", "scales", "orientations", "scores"):
            out[f"{kind}.{fld}"] = getattr(f, fld)
        out[f"{kind}.descriptors"] = f.descriptors.astype(np.float16)
        if conf.get("extras", True):
            mkey = ("matcher", kind)
            m = _MODELS.get(mkey)
            if m is None:
                m = _MODELS[mkey] = get_matcher("eq4", features=kind)
            for k, v in m.db_extras(g, f).items():
                out[f"{kind}.extra.{k}"] = v
    return out


def _canonical_order(f):
    """Keypoints by decreasing score, ties by position: the same order whatever the thread
    count of the extractor (OpenCV's parallel detection may list equal responses differently)."""
    if len(f) == 0:
        return f
    order = np.lexsort((f.keypoints[:, 1], f.keypoints[:, 0], -f.scores))
    return f.subset(order)


# ---------------------------------------------------------------- SIFT pairs
def sift_matches(d1: np.ndarray, d2: np.ndarray, max_ratio: float = 0.8, max_distance: float = 0.7,
                 cross_check: bool = True) -> np.ndarray:
    """(M, 2) COLMAP-style matches between unit descriptors (angle distance, ratio, cross check)."""
    if len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), np.int64)
    sim = d1 @ d2.T
    rows = np.arange(len(d1))
    nn = np.argmax(sim, axis=1)
    s1 = sim[rows, nn].copy()
    back = np.argmax(sim, axis=0) if cross_check else None   # d2's nearest in d1 (same matrix)
    sim[rows, nn] = -np.inf
    s2 = sim.max(axis=1)
    a1 = np.arccos(np.clip(s1, -1.0, 1.0))
    a2 = np.arccos(np.clip(s2, -1.0, 1.0))
    keep = (a1 <= max_distance) & (a1 < max_ratio * a2)
    if cross_check:
        keep &= back[nn] == rows
    return np.stack([rows[keep], nn[keep]], axis=1).astype(np.int64)


def camera_from_tuple(t):
    import pycolmap
    model, w, h, params, prior = t
    cam = pycolmap.Camera(model=model, width=int(w), height=int(h), params=list(params))
    cam.has_prior_focal_length = bool(prior)
    return cam


def tvg_to_dict(g) -> dict:
    out = {"config": int(g.config), "inlier_matches": np.asarray(g.inlier_matches, np.uint32).reshape(-1, 2),
           "F": np.asarray(g.F, np.float64), "E": np.asarray(g.E, np.float64), "H": np.asarray(g.H, np.float64),
           "tri_angle": float(g.tri_angle)}
    if g.cam2_from_cam1 is not None:
        out["quat"] = np.asarray(g.cam2_from_cam1.rotation.quat, np.float64)
        out["trans"] = np.asarray(g.cam2_from_cam1.translation, np.float64)
    return out


def tvg_from_dict(d):
    import pycolmap
    kw = dict(config=pycolmap.TwoViewGeometryConfiguration(int(d["config"])),
              inlier_matches=np.asarray(d["inlier_matches"], np.uint32).reshape(-1, 2),
              F=d["F"], E=d["E"], H=d["H"], tri_angle=float(d["tri_angle"]))
    if "quat" in d:
        kw["cam2_from_cam1"] = pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(d["quat"])), np.asarray(d["trans"]))
    return pycolmap.TwoViewGeometry(**kw)


def match_pairs_task(pairs: list, cameras: dict, handles: list, conf: dict) -> list:
    """Match and verify image pairs. ``pairs``: (name_a, name_b) with a's image id < b's;
    ``cameras``: name -> camera tuple; ``handles``: (name, put handle of (keypoints in OpenCV
    pixels, descriptors float16)). Returns per pair (a, b, matches (M, 2), verified geometry
    as a dict or None)."""
    import pycolmap
    names = [n for n, _ in handles]
    feats = dict(zip(names, resolve_many([h for _, h in handles])))
    cache: dict = {}

    def desc(n):
        if n not in cache:
            cache[n] = np.asarray(feats[n][1], np.float32)
        return cache[n]

    opts = pycolmap.TwoViewGeometryOptions()
    opts.ransac.random_seed = int(conf.get("seed", 0))
    opts.ransac.num_threads = 1
    out = []
    for a, b in pairs:
        m = sift_matches(desc(a), desc(b), conf["max_ratio"], conf["max_distance"], True)
        if len(m) < conf["min_num_matches"]:
            out.append((a, b, m, None))
            continue
        kpa = np.asarray(feats[a][0], np.float64) + COLMAP_PIXEL_OFFSET
        kpb = np.asarray(feats[b][0], np.float64) + COLMAP_PIXEL_OFFSET
        g = pycolmap.estimate_two_view_geometry(camera_from_tuple(cameras[a]), kpa, camera_from_tuple(cameras[b]),
                                                kpb, m.astype(np.uint32), opts)
        d = tvg_to_dict(g)
        out.append((a, b, m, d if len(d["inlier_matches"]) >= conf["min_num_inliers"] else None))
    return out


# ---------------------------------------------------------------- XFeat pairs
def xfeat_match_task(pairs: list, handles: list, matcher: str) -> list:
    """XFeat matches of covisible map-image pairs: per pair (a, b, (M, 2) indices)."""
    from ..features.base import Features
    from ..matchers import DbImage, QueryFrame, get_matcher
    names = [n for n, _ in handles]
    vals = dict(zip(names, resolve_many([h for _, h in handles])))
    key = ("xfeat-matcher", matcher)
    m = _MODELS.get(key)
    if m is None:
        m = _MODELS[key] = get_matcher(matcher)
    feats = {}
    for n, (kp, desc, size) in vals.items():
        k = len(kp)
        feats[n] = Features(np.asarray(kp, np.float32), np.ones(k, np.float32), np.zeros(k, np.float32),
                            np.asarray(desc, np.float32), np.ones(k, np.float32), tuple(int(v) for v in size), "xfeat")
    out = []
    for a, b in pairs:
        fa, fb = feats[a], feats[b]
        mm = m.match(QueryFrame(image=None, features=fa, name=a),
                     DbImage(name=b, features=fb, point3D_ids=np.full(len(fb), -1, np.int64)))
        out.append((a, b, np.asarray(mm, np.int64).reshape(-1, 2)))
    return out

"""``egoreg bench match``: matching quality per method, like the paper's Table 2.

Two sources, either or both:
- ``--pairs DIR``: WxBS-format pairs (``<CATEGORY>_<name>/01.*, 02.*, corrs.txt``), scored as
  ``../shared/data/README.md`` defines (``pair_scoring``): matches, inliers (GT epipolar
  distance < 4 px), ratio, F success (MAGSAC 1 px, mean error over the GT < 10 px) and the
  oracle figure (GT correspondences with a detected keypoint within 4 px in both images).
  Image 01 is the query. WGLBS pairs count as day/night, WGBS/WGABS as day controls.
  ``sp_temp`` is reported as n/a: a pair has no sequence.
- ``--video DIR``: a sequence folder with ``images/``, ``images_night/`` and ``cameras.csv``
  (e.g. ``video/kitti-snippet-1``): every ``--step``-th frame T of ``images/`` (day) or
  ``images_night/`` (night) is the query, with the K frames before it as its window, and the
  day frame T + ``--offset`` the database image; F_gt comes from the two ground-truth cameras;
  same inlier rule (no F success or oracle: there are no annotated correspondences).
Methods match the keypoints of their feature family: SIFT (``--max-keypoints`` per image)
for ``sift`` and the paper's variants, XFeat (``--xfeat-max-size``) for ``xfeat`` and
``xfeat_lg``; ``METHOD@xfeat`` runs an embedding variant over XFeat keypoints and descriptors
(e.g. ``eq4@xfeat``). The embedding variants build their graph on all keypoints, or on the
strongest ``--graph-keypoints`` of each side (the localizer caps its graphs at 1024 per side
for speed). The oracle figure is given per feature family.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from ..io.files import InputError, atomic_write_text
from ..io.images import read_gray
from ..eval.pairs import (PairScore, fundamental_8point, fundamental_from_cameras, inlier_mask, list_pairs,
    load_pair, oracle_count, random_inlier_ratio, score_matches)
from ..matchers import EMBEDDING_METHODS, FEATURE_KINDS, METHODS

log = logging.getLogger(__name__)


def parse_method(spec: str) -> tuple[str, str]:
    """``METHOD`` or ``METHOD@FEATURES`` (an embedding variant over another feature family)."""
    name, _, kind = spec.partition("@")
    if name not in METHODS or (kind and (name not in EMBEDDING_METHODS or kind not in FEATURE_KINDS)):
        raise ValueError(f"unknown method {spec!r}; choose from {', '.join(METHODS)} (embedding variants "
                         "also as METHOD@xfeat)")
    return name, kind


def register(bsub) -> None:
    p = bsub.add_parser("match", help="matching benchmark (WxBS pairs, video day/night)",
                        description=__doc__.split("\n\n", 1)[1],
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", metavar="DIR", help="folder of WxBS-format pairs")
    p.add_argument("--video", metavar="DIR", help="sequence folder with images/, images_night/, cameras.csv")
    p.add_argument("--methods", default=",".join(METHODS), help="comma-separated (default: all)")
    p.add_argument("--max-keypoints", type=int, default=4000, help="SIFT keypoints per image (default 4000)")
    p.add_argument("--xfeat-max-size", type=int, default=1024,
                   help="XFeat input resolution, longer side (default 1024)")
    p.add_argument("--graph-keypoints", type=int, default=0,
                   help="embedding graph: strongest keypoints per side (default 0: all, the keypoints "
                        "sift matches; the localizer's matcher default is 1024)")
    p.add_argument("--window-length", type=int, default=5, help="K for sp_temp on --video (default 5)")
    p.add_argument("--offset", type=int, default=2, help="--video: database frame = T + offset (default 2)")
    p.add_argument("--step", type=int, default=5, help="--video: every step-th frame is a query (default 5)")
    p.add_argument("--ratio", type=float, default=0.8)
    p.add_argument("--eig-tol", type=float, default=None,
                   help="ARPACK tolerance of the embedding variants (0: exact dense LAPACK; "
                        "default: the matcher's)")
    p.add_argument("--out", help="write the tables (markdown) here")
    p.add_argument("--json", help="write per-pair results (JSON) here")
    p.set_defaults(func=run)


def _matchers(methods, graph_keypoints, window_length, ratio, eig_tol=None):
    from ..matchers import matcher_class
    out = {}
    for spec in methods:
        name, kind = parse_method(spec)
        cls = matcher_class(name)
        conf = {"ratio": ratio, "max_query_keypoints": graph_keypoints, "max_db_keypoints": graph_keypoints,
                "window_length": window_length, "features": kind or "sift"}
        if eig_tol is not None:
            conf["eig_tol"] = eig_tol
        out[spec] = cls(**{k: v for k, v in conf.items() if k in cls.default_conf})
    return out


class FeatureCache:
    """Features of each image per feature family, extracted once."""

    def __init__(self, sift_max_keypoints: int, xfeat_max_size: int):
        from ..features import get_extractor
        self._make = {"sift": lambda: get_extractor("sift", max_keypoints=sift_max_keypoints),
                      "xfeat": lambda: get_extractor("xfeat", max_image_size=xfeat_max_size)}
        self._extractors, self._feats = {}, {}

    def get(self, kind: str, key, image):
        if (kind, key) not in self._feats:
            if kind not in self._extractors:
                self._extractors[kind] = self._make[kind]()
            self._feats[(kind, key)] = self._extractors[kind].extract(image)
        return self._feats[(kind, key)]


def _pixel_matches(pairs, fq, fd) -> np.ndarray:
    return np.hstack([fq.keypoints[pairs[:, 0]], fd.keypoints[pairs[:, 1]]]).astype(np.float64)


def run_pairs(root, methods, features: FeatureCache, graph_keypoints, ratio, eig_tol=None) -> list[dict]:
    from ..matchers import DbImage, QueryFrame
    matchers = _matchers(methods, graph_keypoints, 0, ratio, eig_tol)
    kinds = sorted({m.feature_kind for m in matchers.values()}, key=lambda k: k != "sift")
    rows = []
    for d in list_pairs(root):
        pr = load_pair(d)
        F_gt = fundamental_8point(pr.corrs[:, :2], pr.corrs[:, 2:])
        fs = {k: (features.get(k, (d, 1), pr.image1), features.get(k, (d, 2), pr.image2)) for k in kinds}
        f1, f2 = fs[kinds[0]]
        g1, g2 = (np.argsort(-f.scores, kind="stable")[:graph_keypoints or None] for f in (f1, f2))
        row = {"pair": pr.name, "category": pr.category, "gt": len(pr.corrs),
               "keypoints": {k: [len(a), len(b)] for k, (a, b) in fs.items()},
               "oracle": {k: oracle_count(pr.corrs, a.keypoints, b.keypoints) for k, (a, b) in fs.items()},
               "oracle_graph": oracle_count(pr.corrs, f1.keypoints[g1], f2.keypoints[g2]),
               "chance": random_inlier_ratio(F_gt, f1.keypoints, f2.keypoints),
               "methods": {}}
        for m, matcher in matchers.items():
            if matcher.needs_tracks:
                row["methods"][m] = None           # a pair has no sequence
                continue
            f1, f2 = fs[matcher.feature_kind]
            query = QueryFrame(image=pr.image1, features=f1, name=pr.name)
            db = DbImage(name=pr.name, features=f2, point3D_ids=np.arange(len(f2)), image=pr.image2)
            t0 = time.perf_counter()
            pairs = matcher.match(query, db)
            s = score_matches(F_gt, _pixel_matches(pairs, f1, f2), pr.corrs)
            row["methods"][m] = {"matches": s.matches, "inliers": s.inliers, "ratio": s.ratio,
                                 "f_success": s.f_success, "f_error": s.f_error,
                                 "seconds": time.perf_counter() - t0}
        log.info("%s: %s", pr.name, {m: (v["matches"], v["inliers"]) if v else None
                                     for m, v in row["methods"].items()})
        rows.append(row)
    return rows


def run_video(root, methods, features: FeatureCache, graph_keypoints, window_length, offset, step, ratio,
              eig_tol=None) -> list[dict]:
    from ..io.cameras import read_cameras_csv
    from ..frontend.window import tracks_through
    from ..matchers import DbImage, QueryFrame
    root = Path(root)
    cams = read_cameras_csv(root / "cameras.csv")
    names = sorted(cams)
    for sub in ("images", "images_night"):
        if not (root / sub).is_dir():
            raise InputError(f"{root}: no {sub}/ folder")
    matchers = _matchers(methods, graph_keypoints, window_length, ratio, eig_tol)
    kinds = sorted({m.feature_kind for m in matchers.values()}, key=lambda k: k != "sift")
    rows = []
    for cond, sub in (("day", "images"), ("night", "images_night")):
        for t in range(window_length, len(names) - offset, step):
            qn, dn = names[t], names[t + offset]
            img_q = read_gray(root / sub / qn)
            img_d = read_gray(root / "images" / dn)
            prev = [read_gray(root / sub / names[t - p]) for p in range(1, window_length + 1)]
            F_gt = fundamental_from_cameras(cams[qn], cams[dn])
            views = {}
            for k in kinds:
                fq, fd = features.get(k, (sub, qn), img_q), features.get(k, ("images", dn), img_d)
                tracks = tracks_through(list(prev[::-1]) + [img_q], fq.keypoints)
                views[k] = (QueryFrame(image=img_q, features=fq, tracks=tracks, name=qn),
                            DbImage(name=dn, features=fd, point3D_ids=np.arange(len(fd)), image=img_d))
            q0 = views[kinds[0]][0]
            row = {"pair": f"{qn}->{dn}", "category": cond,
                   "keypoints": {k: [len(q.features), len(d.features)] for k, (q, d) in views.items()},
                   "tracked": int(q0.tracks.valid.sum()), "methods": {}}
            for m, matcher in matchers.items():
                query, db = views[matcher.feature_kind]
                fq, fd = query.features, db.features
                t0 = time.perf_counter()
                pairs = matcher.match(query, db)
                xy = _pixel_matches(pairs, fq, fd)
                inl = int(inlier_mask(F_gt, xy).sum())
                s = PairScore(len(xy), inl, False, float("inf"))
                row["methods"][m] = {"matches": s.matches, "inliers": s.inliers, "ratio": s.ratio,
                                     "seconds": time.perf_counter() - t0}
            log.info("%s %s (tracked %d): %s", cond, row["pair"], row["tracked"],
                     {m: (v["matches"], v["inliers"]) for m, v in row["methods"].items()})
            rows.append(row)
    return rows


# ------------------------------------------------------------------ tables
def _cell(v, with_f=True) -> str:
    if v is None:
        return "n/a"
    s = f"{v['matches']} / {v['inliers']} / {v['ratio']:.2f}"
    if with_f and "f_success" in v:
        s += " F" if v["f_success"] else ""
    return s


def _summary(rows, methods, group) -> list[str]:
    out = []
    for g in group:
        sel = [r for r in rows if r["category"] in g[1]]
        if not sel:
            continue
        cells = []
        for m in methods:
            vals = [r["methods"][m] for r in sel if r["methods"].get(m) is not None]
            if not vals:
                cells.append("n/a")
                continue
            mt = np.mean([v["matches"] for v in vals])
            il = np.mean([v["inliers"] for v in vals])
            ratio = il / mt if mt else 0.0
            fs = sum(bool(v.get("f_success")) for v in vals)
            cell = f"{mt:.1f} / {il:.1f} / {ratio:.3f}"
            if any("f_success" in v for v in vals):
                cell += f" / F {fs}/{len(vals)}"
            cells.append(cell)
        out.append(f"| **{g[0]}** (mean of {len(sel)}) | " + " | ".join(cells) + " |")
    return out


def pairs_table(rows, methods) -> str:
    head = ("| pair | GT | oracle (all / graph kp) | chance ratio | " + " | ".join(methods) + " |\n"
            "|---|---|---|---|" + "---|" * len(methods))
    lines = [head]
    for r in rows:
        oracle = " ".join(f"{k} {v}" for k, v in r["oracle"].items())
        lines.append(f"| {r['pair']} | {r['gt']} | {oracle} / {r['oracle_graph']} | {r['chance']:.3f} | "
                     + " | ".join(_cell(r["methods"].get(m)) for m in methods) + " |")
    lines += [l.replace("| **", "| | | | **", 1) for l in _summary(rows, methods, [
        ("night (WGLBS)", {"WGLBS"}), ("day controls (WGBS, WGABS)", {"WGBS", "WGABS"})])]
    return "\n".join(lines)


def video_table(rows, methods) -> str:
    head = ("| query -> db | tracked | " + " | ".join(methods) + " |\n"
            "|---|---|" + "---|" * len(methods))
    lines = [head]
    for r in rows:
        lines.append(f"| {r['category']} {r['pair']} | {r['tracked']} | "
                     + " | ".join(_cell(r["methods"].get(m), False) for m in methods) + " |")
    lines += [l.replace("| **", "| | **", 1) for l in _summary(rows, methods, [("day", {"day"}), ("night", {"night"})])]
    return "\n".join(lines)


def run(args) -> int:
    from ..cli import CliError
    if not args.pairs and not args.video:
        raise CliError("give --pairs DIR and/or --video DIR")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    try:
        for m in methods:
            parse_method(m)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    features = FeatureCache(args.max_keypoints, args.xfeat_max_size)
    report, results = [], {}
    legend = ("cells: matches / inliers / inlier ratio (+ F: F recovered); summary rows: mean "
              "matches / mean inliers / ratio of the means / F successes; chance ratio: inlier "
              "ratio of random keypoint pairs")
    if args.pairs:
        rows = run_pairs(args.pairs, methods, features, args.graph_keypoints, args.ratio, args.eig_tol)
        results["pairs"] = rows
        report += [f"### WxBS pairs ({args.pairs}, graph keypoints per side: {args.graph_keypoints or 'all'})",
                   "", legend, "", pairs_table(rows, methods), ""]
    if args.video:
        rows = run_video(args.video, methods, features, args.graph_keypoints, args.window_length,
                         args.offset, args.step, args.ratio, args.eig_tol)
        results["video"] = rows
        report += [f"### Video day/night ({args.video}, db = T+{args.offset}, K = {args.window_length}, "
                   f"graph keypoints per side: {args.graph_keypoints or 'all'})",
                   "", legend, "", video_table(rows, methods), ""]
    text = "\n".join(report)
    print(text)
    if args.out:
        atomic_write_text(args.out, text + "\n")
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=1, default=float) + "\n")
    return 0

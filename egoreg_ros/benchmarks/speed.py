"""``egoreg bench speed``: time of the embedding matchers for one query against its K database images.

Setup, from a scene folder with ``images/`` (the database, day) and ``images_night/`` (query
sources), e.g. ``registration/castle-P30``:
- database: the first ``--db-images`` (default 25, the paper's retrieval K) of ``images/`` at
  their own resolution, SIFT (4000) and context descriptors precomputed as the map builder
  does (not timed per query; reported per image). Every keypoint counts as having a 3D point,
  so the database side of each graph is capped at the matcher's ``max_db_keypoints`` (1024), a
  typical count of keypoints with a 3D point per map image;
- queries: ``--queries`` night images resized and cropped to ``--size`` (640x480); the window
  for ``sp_temp`` is a simulated pan of K frames before the query (crops shifted 4 px/frame),
  tracked by pyramidal LK (timed separately: the window belongs to the front end).
Per query and method: wall and CPU time of matching against all database images (query side
once, then affinities, eigenproblem and assignment per database image), with the stage
breakdown. Run with OPENBLAS_NUM_THREADS=1 to measure one core.
"""
from __future__ import annotations

import argparse
import logging
import time

import cv2
import numpy as np

from ..io.files import InputError, atomic_write_text
from ..io.images import list_images, read_gray

log = logging.getLogger(__name__)

STAGES = ("query_context", "query_graph", "affinity", "eigen", "assignment")


def register(bsub) -> None:
    p = bsub.add_parser("speed", help="time of the embedding matchers per query vs 25 database images",
                        description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", required=True, metavar="DIR", help="folder with images/ and images_night/")
    p.add_argument("--methods", default="sift,torki,eq4,sp,sp_temp")
    p.add_argument("--db-images", type=int, default=25)
    p.add_argument("--queries", type=int, default=5)
    p.add_argument("--size", default="640x480", help="query frame size WxH (default 640x480)")
    p.add_argument("--window-length", type=int, default=5)
    p.add_argument("--graph-keypoints", type=int, default=0,
                   help="keypoints per side of the embedding graph (default: the matcher's, 1024)")
    p.add_argument("--subspace", type=int, default=0, metavar="N",
                   help="also compare, for the first query and N database images, the embedding's eigen-"
                        "subspace at the matcher's tolerance with the exact one and with another start vector")
    p.add_argument("--out", help="write the table (markdown) here")
    p.set_defaults(func=run)


def _frame(img: np.ndarray, size, shift=(0, 0)) -> np.ndarray:
    """Resize ``img`` to cover ``size`` (+ room for the pan) and crop, shifted by ``shift``."""
    w, h = size
    s = max((w + 40) / img.shape[1], (h + 40) / img.shape[0])
    big = cv2.resize(img, (int(round(img.shape[1] * s)), int(round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    x0 = (big.shape[1] - w) // 2 - shift[0]
    y0 = (big.shape[0] - h) // 2 - shift[1]
    return np.ascontiguousarray(big[y0:y0 + h, x0:x0 + w])


def run(args) -> int:
    from ..cli import CliError
    from ..frontend.window import tracks_through
    from ..features import get_extractor
    from ..matchers import DbImage, QueryFrame, get_matcher
    from pathlib import Path
    scene = Path(args.scene)
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise CliError(f"--size must be WxH, got {args.size!r}") from None
    db_names = list_images(scene / "images")[:args.db_images]
    q_names = list_images(scene / "images_night")
    if len(q_names) < args.queries:
        raise InputError(f"{scene}/images_night: {len(q_names)} images, {args.queries} queries asked")
    q_names = q_names[::max(1, len(q_names) // args.queries)][:args.queries]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    conf = {"window_length": args.window_length}
    if args.graph_keypoints:
        conf.update(max_query_keypoints=args.graph_keypoints, max_db_keypoints=args.graph_keypoints)
    matchers = {m: get_matcher(m, **(conf if m != "sift" else {})) for m in methods}
    sift = get_extractor("sift")

    t0 = time.perf_counter()
    db = []
    for n in db_names:
        img = read_gray(scene / "images" / n)
        f = sift.extract(img)
        d = DbImage(n, f, np.arange(len(f)))
        for m in matchers.values():
            d.extras.update(m.db_extras(img, f))
        db.append(d)
    db_seconds = (time.perf_counter() - t0) / len(db)

    per = {m: {"wall": [], "cpu": [], "matches": []} for m in methods}
    feat_s, klt_s = [], []
    for qn in q_names:
        src = read_gray(scene / "images_night" / qn)
        cur = _frame(src, (w, h))
        prev = [_frame(src, (w, h), (4 * p, 2 * p)) for p in range(1, args.window_length + 1)]
        t = time.perf_counter()
        f = sift.extract(cur)
        feat_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        tracks = tracks_through(list(prev[::-1]) + [cur], f.keypoints)
        klt_s.append(time.perf_counter() - t)
        for m, matcher in matchers.items():
            q = QueryFrame(cur, f, tracks=tracks, name=qn)
            tw, tc = time.perf_counter(), time.process_time()
            n = sum(len(matcher.match(q, d)) for d in db)
            per[m]["wall"].append(time.perf_counter() - tw)
            per[m]["cpu"].append(time.process_time() - tc)
            per[m]["matches"].append(n)
        log.info("%s: %s", qn, {m: round(v["wall"][-1], 2) for m, v in per.items()})

    nq = len(q_names)
    gk = next((mt.conf["max_query_keypoints"] for mt in matchers.values() if "max_query_keypoints" in mt.conf), 0)
    lines = [f"### Speed: {nq} queries of {w}x{h} from {scene}/images_night vs {len(db)} database images"
             f" (graph: {gk} keypoints per side)",
             "",
             f"query SIFT extraction: median {np.median(feat_s):.3f} s; KLT window (K={args.window_length}, "
             f"front end): median {np.median(klt_s):.3f} s; per database image at map build (SIFT + "
             f"context): {db_seconds:.2f} s",
             "",
             "| method | median wall s / query | max | median CPU s | " + " | ".join(STAGES) + " | matches / query |",
             "|---|---|---|---|" + "---|" * len(STAGES) + "---|"]
    for m, v in per.items():
        tm = getattr(matchers[m], "timings", {})
        stages = " | ".join(f"{tm.get(s, 0.0) / nq:.3f}" if s in tm else "-" for s in STAGES)
        lines.append(f"| {m} | {np.median(v['wall']):.3f} | {np.max(v['wall']):.3f} | {np.median(v['cpu']):.3f} | "
                     f"{stages} | {np.mean(v['matches']):.0f} |")
    ctx = next((mt._context for mt in matchers.values() if getattr(mt, "_context", None) is not None), None)
    if ctx is not None:
        lines += ["", f"context descriptors: {ctx.dim} float32 = {ctx.dim * 4} bytes per keypoint, "
                  f"{ctx.dim * 4 * 1000 / 1024:.0f} KiB per 1,000 keypoints"]
    if args.subspace:
        lines += ["", *_subspace_lines(matchers, q_names[0], scene, (w, h), sift, db[:args.subspace])]
    text = "\n".join(lines)
    print(text)
    if args.out:
        atomic_write_text(args.out, text + "\n")
    return 0


def _subspace_lines(matchers, qn, scene, size, sift, db) -> list[str]:
    """The eigensolver's subspace against the exact one (laplacian.subspace_agreement), per
    embedding method, on the first query against ``db``."""
    from ..matchers import QueryFrame
    from ..matchers.embedding.laplacian import subspace_agreement
    out = []
    cur = _frame(read_gray(scene / "images_night" / qn), size)
    f = sift.extract(cur)
    for m, matcher in matchers.items():
        if not hasattr(matcher, "keep_graph") or matcher.needs_tracks:
            continue
        matcher.keep_graph = True
        rows = []
        for d in db:
            matcher.match(QueryFrame(cur, f, name=qn), d)
            if matcher.last_graph is not None:
                rows.append(subspace_agreement(*matcher.last_graph, matcher.conf["embedding_dim"],
                                               matcher.conf["eig_tol"], matcher.conf["embedding_seed"]))
        matcher.keep_graph = False
        if rows:
            out.append(f"eigen-subspace ({m}, tol {matcher.conf['eig_tol']:g}, {len(rows)} graphs of {qn}): mean "
                       f"principal cosine to the exact subspace {np.mean([r['cos_exact'] for r in rows]):.3f}, "
                       f"to another start vector's {np.mean([r['cos_other_seed'] for r in rows]):.3f}; largest "
                       f"eigenvalue kept {np.mean([r['lambda_max'] for r in rows]):.3f} (exact "
                       f"{np.mean([r['lambda_max_exact'] for r in rows]):.3f})")
    return out


"""``egoreg bench xfeat-speed``: XFeat extraction and matching time on an overlapping map pair.

Registration matches a query against each retrieved map image, and map building matches
neighbouring map images for the XFeat triangulation: this times that case (most points
matchable) per configuration, the fastest of --repeat runs (the machine is shared):

    egoreg bench xfeat-speed \
        --pair /work/shared/data/registration/castle-P30/images/0000.jpg \
               /work/shared/data/registration/castle-P30/images/0002.jpg
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np


from ..features import get_extractor
from ..io.images import read_gray
from ..matchers import DbImage, QueryFrame, get_matcher


def fastest(fn, repeat):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def add_arguments(ap) -> None:
    ap.add_argument("--pair", nargs=2, type=Path, required=True)
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--sizes", nargs="+", type=int, default=[640, 1024])
    ap.add_argument("--keypoints", nargs="+", type=int, default=[1024, 2048, 4096])
    ap.add_argument("--repeat", type=int, default=3)


def register(sub) -> None:
    p = sub.add_parser("xfeat-speed", help=__doc__.split("\n")[0].split(": ", 1)[-1],
                       description=__doc__.split("\n\n")[0])
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    a, b = (read_gray(p) for p in args.pair)
    print("| threads | size | max kp | kp | extract s/image | xfeat (MNN) s | xfeat_lg s | MNN matches | LG matches |")
    print("|---|---|---|---|---|---|---|---|---|")
    for threads in args.threads:
        mnn, lg = get_matcher("xfeat"), get_matcher("xfeat_lg", num_threads=threads)
        for size in args.sizes:
            for n in args.keypoints:
                ex = get_extractor("xfeat", num_threads=threads, max_image_size=size, max_keypoints=n)
                ex.extract(a)  # warm-up
                t_ex, fa = fastest(lambda: ex.extract(a), args.repeat)
                fb = ex.extract(b)
                q, db = QueryFrame(a, fa), DbImage("b", fb, np.full(len(fb), -1))
                lg.match(q, db)  # warm-up
                t_mnn, m_mnn = fastest(lambda: mnn.match(q, db), args.repeat)
                t_lg, m_lg = fastest(lambda: lg.match(q, db), args.repeat)
                print(f"| {threads} | {size} | {n} | {len(fa)} | {t_ex:.3f} | {t_mnn:.3f} | {t_lg:.2f} | "
                      f"{len(m_mnn)} | {len(m_lg)} |")
                sys.stdout.flush()
    return 0


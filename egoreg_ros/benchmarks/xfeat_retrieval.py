"""``egoreg bench xfeat-retrieval``: does a visual vocabulary over XFeat's 64-d descriptors retrieve
as well as one over RootSIFT, by day and by night?

Retrieval is a plain bag of words: faiss k-means vocabulary trained on the map images' (day)
descriptors, hard assignment, tf-idf weights (tf = count / words in the image, idf =
ln((1 + N) / (1 + n_w)) + 1, the smoothed form: the plain log(N / n_w) is 0 for a word that
occurs in every map image, and with a small vocabulary on a small map that is every word, so
all vectors vanish), L2-normalised sparse vectors (scipy.sparse), cosine similarity.

Protocol (data/README.md): map = every second image by sorted name (0, 2, ...), queries =
the others, from images/ (day) and images_night/ (night). Ground truth from the cameras
only: a map image is a true neighbour of a query when its optical axis is within 45 deg of
the query's; the true neighbours are ranked by camera-centre distance and the nearest
``--gt-k`` count. Reported: R@1 and R@5 (the nearest true neighbour is the first / among
the top 5 retrieved), and the share of the gt-k true neighbours found in the top 5; chance
level for comparison.

    egoreg bench xfeat-retrieval \
        --scenes /work/shared/data/registration/castle-P30 /work/shared/data/registration/fountain-P11 \
        /work/shared/data/video/kitti-snippet-1 --words 256 1024
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np


from ..io.cameras import read_cameras_csv
from ..features import get_extractor
from ..io.images import read_gray


def build_vocabulary(descs: np.ndarray, k: int, seed: int = 0) -> "faiss.Index":  # noqa: F821
    import faiss
    km = faiss.Kmeans(descs.shape[1], k, niter=20, seed=seed, spherical=True, verbose=False)
    km.train(np.ascontiguousarray(descs, np.float32))
    return km.index


def bow(index, descs_per_image: list[np.ndarray], k: int):
    import scipy.sparse as sp
    rows, cols = [], []
    for i, d in enumerate(descs_per_image):
        if len(d):
            _, w = index.search(np.ascontiguousarray(d, np.float32), 1)
            rows.append(np.full(len(w), i))
            cols.append(w[:, 0])
    r, c = np.concatenate(rows), np.concatenate(cols)
    counts = sp.csr_matrix((np.ones(len(r), np.float32), (r, c)), shape=(len(descs_per_image), k))
    counts.sum_duplicates()
    return counts


def tfidf(counts, idf: np.ndarray):
    import scipy.sparse as sp
    tf = sp.diags(1.0 / np.maximum(np.asarray(counts.sum(axis=1)).ravel(), 1)) @ counts
    v = tf @ sp.diags(idf)
    norm = np.sqrt(np.asarray(v.multiply(v).sum(axis=1)).ravel())
    return sp.diags(1.0 / np.maximum(norm, 1e-12)) @ v


def ground_truth(cams, map_names, query_names, gt_k):
    gt = {}
    for q in query_names:
        cq = cams[q]
        cand = []
        for m in map_names:
            cm = cams[m]
            ang = np.degrees(np.arccos(np.clip(cq.R[2] @ cm.R[2], -1, 1)))
            if ang < 45:
                cand.append((np.linalg.norm(cq.center - cm.center), m))
        gt[q] = [m for _, m in sorted(cand)[:gt_k]]
    return gt


def add_arguments(ap) -> None:
    ap.add_argument("--scenes", nargs="+", type=Path, required=True)
    ap.add_argument("--words", nargs="+", type=int, default=[256, 1024])
    ap.add_argument("--gt-k", type=int, default=2)
    ap.add_argument("--xfeat-size", type=int, default=640)
    ap.add_argument("--threads", type=int, default=2)


def register(sub) -> None:
    p = sub.add_parser("xfeat-retrieval", help=__doc__.split("\n")[0].split(": ", 1)[-1],
                       description=__doc__.split("\n\n")[0])
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    extractors = {"sift": get_extractor("sift"),
                  "xfeat": get_extractor("xfeat", max_image_size=args.xfeat_size, num_threads=args.threads)}
    print("| scene | features | words | queries | R@1 | R@5 | gt in top 5 | chance R@5 | s/query (extract) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scene in args.scenes:
        cams = read_cameras_csv(scene / "cameras.csv")
        names = sorted(cams)
        map_names, query_names = names[0::2], names[1::2]
        gt = ground_truth(cams, map_names, query_names, args.gt_k)
        query_names = [q for q in query_names if gt[q]]
        for kind, ex in extractors.items():
            t0 = time.perf_counter()
            db = [ex.extract(read_gray(scene / "images" / n)).descriptors for n in map_names]
            t_ex = (time.perf_counter() - t0) / len(map_names)
            queries = {cond: [ex.extract(read_gray(scene / folder / n)).descriptors for n in query_names]
                       for cond, folder in (("day", "images"), ("night", "images_night"))}
            for k in args.words:
                vocab = build_vocabulary(np.concatenate(db), k)
                counts = bow(vocab, db, k)
                df = np.asarray((counts > 0).sum(axis=0)).ravel()
                idf = (np.log((1.0 + len(db)) / (1.0 + df)) + 1.0).astype(np.float32)
                dbv = tfidf(counts, idf)
                for cond, qd in queries.items():
                    sims = (tfidf(bow(vocab, qd, k), idf) @ dbv.T).toarray()
                    r1 = r5 = share = 0.0
                    for i, q in enumerate(query_names):
                        ranked = [map_names[j] for j in np.argsort(-sims[i], kind="stable")]
                        r1 += ranked[0] == gt[q][0]
                        r5 += gt[q][0] in ranked[:5]
                        share += np.mean([g in ranked[:5] for g in gt[q]])
                    n = len(query_names)
                    print(f"| {scene.name} | {kind} | {k} | {n} {cond} | {r1 / n:.2f} | {r5 / n:.2f} | "
                          f"{share / n:.2f} | {min(1.0, 5 / len(map_names)):.2f} | {t_ex:.2f} |")
                    sys.stdout.flush()
    return 0


"""``egoreg match IMG1 IMG2 --method M [--sequence DIR] --out matches.csv``: match one pair.

IMG1 is the query (frame T), IMG2 the database image. The output has one match per line,
``x1,y1,x2,y2`` in pixels of the original images (OpenCV convention, first pixel centre at
(0, 0)), so any matcher's output can be scored independently. For ``sp_temp`` the frames
preceding IMG1 come from ``--sequence DIR`` (image files in file-name order; if IMG1 is in
DIR, the frames before it): the last K (``--window-length``) of them form the window through
which IMG1's keypoints are tracked. Every keypoint of both images takes part (a pair has no
3D points to restrict to, and no time budget: ``--graph-keypoints`` caps it).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..config import LocalizerConfig
from ..io.files import InputError, atomic_write_text
from ..io.images import list_images, read_gray
from ..frontend.window import tracks_through

log = logging.getLogger(__name__)


def register(sub) -> None:
    from ..matchers import available_methods
    p = sub.add_parser("match", help="match two images with any method, write x1,y1,x2,y2",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None)
    p.add_argument("image1", help="query image (frame T)")
    p.add_argument("image2", help="database image")
    p.add_argument("--method", default="sift", choices=available_methods(),
                   help="matcher (default: sift); sp_temp needs --sequence")
    p.add_argument("--sequence", metavar="DIR", default=None,
                   help="folder with the frames preceding IMAGE1 (file-name order), for sp_temp")
    p.add_argument("--out", required=True, help="output CSV (x1,y1,x2,y2 per match)")
    p.add_argument("--graph-keypoints", type=int, default=0,
                   help="embedding variants: strongest keypoints per image in the graph (default 0: all)")
    LocalizerConfig.add_arguments(p, only={"features", "ratio", "embedding_dim", "context_roi_scale",
                                           "window_length", "sift_max_keypoints", "embedding_ratio",
                                           "kernel_scale", "xfeat_max_size", "xfeat_max_keypoints",
                                           "lg_min_conf"})
    p.set_defaults(func=run)


def previous_frames(sequence_dir, image1, K: int) -> list[Path]:
    """The last K frames of ``sequence_dir`` before ``image1`` (file-name order)."""
    folder = Path(sequence_dir)
    names = list_images(folder)
    me = Path(image1).resolve()
    paths = [folder / n for n in names]
    if any(p.resolve() == me for p in paths):
        paths = paths[:[p.resolve() for p in paths].index(me)]
    if not paths:
        raise InputError(f"{folder}: no frames before {Path(image1).name}")
    return paths[-K:]


def match_pair(image1: np.ndarray, image2: np.ndarray, method: str, cfg: LocalizerConfig,
               previous: list[np.ndarray] | None = None, graph_keypoints: int = 0) -> np.ndarray:
    """(M, 4) float64 matches x1 y1 x2 y2 of the two grey images with ``method``; the embedding
    variants build their graph on the strongest ``graph_keypoints`` per image (0: all)."""
    from dataclasses import replace

    from ..features import extractor_for_config
    from ..matchers import DbImage, QueryFrame, matcher_for_config
    cfg = replace(cfg, method=method)
    matcher = matcher_for_config(cfg, max_query_keypoints=graph_keypoints, max_db_keypoints=graph_keypoints)
    extractor = extractor_for_config(cfg)
    f1, f2 = extractor.extract(image1), extractor.extract(image2)
    tracks = tracks_through(list(previous[::-1]) + [image1], f1.keypoints) if previous else None
    query = QueryFrame(image=image1, features=f1, tracks=tracks)
    db = DbImage(name="image2", features=f2, point3D_ids=np.arange(len(f2)), image=image2)
    pairs = matcher.match(query, db)
    return np.hstack([f1.keypoints[pairs[:, 0]], f2.keypoints[pairs[:, 1]]]).astype(np.float64)


def write_matches_csv(path, matches: np.ndarray) -> None:
    lines = ["x1,y1,x2,y2"] + [",".join(f"{v:.3f}" for v in row) for row in np.asarray(matches).reshape(-1, 4)]
    atomic_write_text(path, "\n".join(lines) + "\n")


def run(args) -> int:
    from . import CliError
    from ..matchers import SequenceRequiredError, matcher_class
    cfg = LocalizerConfig.from_args(args)
    img1, img2 = read_gray(args.image1), read_gray(args.image2)
    previous = None
    if args.sequence:
        if not matcher_class(args.method).needs_tracks:
            log.warning("--sequence is only used by sp_temp; ignored for %s", args.method)
        else:
            paths = previous_frames(args.sequence, args.image1, cfg.window_length)
            previous = [read_gray(p) for p in reversed(paths)]      # newest first
            if len(paths) < cfg.window_length:
                log.warning("only %d previous frames in %s (window length %d)", len(paths),
                            args.sequence, cfg.window_length)
    try:
        matches = match_pair(img1, img2, args.method, cfg, previous, args.graph_keypoints)
    except SequenceRequiredError as exc:
        raise CliError(f"{exc}; a single pair has no sequence") from None
    write_matches_csv(args.out, matches)
    log.info("%d matches (%s) -> %s", len(matches), args.method, args.out)
    return 0

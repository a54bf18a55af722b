"""``egoreg bench pruning``: the front end's cost per 640x480 frame and pruning accuracy.

Per frame (resized to 640x480 when it is not): FrontEnd.push = pruning features + classifier +
window push, median and p95, with the split between pruning and window; and the worker-side
cost of tracking the kept frame's corners back through the window. On labelled sequences
(labels.csv; use sequences rendered with seeds not used for training) precision and recall of
the unstable class. Figures go to docs/BENCHMARKS.md.
"""
from __future__ import annotations

import time

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("pruning", help="front-end time per 640x480 frame, pruning precision/recall",
                       description=__doc__.split("\n\n")[0] + " Run by hand; see docs/BENCHMARKS.md.")
    p.add_argument("--sequences", nargs="+", required=True, metavar="DIR",
                   help="sequence folders (labelled ones give precision/recall)")
    p.add_argument("--model", default="", help="pruning model .npz (default: the shipped one)")
    p.add_argument("--images", choices=("day", "night", "both"), default="both")
    p.add_argument("--window-length", type=int, default=5, help="K (default: 5)")
    p.add_argument("--track-points", type=int, default=1000,
                   help="corners tracked back through the window per kept frame (default: 1000; 0: skip)")
    p.add_argument("--track-every", type=int, default=10, help="measure tracking on every N-th kept frame")
    p.add_argument("--native-size", action="store_true", help="frames at their own size (default: resized to 640x480)")
    p.add_argument("--no-pruning", action="store_true", help="window only: every frame is pushed into the window")
    p.add_argument("--restart-link-fraction", type=float, default=None,
                   help="window_restart_link_fraction (default: the config's; = 0.3, the link threshold: "
                        "weak links restart, the behaviour before issue 13)")
    p.add_argument("--threads", type=int, default=0,
                   help="OpenCV threads (cv2.setNumThreads; default 0: leave OpenCV's default)")
    p.set_defaults(func=run)


def run(args) -> int:
    import cv2

    from ..config import LocalizerConfig
    from ..frontend.front_end import FrontEnd
    from ..io.labels import find_sequences, iter_frames
    from ..eval.pruning import precision_recall
    if args.threads > 0:
        cv2.setNumThreads(args.threads)
    seqs = find_sequences(args.sequences, args.images)
    extra = {} if args.restart_link_fraction is None else {"window_restart_link_fraction": args.restart_link_fraction}
    cfg = LocalizerConfig(pruning_model=args.model, window_length=args.window_length,
                          pruning_enabled=not args.no_pruning, **extra).validate()
    total, prune_t, track_t = [], [], []
    truth, pred = [], []
    print(f"egoreg bench pruning: {len(seqs)} sequences at 640x480, K = {args.window_length}, "
          f"OpenCV threads {cv2.getNumThreads()}")
    for seq in seqs:
        fe = FrontEnd(cfg)
        keep = []
        for i, (name, img) in enumerate(iter_frames(seq, size=None if args.native_size else (640, 480))):
            t0 = time.perf_counter()
            state = fe.push(img, float(i))
            dt = time.perf_counter() - t0
            keep.append(state.keep)
            if i == 0:
                continue  # first frame: no flow, not a representative cost
            total.append(dt)
            prune_t.append(fe.pruner.last_seconds if fe.pruner is not None else 0.0)
            if args.track_points and state.keep and state.window_size > 1 and len(keep) % args.track_every == 0:
                pts = cv2.goodFeaturesToTrack(img, args.track_points, 0.001, 5)
                if pts is not None:
                    t1 = time.perf_counter()
                    state.snapshot.track(pts.reshape(-1, 2))
                    track_t.append((time.perf_counter() - t1, state.window_size - 1, len(pts)))
        keep = np.array(keep)
        line = f"  {seq.name}: {len(keep)} frames, kept {int(keep.sum())}, window resets {fe.resets} (first frame included), shortened {fe.shortened}"
        if seq.labels is not None:
            lab = seq.unstable()
            pr = precision_recall(lab[1:], ~keep[1:])
            truth.append(lab[1:])
            pred.append(~keep[1:])
            line += f", precision {pr['precision']:.3f} recall {pr['recall']:.3f}"
        print(line)
    t, pt = np.array(total) * 1e3, np.array(prune_t) * 1e3
    print(f"per frame, FrontEnd.push (features + classifier + window push): median {np.median(t):.1f} ms, "
          f"p95 {np.percentile(t, 95):.1f} ms over {t.size} frames")
    print(f"  of which pruning (features + classifier): median {np.median(pt):.1f} ms, "
          f"p95 {np.percentile(pt, 95):.1f} ms; window push: median {np.median(t - pt):.1f} ms")
    if track_t:
        tt = np.array([x[0] for x in track_t]) * 1e3
        print(f"worker: track {int(np.median([x[2] for x in track_t]))} corners back through "
              f"{int(np.median([x[1] for x in track_t]))} frames: median {np.median(tt):.1f} ms "
              f"({len(tt)} samples)")
    if truth:
        pr = precision_recall(np.concatenate(truth), np.concatenate(pred))
        print(f"unstable frames: precision {pr['precision']:.3f} recall {pr['recall']:.3f} "
              f"(TP {pr['tp']} FP {pr['fp']} FN {pr['fn']} TN {pr['tn']})")
    return 0

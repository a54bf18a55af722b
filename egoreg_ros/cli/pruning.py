"""``egoreg pruning ...``: train and evaluate the frame-pruning classifier, make training data.

A sequence DIR is a folder with images/ (optionally images_night/, a second sequence with the
same labels), cameras.csv and labels.csv (name,unstable,angular_speed_deg_s,blur_px); a
folder of such folders (or DIR/sequences/*, as ``egoreg synth`` writes) works as well.
"""
from __future__ import annotations

import logging
import shlex
import time
from datetime import date
from pathlib import Path

import numpy as np

from . import CliError

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("pruning", help="frame-pruning classifier: train, eval, make-training-data",
                       description="The front end's frame-pruning classifier (flow + blur features, "
                                   "linear one-vs-all). See config/PRUNING.md.")
    psub = p.add_subparsers(dest="pruning_command", metavar="ACTION")

    t = psub.add_parser("train", help="fit the classifier on labelled sequences",
                        description="Fit the pruning classifier on labelled sequences and save it (.npz).")
    t.add_argument("--sequences", nargs="+", required=True, metavar="DIR", help="sequence folders")
    t.add_argument("--out", required=True, metavar="FILE.npz", help="model file to write")
    t.add_argument("--images", choices=("day", "night", "both"), default="both",
                   help="which image folders of each sequence to use (default: both)")
    t.add_argument("--l2", type=float, default=1e-2, help="L2 regularisation (default: 0.01)")
    t.add_argument("--note", default="", help="extra text for the model's training note")
    t.add_argument("--fps", type=float, default=None,
                   help="frame rate of every sequence (default: each folder's sequence.json, else 30)")
    t.set_defaults(func=_train)

    e = psub.add_parser("eval", help="precision/recall (labelled) or what is kept (unlabelled)",
                        description="Run the pruner over sequences: precision and recall of unstable "
                                    "frames where labels.csv exists, else what it keeps; time per frame.")
    e.add_argument("--sequences", nargs="+", required=True, metavar="DIR", help="sequence folders")
    e.add_argument("--model", default="", help="model .npz (default: the shipped one)")
    e.add_argument("--images", choices=("day", "night", "both"), default="both",
                   help="which image folders of each sequence to use (default: both)")
    e.add_argument("--threshold", type=float, default=None, help="P(unstable) threshold (default: the model's)")
    e.add_argument("--csv", default="", metavar="FILE", help="write per-frame decisions to this CSV")
    e.add_argument("--fps", type=float, default=None,
                   help="frame rate of every sequence (default: each folder's sequence.json, else 30; "
                        "kitti-snippet-1: 10)")
    e.set_defaults(func=_eval)

    m = psub.add_parser("make-training-data", help="render labelled head-motion sequences",
                        description="Render labelled head-motion sequences (rotating camera in a "
                                    "cylindrical panorama, physical motion blur; egoreg_ros.synth.street) "
                                    "into OUT/sequences/pr-seed<N>/.")
    m.add_argument("--out", required=True, metavar="DIR")
    m.add_argument("--seeds", nargs="+", type=int, required=True, help="one sequence per seed")
    m.add_argument("--sources", nargs="+", default=["procedural"], metavar="IMAGE",
                   help="panorama sources, used in turn: image files or 'procedural' (default)")
    m.add_argument("--frames", type=int, default=150, help="frames per sequence (default: 150)")
    m.add_argument("--size", default="640x480", metavar="WxH", help="frame size (default: 640x480)")
    m.add_argument("--no-night", action="store_true", help="do not write images_night/")
    m.set_defaults(func=_make_data)

    v = psub.add_parser("make-variants", help="night variants of sequences: dark, noisy, gamma, glare, lower rates",
                        description="Write variants of labelled (or unlabelled) sequences: photometric "
                                    "steps and frame-rate reductions joined by '+' (e.g. dark+noisy, "
                                    "gamma+noisy+rate3); see egoreg_ros/synth/night_variants.py. Each "
                                    "variant of sequence S goes to OUT/S-<variant> (night images: "
                                    "S-night-<variant>) with images/, labels.csv, cameras.csv and "
                                    "sequence.json (its fps).")
    v.add_argument("--sequences", nargs="+", required=True, metavar="DIR", help="sequence folders")
    v.add_argument("--out", required=True, metavar="DIR")
    v.add_argument("--variants", nargs="+", required=True, metavar="SPEC",
                   help="e.g. dark+noisy gamma+noisy glare+noisy+rate2 rate3")
    v.add_argument("--images", choices=("day", "night", "both"), default="both",
                   help="which image folders of each sequence (default: both)")
    v.add_argument("--fps", type=float, default=None, help="source frame rate (default: sequence.json, else 30)")
    v.add_argument("--seed", type=int, default=0, help="noise and glare seed (default: 0)")
    v.set_defaults(func=_make_variants)

    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


# ---------------------------------------------------------------- train
def sequence_features(seq):
    """(X, y) of one labelled sequence: features of every frame but the first (it has no flow),
    the frames ``1 / seq.fps`` apart."""
    from ..frontend.pruning import pruning_features
    from ..io.labels import iter_frames
    X, y, prev = [], [], None
    for name, img in iter_frames(seq):
        if prev is not None:
            if prev.shape != img.shape:
                raise CliError(f"{seq.image_dir}: {name} differs in size from the frame before it")
            X.append(pruning_features(prev, img, 1.0 / seq.fps))
            y.append(seq.labels[name].unstable)
        prev = img
    return np.array(X, dtype=np.float64).reshape(-1, 145), np.array(y, dtype=np.int64)


def _train(args) -> int:
    from ..frontend.pruning import LinearClassifier, N_FEATURES
    from ..io.labels import find_sequences
    from ..eval.pruning import precision_recall
    seqs = find_sequences(args.sequences, args.images, require_labels=True, fps=args.fps)
    Xs, ys, parts = [], [], []
    for seq in seqs:
        t0 = time.perf_counter()
        X, y = sequence_features(seq)
        log.info("%s: %d frames, %d unstable (%.1f s)", seq.name, len(y), int(y.sum()), time.perf_counter() - t0)
        Xs.append(X)
        ys.append(y)
        parts.append(f"{seq.name} ({len(y)} frames, {int(y.sum())} unstable)")
    X, y = np.concatenate(Xs).reshape(-1, N_FEATURES), np.concatenate(ys)
    if len(np.unique(y)) < 2:
        raise CliError(f"the training frames hold only one class ({'unstable' if y[0] else 'stable'}); "
                       "need both stable and unstable frames")
    model = LinearClassifier(l2=args.l2).fit(X, y)
    cmd = (f"egoreg pruning train --sequences {' '.join(shlex.quote(str(d)) for d in args.sequences)} "
           f"--out {shlex.quote(str(args.out))} --images {args.images} --l2 {args.l2:g}")
    model.note = (f"Trained {date.today().isoformat()} on {len(y)} frames ({int(y.sum())} unstable) of "
                  f"{len(seqs)} sequences: {'; '.join(parts)}. Command: {cmd}. {args.note}").strip()
    model.save(args.out)
    pr = precision_recall(y, model.predict_proba(X)[:, 1] >= model.threshold)
    print(f"trained on {len(y)} frames ({int(y.sum())} unstable) of {len(seqs)} sequences; "
          f"training-set precision {pr['precision']:.3f} recall {pr['recall']:.3f}; wrote {args.out}")
    return 0


# ---------------------------------------------------------------- eval
def evaluate(seqs, model_path=None, threshold=None, size=None):
    """Run a fresh FramePruner over each sequence: per-sequence rows of decisions and timings."""
    from ..frontend.pruning import FramePruner
    from ..io.labels import iter_frames
    results = []
    for seq in seqs:
        pruner = FramePruner(model_path or None, threshold)
        rows, times = [], []
        for i, (name, img) in enumerate(iter_frames(seq, size)):
            d = pruner.update(img, i / seq.fps)
            rows.append((name, d))
            if d.reason != "first frame":
                times.append(pruner.last_seconds)
        results.append((seq, rows, np.array(times)))
    return results


def _eval(args) -> int:
    from ..io.labels import find_sequences
    from ..eval.pruning import precision_recall
    if args.threshold is not None and not 0.0 < args.threshold < 1.0:
        raise CliError(f"--threshold must be in (0, 1), got {args.threshold}")
    seqs = find_sequences(args.sequences, args.images, fps=args.fps)
    results = evaluate(seqs, args.model, args.threshold)
    all_t, all_p, all_times = [], [], []
    csv_lines = ["sequence,name,keep,score,reason,unstable"]
    for seq, rows, times in results:
        keep = np.array([d.keep for _, d in rows])
        pruned_names = [n for n, d in rows if not d.keep]
        line = f"{seq.name}: {len(rows)} frames, kept {keep.sum()} ({keep.mean():.1%})"
        if seq.labels is not None:
            lab = seq.unstable()
            # the first frame has no flow and is always kept: left out of the scores
            pr = precision_recall(lab[1:], ~keep[1:])
            all_t.append(lab[1:])
            all_p.append(~keep[1:])
            line += (f", unstable {int(lab[1:].sum())}: precision {pr['precision']:.3f} recall "
                     f"{pr['recall']:.3f} (TP {pr['tp']} FP {pr['fp']} FN {pr['fn']})")
        else:
            line += f", pruned {len(pruned_names)}: {', '.join(pruned_names) if pruned_names else 'none'}"
        if times.size:
            line += f"; time/frame median {np.median(times) * 1e3:.1f} ms, p95 {np.percentile(times, 95) * 1e3:.1f} ms"
            all_times.append(times)
        print(line)
        for i, (n, d) in enumerate(rows):
            lab_s = str(seq.labels[n].unstable) if seq.labels is not None else ""
            csv_lines.append(f"{seq.name},{n},{int(d.keep)},{d.score:.4f},{d.reason},{lab_s}")
    if all_t:
        pr = precision_recall(np.concatenate(all_t), np.concatenate(all_p))
        print(f"all labelled: precision {pr['precision']:.3f} recall {pr['recall']:.3f} "
              f"(TP {pr['tp']} FP {pr['fp']} FN {pr['fn']} TN {pr['tn']})")
    if all_times:
        t = np.concatenate(all_times)
        print(f"time per frame (features + classifier): median {np.median(t) * 1e3:.1f} ms, "
              f"p95 {np.percentile(t, 95) * 1e3:.1f} ms over {t.size} frames")
    if args.csv:
        from ..io.files import atomic_write_text
        atomic_write_text(args.csv, "\n".join(csv_lines) + "\n")
    return 0


# ---------------------------------------------------------------- training data
def _make_data(args) -> int:
    from ..synth.street import make_sequence
    if args.frames < 2:
        raise CliError("--frames must be at least 2")
    for s in args.sources:
        if s != "procedural" and not Path(s).is_file():
            raise CliError(f"source image not found: {s} (or use 'procedural')")
    try:
        size = tuple(int(v) for v in args.size.lower().split("x"))
        if len(size) != 2 or min(size) < 32:
            raise ValueError
    except ValueError:
        raise CliError(f"--size must be WxH with both at least 32, got {args.size!r}") from None
    out = Path(args.out) / "sequences"
    for i, seed in enumerate(args.seeds):
        source = args.sources[i % len(args.sources)]
        t0 = time.perf_counter()
        labels = make_sequence(out / f"pr-seed{seed}", seed, n_frames=args.frames, size=size,
                               source=None if source == "procedural" else source, night=not args.no_night)
        n_u = sum(l.unstable for l in labels)
        print(f"{out / f'pr-seed{seed}'}: {len(labels)} frames, {n_u} unstable, source {source} "
              f"({time.perf_counter() - t0:.0f} s)")
    return 0


# ---------------------------------------------------------------- night variants
def _make_variants(args) -> int:
    from ..io.labels import find_sequences
    from ..synth.night_variants import parse_variant, write_variant
    for spec in args.variants:      # a bad spec is a one-line error (InputError) before anything is written
        parse_variant(spec)
    seqs = find_sequences(args.sequences, args.images, fps=args.fps)
    out = Path(args.out)
    for seq in seqs:
        folder = seq.image_dir.parent
        for spec in args.variants:
            dest = out / f"{seq.name.replace('/', '-')}-{spec}"
            if dest.exists() and any(dest.iterdir()):
                raise CliError(f"{dest} exists and is not empty")
            t0 = time.perf_counter()
            n = write_variant(seq, dest, spec, seed=args.seed, cameras_csv=folder / "cameras.csv")
            print(f"{dest}: {n} frames of {seq.name} ({spec}, {seq.fps / parse_variant(spec).fps_step:g} Hz, "
                  f"{time.perf_counter() - t0:.0f} s)")
    return 0

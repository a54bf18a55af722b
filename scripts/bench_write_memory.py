#!/usr/bin/env python3
"""Memory of the map build's write stage, reproduced on an existing map's own arrays.

    scripts/bench_write_memory.py MAP [--kind sift|xfeat]

Loads one feature kind of MAP (features, 3D point ids, context extras as float16, the way the
build holds them before writing), then runs the write stage's steps for that kind into a
temporary folder beside MAP (discarded): ``MapWriter.write_features`` (with the extras'
quantisation), ``stacked_float32`` (the vocabulary's input), ``train_vocabulary``,
``RetrievalIndex.build``. Prints each step's RSS before, its peak (sampled every 50 ms) and its
time (docs/BENCHMARKS.md, "Landmark-size maps"). Needs about the map's feature size in memory.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _rss_gb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1e6
    return float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("map", type=Path)
    p.add_argument("--kind", default="sift")
    a = p.parse_args(argv)

    import numpy as np
    from egoreg_ros.features.base import Features
    from egoreg_ros.map.build import stacked_float32
    from egoreg_ros.map.format import LocalizationMap, MapWriter, dequantize_rows
    from egoreg_ros.retrieval import RetrievalIndex
    from egoreg_ros.retrieval.vocab_tree import index_to_arrays, train_vocabulary

    peak, done = [0.0], threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], _rss_gb())
            time.sleep(0.05)
    threading.Thread(target=sample, daemon=True).start()

    m = LocalizationMap(a.map, verify_checksums=False, lazy=False)
    K = m._kind(a.kind)
    arr, off = K.arrays, K.offsets
    feats, pids = [], []
    for i in range(len(K.names)):
        s, e = int(off[i]), int(off[i + 1])
        feats.append(Features(np.array(arr["keypoints"][s:e]), np.array(arr["scales"][s:e]),
                              np.array(arr["orientations"][s:e]), np.array(arr["descriptors"][s:e], np.float16),
                              np.array(arr["scores"][s:e]), tuple(int(v) for v in K.image_sizes[i]), a.kind))
        pids.append(np.array(arr["point3D_ids"][s:e]))
    extras = {k: (np.asarray(v) if sc is None else dequantize_rows(v, sc).astype(np.float16))
              for k, (v, sc) in K.extras.items()}
    names = list(K.names)
    del m, K, arr
    print(f"{a.kind}: {len(feats)} images, {sum(len(f) for f in feats)} keypoints, extras "
          f"{ {k: v.shape for k, v in extras.items()} }; held {_rss_gb():.2f} GB", flush=True)

    def step(label, fn):
        peak[0] = before = _rss_gb()
        t0 = time.perf_counter()
        out = fn()
        time.sleep(0.1)
        print(f"{label}: before {before:.2f} GB, peak {peak[0]:.2f} GB (+{peak[0] - before:.2f}), "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        return out

    tmp = Path(tempfile.mkdtemp(prefix=".write-memory-", dir=a.map.parent))
    try:
        with MapWriter(tmp / "m") as w:      # never committed: discarded on exit
            step("write_features (with the extras' quantisation)",
                 lambda: w.write_features(a.kind, names, feats, pids, extras=extras))
            every, descs = step("stacked_float32", lambda: stacked_float32([f.descriptors for f in feats]))
            vocab = step("train_vocabulary", lambda: train_vocabulary(every, seed=0))
            index = step("RetrievalIndex.build", lambda: RetrievalIndex.build(vocab, descs))
            step("save the retrieval index", lambda: w.save_npz(f"retrieval/{a.kind}.npz", index_to_arrays(index)))
    finally:
        done.set()
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Per-query registration time on two maps of `egoreg bench scale`, paired per query.

    scripts/bench_scale_paired.py W [--small 100] [--large 1000] [--step 20] [--repeats 2]

Both maps are loaded in one process; every query frame (every ``--step``-th frame of both
walks, day and night) is registered on the small map, then on the large one, then again
(``--repeats``), so a machine whose speed drifts (a shared VM) slows both alike. Prints per
method and condition the median time on each map, the median of the per-query ratios, and
where the difference goes (median seconds per stage: features, retrieval, matching with the
database images' decoding, verification, pose, chance test). The shell script beside it
(bench_scale_perquery.sh) measures the same through `egoreg register`, one process per map.
With ``--cold`` no database image stays decoded from one registration to the next.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

STAGES = ("features", "retrieval", "matching", "verification", "pose", "chance_test")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("work", type=Path, help="the --work folder of `egoreg bench scale` (mapN/, siteN/)")
    p.add_argument("--small", type=int, default=100)
    p.add_argument("--large", type=int, default=1000)
    p.add_argument("--step", type=int, default=20, help="every step-th frame of each walk is a query")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--methods", default="sift,xfeat")
    p.add_argument("--cold", action="store_true",
                   help="empty the maps' decoded-image caches before every registration (no image is "
                        "reused from an earlier query: the large map's worst case)")
    a = p.parse_args(argv)

    from egoreg_ros.config import LocalizerConfig
    from egoreg_ros.io.cameras import read_cameras_csv
    from egoreg_ros.io.images import read_gray
    from egoreg_ros.localizer import Localizer
    from egoreg_ros.map.format import LocalizationMap

    maps = {n: LocalizationMap(a.work / f"map{n}") for n in (a.small, a.large)}
    seqs = sorted((a.work / f"site{a.large}" / "sequences").iterdir())
    for method in a.methods.split(","):
        locs = {n: Localizer(LocalizerConfig(method=method), m).warm_up() for n, m in maps.items()}
        for cond, folder in (("day", "images"), ("night", "images_night")):
            t = collections.defaultdict(list)            # (map, stage) -> seconds
            ratios, ok = [], collections.Counter()
            for seq in seqs:
                cams = read_cameras_csv(seq / "cameras.csv")
                for name in sorted(cams)[::a.step]:
                    img = read_gray(seq / folder / name)
                    for _ in range(a.repeats):
                        per = {}
                        for n, loc in locs.items():
                            if a.cold:
                                loc.map._db_cache.clear()
                            r = loc.localize(img, cams[name], name=name)
                            per[n] = r.time_s
                            ok[n] += bool(r.success)
                            t[(n, "total")].append(r.time_s)
                            for s in STAGES:
                                t[(n, s)].append(r.timings.get(s, 0.0))
                        ratios.append(per[a.large] / per[a.small])
            q = len(ratios)
            med = {n: np.median(t[(n, "total")]) for n in locs}
            print(f"{method}/{cond}: {q} registrations per map; {a.small} photos {med[a.small]:.3f} s "
                  f"({ok[a.small]} ok), {a.large} photos {med[a.large]:.3f} s ({ok[a.large]} ok): "
                  f"{100 * (med[a.large] / med[a.small] - 1):+.0f} %; median per-query ratio "
                  f"{np.median(ratios):.3f}")
            print("   stage medians (s), small -> large: " + ", ".join(
                f"{s} {np.median(t[(a.small, s)]):.3f} -> {np.median(t[(a.large, s)]):.3f}" for s in STAGES))
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

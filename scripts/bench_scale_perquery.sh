#!/usr/bin/env bash
# Per-query registration time on the 100- and the 1000-photo maps of `egoreg bench scale`,
# measured at one moment: the same frames (every 20th of both walks), maps alternating, twice.
#   scripts/bench_scale_perquery.sh W [SMALL LARGE]    (W: the bench's --work; default 100 1000)
# Prints per method and condition the median time on each map and the growth (docs/BENCHMARKS.md).
set -euo pipefail
W="${1:?usage: $0 WORK_DIR [SMALL LARGE]}"; SMALL="${2:-100}"; LARGE="${3:-1000}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
egoreg="${EGOREG:-$here/.venv/bin/egoreg}"; py="${PYTHON:-$here/.venv/bin/python}"
OUT="$W/perquery"; mkdir -p "$OUT"
for rep in 1 2; do
 for method in sift xfeat; do
  for cond in images images_night; do
   for walk in walk_a walk_b; do
    S="$W/site$LARGE/sequences/$walk"
    ls "$S/$cond" | awk 'NR%20==1' > "$OUT/q_$walk.txt"
    for n in "$SMALL" "$LARGE"; do
      OPENBLAS_NUM_THREADS=1 "$egoreg" register --map "$W/map$n" --images "$S/$cond" --list "$OUT/q_$walk.txt" \
        --cameras "$S/cameras.csv" --method "$method" --out "$OUT/r${rep}_${method}_${cond#images}_${walk}_$n.csv" > /dev/null 2>&1
    done
   done
  done
 done
done
"$py" - "$OUT" "$SMALL" "$LARGE" <<'PY'
import collections, csv, glob, sys
import numpy as np
out, small, large = sys.argv[1:]
t = collections.defaultdict(list)
for f in glob.glob(f"{out}/r*_*.csv"):
    parts = f.rsplit("/", 1)[1][:-4].split("_")
    key = (parts[0], parts[1], "night" if "night" in parts else "day", parts[-1])
    for r in csv.DictReader(open(f)):
        t[key].append(float(r["time_s"]))
for m in ("sift", "xfeat"):
    for c in ("day", "night"):
        a = [x for rep in ("r1", "r2") for x in t[(rep, m, c, small)]]
        b = [x for rep in ("r1", "r2") for x in t[(rep, m, c, large)]]
        reps = " / ".join(f"{100 * (np.median(t[(rep, m, c, large)]) / np.median(t[(rep, m, c, small)]) - 1):+.0f} %"
                          for rep in ("r1", "r2"))
        print(f"{m}/{c}: {small} photos {np.median(a):.3f} s, {large} photos {np.median(b):.3f} s: "
              f"{100 * (np.median(b) / np.median(a) - 1):+.0f} % (repetitions {reps})")
PY

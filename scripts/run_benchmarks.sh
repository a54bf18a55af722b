#!/usr/bin/env bash
# Every benchmark whose figures are in docs/BENCHMARKS.md, in one go (about 2.5 hours on 2 cores).
#   scripts/run_benchmarks.sh [OUT_DIR]      (default: bench-out/; data: $EGOREG_DATA or ../shared/data)
# Each step writes its printed table to OUT_DIR/<step>.txt (and JSON where the command can).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$(realpath -m "${1:-$here/bench-out}")"
data="${EGOREG_DATA:-$here/../shared/data}"
egoreg="${EGOREG:-egoreg}"
mkdir -p "$out"
run() { local name=$1; shift; echo "[bench] $name: $*"; { time "$@"; } > "$out/$name.txt" 2>&1 || echo "[bench] $name FAILED (see $out/$name.txt)"; }
W="$out/work"
M_PHOTOS=sift,torki,eq4,sp,xfeat,xfeat_lg
M_VIDEO=sift,torki,eq4,sp,sp_temp,xfeat,xfeat_lg

# Registration protocol (issues 2, 3, 6): map = every 2nd image, queries = the rest, day and night
for scene in registration/fountain-P11 registration/castle-P30; do
  run "register-$(basename $scene)" $egoreg -q bench register --scene "$data/$scene" --methods $M_PHOTOS \
      --xfeat-max-size 1024 --work "$W" --json "$out/register-$(basename $scene).json"
done
run register-kitti $egoreg -q bench register --scene "$data/video/kitti-snippet-1" --methods $M_VIDEO \
    --sequence --xfeat-max-size 1024 --work "$W" --json "$out/register-kitti.json"
# the synthetic landmark's photo collection under the same protocol
[ -d "$W/synth-seed0" ] || $egoreg -q synth --out "$W/synth-seed0" --seed 0
run register-synth $egoreg -q bench register --scene "$W/synth-seed0" --methods $M_PHOTOS --work "$W" \
    --json "$out/register-synth.json"

# Matching (issue 3): WxBS pairs and the KITTI video, all methods
run match-pairs $egoreg -q bench match --pairs "$data/pairs"
run match-video $egoreg -q bench match --video "$data/video/kitti-snippet-1"
# Speed of the full method (issue 3): a 640x480 query against 25 database images
run speed $egoreg -q bench speed --scene "$data/registration/castle-P30" --queries 5
# Front end (issue 4): per-frame time and precision/recall on held-out synthetic seeds
for s in 101 102 103; do [ -d "$W/synth$s" ] || $egoreg -q synth --out "$W/synth$s" --seed $s; done
run pruning $egoreg -q bench pruning --sequences "$W"/synth10{1,2,3}/sequences/walk_a "$W"/synth10{1,2,3}/sequences/walk_b
run pruning-kitti $egoreg -q pruning eval --sequences "$data/video/kitti-snippet-1"
# castle-P30's map with SIFT only (issue 2's build-time target)
run map-castle-sift $egoreg map build --images "$data/registration/castle-P30/images" \
    --list "$W/castle-P30-every2/map_images.txt" --cameras "$data/registration/castle-P30/cameras.csv" \
    --out "$W/castle-sift-only.map" --overwrite
# ROS replay (issue 5): pose rate and latency while a 20 s, 30 Hz recording replays, day and night,
# with the paper's settings and with config/localizer_realtime.yaml
[ -d "$W/synth-long" ] || $egoreg -q synth --out "$W/synth-long" --seed 0 --frames 600 --sequences 1
[ -d "$W/synth-long.map" ] || $egoreg -q map build --images "$W/synth-long/images" --cameras "$W/synth-long/cameras.csv" \
    --align "$W/synth-long/cameras.csv" --out "$W/synth-long.map"
seq="$W/synth-long/sequences/walk_a"
for cond in day night; do
  folder=images; [ $cond = night ] && folder=images_night
  [ -d "$W/long30-$cond" ] || $egoreg -q bag write --images "$seq/$folder" --cameras "$seq/cameras.csv" \
      --out "$W/long30-$cond" --rate 30 --encoding mono8
  for m in sift sp_temp; do
    run "replay-$cond-$m" $egoreg -q bench replay --bag "$W/long30-$cond" --map "$W/synth-long.map" --method $m \
        --json "$out/replay-$cond-$m.json"
    run "replay-$cond-$m-rt" $egoreg -q bench replay --bag "$W/long30-$cond" --map "$W/synth-long.map" --method $m \
        --params-file "$here/config/localizer_realtime.yaml" --json "$out/replay-$cond-$m-rt.json"
  done
done
echo "[bench] done: $out"

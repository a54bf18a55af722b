"""``egoreg demo``: the whole product on the built-in synthetic landmark.

Generates the synthetic landmark (``egoreg synth``), builds its map from the daytime photo
collection (``egoreg map build``, SIFT and XFeat, intrinsics fixed, aligned to the ground
truth), then runs the continuous localizer the node runs (pruning, KLT window, registration,
tracking between registrations, gates) on one egocentric walk by day (``sift`` and the
paper's full method ``sp_temp``) and by night (``xfeat``, the method that holds at night,
beside ``sp_temp``), as a 30 Hz camera stream whose registrations take effect after their
CPU time (as in the node on an idle machine). It prints per run the frames with a pose, where the poses came from and their errors
against the ground truth, and writes a top-view plot of the ground-truth path with the
registered and the tracked poses (``top_view.png``). Everything goes under --out; a second
run reuses the data and the map.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)

DAY_METHODS = "sift,sp_temp"
NIGHT_METHODS = "xfeat,sp_temp"
# config/localizer_realtime.yaml (a test keeps them equal): registration in 0.3 s instead of 1 s
# of CPU, so that on the 4 s walk, with its head turns, registrations come often enough to seed
# tracking between the turns
REALTIME_PRESET = {"retrieval_top_k": 5, "sift_max_keypoints": 1500, "graph_keypoints": 512}


def register(sub) -> None:
    p = sub.add_parser("demo", help="synthetic landmark -> map -> day/night registration -> error table",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--out", default="egoreg-demo", help="working folder (default: ./egoreg-demo)")
    p.add_argument("--seed", type=int, default=0, help="synthetic scene seed (default: 0)")
    p.add_argument("--methods", default=None,
                   help=f"comma-separated methods for both walks (default: {DAY_METHODS} by day, "
                        f"{NIGHT_METHODS} by night)")
    p.add_argument("--day-methods", default=DAY_METHODS, help=f"methods by day (default: {DAY_METHODS})")
    p.add_argument("--night-methods", default=NIGHT_METHODS, help=f"methods by night (default: {NIGHT_METHODS})")
    p.add_argument("--frames", type=int, default=0, help="frames per sequence (default: the generator's)")
    p.add_argument("--fresh", action="store_true", help="regenerate the data and rebuild the map")
    p.add_argument("--config", default=None,
                   help="parameters YAML for the runs (default: the real-time preset, config/localizer_realtime.yaml)")
    p.set_defaults(func=run)


def _is_current_synth(data: Path, seed: int) -> bool:
    """A data set written by this version of the generator with this seed."""
    import json
    from ..synth.params import GENERATOR_VERSION
    try:
        info = json.loads((data / "scene.json").read_text())
    except (OSError, ValueError):
        return False
    return info.get("version") == GENERATOR_VERSION and info.get("seed") == seed


def _map_has(map_dir: Path, kinds: list) -> bool:
    import json
    mf = map_dir / "manifest.json"
    return mf.is_file() and set(kinds) <= set(json.loads(mf.read_text()).get("features", []))


def run(args) -> int:
    from ..config import LocalizerConfig
    from ..eval.accuracy import evaluate, format_table
    from ..eval.continuous import continuous_stats, format_continuous, plot_top_view
    from ..io.cameras import read_cameras_csv
    from ..io.labels import registrable_frames
    from ..io.poses import PoseLogWriter, read_poses_csv
    from ..io.sources import image_folder_frames
    from ..localizer import Localizer
    from ..map.build import MapBuildOptions, build_map
    from ..map.format import LocalizationMap
    from ..registration import intrinsics_lookup, register_frames_tracked
    from ..synth import generate
    from . import CliError

    t_start = time.perf_counter()
    out = Path(args.out)
    data, map_dir = out / "landmark", out / "map"
    if args.fresh or not _is_current_synth(data, args.seed):
        print(f"[1/4] generating the synthetic landmark (seed {args.seed}) -> {data}", flush=True)
        t0 = time.perf_counter()
        generate(data, seed=args.seed, overwrite=True, **({"frames": args.frames} if args.frames else {}))
        print(f"      done in {time.perf_counter() - t0:.0f} s", flush=True)
    else:
        print(f"[1/4] reusing the synthetic landmark in {data}", flush=True)
    split = lambda text: [m.strip() for m in text.split(",") if m.strip()]  # noqa: E731
    plan = {"day": split(args.methods or args.day_methods), "night": split(args.methods or args.night_methods)}
    try:
        base = LocalizerConfig.from_yaml(args.config).to_dict() if args.config \
            else {**LocalizerConfig().to_dict(), **REALTIME_PRESET}
        cfgs = {m: LocalizerConfig(**{**base, "map_path": str(map_dir), "method": m, "track": True}).validate()
                for ms in plan.values() for m in ms}
    except (OSError, ValueError) as exc:
        raise CliError(str(exc)) from None
    kinds = sorted({c.feature_kind for c in cfgs.values()} | {"sift"}, key=lambda k: k != "sift")
    if args.fresh or not _map_has(map_dir, kinds):
        print(f"[2/4] building the map ({', '.join(kinds)} features) from the daytime photos -> {map_dir}",
              flush=True)
        build_map(data / "images", map_dir, cameras_csv=data / "cameras.csv", align_csv=data / "cameras.csv",
                  options=MapBuildOptions(features=kinds, xfeat_matcher="xfeat"), overwrite=True)
    else:
        print(f"[2/4] reusing the map in {map_dir}", flush=True)
    lmap = LocalizationMap(map_dir)
    st = lmap.manifest["stats"]
    print(f"      {st['registered_images']}/{st['input_images']} photos registered, {st['points3D']} 3D points, "
          f"aligned to the ground truth with {lmap.manifest['alignment']['center_rms_m']:.3f} m RMS", flush=True)

    seq = sorted(p for p in (data / "sequences").iterdir() if p.is_dir())[0]
    gt = read_cameras_csv(seq / "cameras.csv")
    in_view = registrable_frames(seq)
    print(f"[3/4] continuous localization of walk {seq.name} ({len(gt)} frames at 30 Hz; a registration takes effect "
          "after its CPU time, as in the node)", flush=True)
    results, rows_eval, rows_in_view, runs = [], [], [], {}
    for cond, methods in plan.items():
        folder = seq / ("images" if cond == "day" else "images_night")
        for m in methods:
            loc = Localizer(cfgs[m], map=lmap)
            poses = out / f"poses-{seq.name}-{cond}-{m}.csv"
            t0 = time.perf_counter()
            with PoseLogWriter(poses, overwrite=True) as w:
                rows = register_frames_tracked(loc, image_folder_frames(folder), intrinsics_lookup(gt),
                                               writer=w)
            s = continuous_stats(rows, gt, registrable=set(in_view))
            label = f"{cond} {m}"
            results.append((label, s))
            runs[label] = rows
            b = s["by_source"]
            print(f"      {label}: {sum(r.registered for r in rows)}/{len(rows)} frames with a pose "
                  f"({b.get('registered', 0)} registered, {b.get('tracked', 0)} tracked; {b.get('pruned', 0)} pruned, "
                  f"{b.get('lost', 0) + b.get('gated', 0)} without a pose), tracked median error "
                  f"{s['tracked_median_m']:.3f} m, {s['over_1m']} poses > 1 m off, in "
                  f"{time.perf_counter() - t0:.0f} s -> {poses}", flush=True)
            est = read_poses_csv(poses)
            rows_eval.append((label, evaluate(gt, est).stats()))
            rows_in_view.append((label, evaluate(gt, est, in_view).stats()))
    plot = out / "top_view.png"
    plot_top_view(gt, runs, plot, title=f"walk {seq.name}: ground truth, registered and tracked poses")
    print("[4/4] the pose stream against the ground truth\n")
    print(format_continuous(results))
    print("\nerrors of every frame's pose (frames without a pose count as failures):")
    print(format_table(rows_eval))
    print(f"\nthe {len(in_view)} steady frames that see the landmark (the others look away after a head "
          "turn, or are smeared by it):")
    print(format_table(rows_in_view))
    print(f"\ntop view: {plot}")
    print(f"demo finished in {time.perf_counter() - t_start:.0f} s; outputs in {out}/")
    return 0

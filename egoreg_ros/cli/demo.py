"""``egoreg demo``: the whole product on the built-in synthetic landmark.

Generates the synthetic landmark (``egoreg synth``), builds its map from the daytime photo
collection (``egoreg map build``, intrinsics fixed, aligned to the ground truth), registers
one egocentric sequence by day and by night as a camera stream (pruning + KLT window), and
prints the error table (``egoreg eval``). Everything goes under --out; a second run reuses
the data and the map.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("demo", help="synthetic landmark -> map -> day/night registration -> error table",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--out", default="egoreg-demo", help="working folder (default: ./egoreg-demo)")
    p.add_argument("--seed", type=int, default=0, help="synthetic scene seed (default: 0)")
    p.add_argument("--methods", default="sift", help="comma-separated methods to compare (default: sift)")
    p.add_argument("--frames", type=int, default=0, help="frames per sequence (default: the generator's)")
    p.add_argument("--fresh", action="store_true", help="regenerate the data and rebuild the map")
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
    from ..io.cameras import read_cameras_csv
    from ..config import LocalizerConfig
    from ..eval.accuracy import evaluate, format_table
    from ..localizer import Localizer
    from ..map.build import MapBuildOptions, build_map
    from ..map.format import LocalizationMap
    from ..io.labels import registrable_frames
    from ..io.poses import PoseLogWriter, read_poses_csv
    from ..registration import intrinsics_lookup, register_frames
    from ..io.sources import image_folder_frames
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
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    try:
        cfgs = {m: LocalizerConfig(map_path=str(map_dir), method=m) for m in methods}
    except ValueError as exc:
        raise CliError(str(exc)) from None
    kinds = sorted({c.feature_kind for c in cfgs.values()} | {"sift"}, key=lambda k: k != "sift")
    if args.fresh or not _map_has(map_dir, kinds):
        print(f"[2/4] building the map ({', '.join(kinds)} features) from the daytime photos -> {map_dir}",
              flush=True)
        build_map(data / "images", map_dir, cameras_csv=data / "cameras.csv", align_csv=data / "cameras.csv",
                  options=MapBuildOptions(features=kinds), overwrite=True)
    else:
        print(f"[2/4] reusing the map in {map_dir}", flush=True)
    lmap = LocalizationMap(map_dir)
    st = lmap.manifest["stats"]
    print(f"      {st['registered_images']}/{st['input_images']} photos registered, {st['points3D']} 3D points, "
          f"aligned to the ground truth with {lmap.manifest['alignment']['center_rms_m']:.3f} m RMS", flush=True)

    seq = sorted(p for p in (data / "sequences").iterdir() if p.is_dir())[0]
    gt = read_cameras_csv(seq / "cameras.csv")
    rows, rows_in_view = [], []
    in_view = registrable_frames(seq)
    print(f"[3/4] registering sequence {seq.name} ({len(gt)} frames at 30 Hz) by day and by night", flush=True)
    for cond, folder in (("day", "images"), ("night", "images_night")):
        for m in methods:
            loc = Localizer(cfgs[m], map=lmap)
            poses = out / f"poses-{seq.name}-{cond}-{m}.csv"
            t0 = time.perf_counter()
            done = [0, 0]

            def progress(row, res, _d=done, _label=f"{cond}/{m}"):
                _d[0] += 1
                _d[1] += row.registered
                if _d[0] % 25 == 0 or _d[0] == len(gt):
                    print(f"      {_label}: {_d[0]}/{len(gt)} frames, {_d[1]} registered", flush=True)
            with PoseLogWriter(poses, overwrite=True) as w:
                res_rows = register_frames(loc, image_folder_frames(seq / folder), intrinsics_lookup(gt),
                                           sequence=True, writer=w, on_row=progress)
            pruned = sum(r.status.startswith("pruned") for r in res_rows)
            est = read_poses_csv(poses)
            s = evaluate(gt, est).stats()
            rows.append((f"{cond} {m}", s))
            rows_in_view.append((f"{cond} {m}", evaluate(gt, est, in_view).stats()))
            print(f"      {cond}/{m}: {s['registered']}/{s['total']} registered ({pruned} pruned as unstable) "
                  f"in {time.perf_counter() - t0:.0f} s -> {poses}", flush=True)
    print("[4/4] errors against the ground truth (unregistered and pruned frames count as failures)\n")
    print("all frames:")
    print(format_table(rows))
    print(f"\nthe {len(in_view)} steady frames that see the landmark (the others look away after a head "
          "turn, or are smeared by it):")
    print(format_table(rows_in_view))
    print(f"\ndemo finished in {time.perf_counter() - t_start:.0f} s; outputs in {out}/")
    return 0

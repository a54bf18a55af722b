"""``egoreg bench register``: the registration protocol of the data README on one scene.

Map = every second image by sorted name (or every fifth, ``--protocol every5``), built from
the daytime pictures with the ground-truth intrinsics held fixed and aligned to the
ground-truth frame by a similarity; queries = the other images, registered from
``images/`` (day) and ``images_night/`` (night) with each method. Prints, per condition
and method: registered / queries, median and RMS position and orientation errors, recall
at the three thresholds, false registrations (> 5 m off) and the median time per query;
plus the map-build time.
"""
from __future__ import annotations

import json
import logging
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

from ..config import LocalizerConfig
from . import VIDEO_FPS

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("register", help="registration protocol on a scene (day and night queries)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True, help="scene folder: images/, images_night/, cameras.csv")
    p.add_argument("--methods", default="sift", help="comma-separated methods (default: sift)")
    p.add_argument("--method", dest="methods", help="one method (same as --methods M)")
    p.add_argument("--conditions", default="day,night", help="comma-separated: day, night")
    p.add_argument("--protocol", default="every2", choices=["every2", "every5"],
                   help="map = every 2nd (default) or every 5th image; queries = the rest")
    p.add_argument("--work", default="bench-work", help="folder for maps and poses (reused between runs)")
    p.add_argument("--rebuild", action="store_true", help="rebuild the map even if one exists")
    p.add_argument("--sequence", action="store_true",
                   help="the scene is a video: every frame feeds the front end (pruning, KLT window), "
                        "the queries are registered (implied by sp_temp)")
    p.add_argument("--pruning", action="store_true", help="enable frame pruning (off: every query is scored)")
    p.add_argument("--fps", type=float, default=0.0,
                   help="frame rate of the frames (default: a sequence 10 Hz, kitti-snippet-1's; photos 30)")
    p.add_argument("--max-queries", type=int, default=0, help="register only the first N queries (0: all)")
    p.add_argument("--json", help="also write the results to this JSON file")
    LocalizerConfig.add_arguments(p, only={"retrieval_top_k", "ratio", "embedding_dim", "window_length",
                                           "min_inliers", "ransac_max_error_px", "features", "num_threads",
                                           "sift_max_keypoints", "xfeat_max_size", "xfeat_max_keypoints",
                                           "context_roi_scale", "embedding_ratio", "graph_keypoints",
                                           "verify_min_inliers", "verify_min_inlier_ratio", "verify_inliers_only",
                                           "kernel_rule", "kernel_scale", "context_kernel_scale", "graph_k",
                                           "spatial_weight", "min_tracked", "keep_untracked", "lg_min_conf"})
    p.set_defaults(func=run)


def protocol_split(names: list[str], protocol: str) -> tuple[list[str], list[str]]:
    step = 2 if protocol == "every2" else 5
    map_names = names[::step]
    return map_names, [n for n in names if n not in set(map_names)]


@dataclass
class SceneMap:
    """A scene's protocol split and its map (built once, reused between runs)."""
    gt: dict              # name -> ground-truth CameraPose
    map_names: list
    queries: list
    work: Path            # the scene's work folder (map_images.txt, queries.txt, poses)
    map_dir: Path
    lmap: object          # LocalizationMap


def prepare_map(scene: Path, protocol: str, kinds: list, work_root: Path, rebuild: bool = False,
                max_queries: int = 0) -> SceneMap:
    """The protocol split of ``scene`` and its map with the feature families ``kinds`` (SIFT
    first), built from the map images' daytime pictures unless a built one is in the work folder."""
    from ..io.cameras import read_cameras_csv
    from ..io.images import list_images
    from ..map.build import MapBuildOptions, build_map
    from ..map.format import LocalizationMap

    gt_path = scene / "cameras.csv"
    gt = read_cameras_csv(gt_path)
    names = list_images(scene / "images")
    map_names, queries = protocol_split(names, protocol)
    if max_queries:
        queries = queries[:max_queries]
    work = work_root / f"{scene.name}-{protocol}"
    work.mkdir(parents=True, exist_ok=True)
    (work / "map_images.txt").write_text("\n".join(map_names) + "\n")
    (work / "queries.txt").write_text("\n".join(queries) + "\n")
    map_dir = work / ("map-" + "-".join(kinds))
    if rebuild or not (map_dir / "manifest.json").is_file():
        log.info("building the map of %s from %d daytime images", scene.name, len(map_names))
        single = len({(c.width, c.height, c.fx, c.fy, c.cx, c.cy) for c in gt.values()}) == 1
        build_map(scene / "images", map_dir, names_file=work / "map_images.txt", cameras_csv=gt_path,
                  align_csv=gt_path, options=MapBuildOptions(features=kinds, single_camera=single),
                  overwrite=True)
    return SceneMap(gt, map_names, queries, work, map_dir, LocalizationMap(map_dir))


def run(args) -> int:
    from ..eval.accuracy import evaluate, format_table
    from ..io.files import InputError
    from ..localizer import Localizer
    from ..io.poses import PoseLogWriter, read_poses_csv
    from ..registration import intrinsics_lookup, register_frames
    from ..io.sources import image_folder_frames

    scene = Path(args.scene)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    for c in conditions:
        if c not in ("day", "night"):
            raise InputError(f"unknown condition {c!r}")
    cfgs = {m: LocalizerConfig.from_args(args, method=m, pruning_enabled=bool(args.pruning)) for m in methods}
    kinds = sorted({c.feature_kind for c in cfgs.values()} | {"sift"}, key=lambda k: k != "sift")
    sm = prepare_map(scene, args.protocol, kinds, Path(args.work), args.rebuild, args.max_queries)
    gt, queries, work, lmap, map_dir = sm.gt, sm.queries, sm.work, sm.lmap, sm.map_dir
    st = lmap.manifest.get("stats", {})
    build_s = st.get("timings", {}).get("total_s", float("nan"))
    print(f"{scene.name}: map of {st.get('registered_images')}/{len(sm.map_names)} images, "
          f"{st.get('points3D')} points, built in {build_s:.1f} s; alignment "
          f"{json.dumps({k: round(v, 4) for k, v in (lmap.manifest.get('alignment') or {}).items()})}")

    rows, results = [], {}
    for cond in conditions:
        folder = scene / ("images" if cond == "day" else "images_night")
        for m in methods:
            cfg = cfgs[m]
            loc = Localizer(cfg.__class__(**{**cfg.to_dict(), "map_path": str(map_dir)}), map=lmap)
            sequence = args.sequence or loc.needs_tracks
            out = work / f"{cond}-{m}{'-' + cfg.features if cfg.features else ''}.csv"
            t0 = time.perf_counter()
            with PoseLogWriter(out, overwrite=True) as w:
                # a sequence: every frame of the video feeds the front end (pruning, KLT window),
                # the queries are registered and scored; photos: the queries only
                frames = image_folder_frames(folder, None if sequence else work / "queries.txt",
                                             rate_hz=args.fps or (VIDEO_FPS if sequence else 30.0))
                register_frames(loc, frames, intrinsics_lookup(gt), sequence=sequence, writer=w,
                                register_only=set(queries) if sequence else None)
            wall = time.perf_counter() - t0
            est = read_poses_csv(out)
            s = evaluate(gt, est, queries).stats()
            times = [r.time_s for r in est.values() if not r.status.startswith(("pruned", "skipped"))]
            s["median_time_s"] = statistics.median(times) if times else float("nan")
            s["wall_s"] = wall
            label = f"{cond} {m}" + (f" ({cfg.features})" if cfg.features else "")
            rows.append((label, s))
            results[label] = s
            print(format_table([(label, s)]).splitlines()[-1] + f"   {s['median_time_s']:.2f} s/query")
    print()
    table = format_table(rows)
    lines = table.splitlines()
    print(lines[0] + "  s/query")
    for (label, s), line in zip(rows, lines[1:]):
        print(line + f"  {s['median_time_s']:7.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"scene": str(scene), "protocol": args.protocol,
                                               "map_build_s": build_s, "results": results}, indent=2))
    return 0


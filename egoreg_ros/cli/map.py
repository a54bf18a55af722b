"""``egoreg map build`` and ``egoreg map info``."""
from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("map", help="build or inspect a localization map",
                       description="Build a localization map from daytime photos, or summarise one.")
    msub = p.add_subparsers(dest="map_command", metavar="ACTION")

    b = msub.add_parser("build", help="build a map from daytime photos (pycolmap SfM)",
                        description="SIFT -> matching -> incremental SfM -> (alignment) -> map folder. "
                                    "The map is written to a temporary folder and renamed into place.")
    b.add_argument("--images", required=True, help="folder of daytime photos")
    b.add_argument("--list", dest="names_file", help="text file of image names to use (one per line)")
    b.add_argument("--cameras", help="cameras.csv with intrinsics to use and hold fixed (else estimated)")
    b.add_argument("--align", help="cameras.csv with ground-truth poses: align the map to them by a similarity")
    b.add_argument("--out", required=True, help="output map folder")
    b.add_argument("--features", default="sift",
                   help="comma-separated feature sets to store: sift (always, the SfM runs on it), xfeat")
    b.add_argument("--matching", default="auto", choices=["auto", "exhaustive", "sequential", "retrieval"],
                   help="pair selection: exhaustive up to 100 images, else retrieval-based (auto)")
    b.add_argument("--retrieval-pairs", type=int, default=20, metavar="K",
                   help="retrieval-based pairs: each image with its K most similar images (default 20)")
    b.add_argument("--single-camera", action="store_true", help="all images share one camera (a video)")
    b.add_argument("--xfeat-matcher", default="auto", choices=["auto", "xfeat_lg", "xfeat"],
                   help="matcher of map image pairs whose XFeat matches are triangulated (xfeat_lg: LighterGlue, "
                        "more points; xfeat: mutual nearest neighbours, several times faster; auto (default): "
                        "xfeat_lg up to 50 images, xfeat above)")
    b.add_argument("--xfeat-pairs-per-image", type=int, default=20, metavar="K",
                   help="XFeat points are triangulated from the matches of each map image with its K most "
                        "covisible images (those sharing the most SfM points; default 20; 0: every pair "
                        "sharing 15 points, which grows quadratically with the map)")
    b.add_argument("--xfeat-max-size", type=int, default=1024,
                   help="XFeat input resolution for the map images, longer side (default 1024)")
    b.add_argument("--max-keypoints", type=int, default=4000, help="SIFT keypoints per image (default 4000)")
    b.add_argument("--overwrite", action="store_true", help="replace an existing map (only once the new one is complete)")
    b.add_argument("--seed", type=int, default=0, help="random seed (SfM, vocabulary)")
    b.add_argument("--sfm-threads", type=int, default=-1, metavar="N",
                   help="threads of the incremental SfM and its bundle adjustments (default -1: all of "
                        "this machine's); 1 makes the map the same from build to build (with more threads "
                        "the adjustments' results depend on the threads' timing), at the cost of speed")
    b.add_argument("--merge-max-rms", type=float, default=1.0, metavar="M",
                   help="with --align: merge every SfM model whose cameras fit the ground truth within M metres "
                        "(centre RMS, each model aligned on its own) into one map (default 1.0); 0: keep only "
                        "the largest model")
    b.add_argument("--resume", action="store_true",
                   help="continue an interrupted build from its work folder: finished feature extraction, "
                        "pair matching and SfM are read back, not recomputed")
    b.add_argument("--work-dir", help="work folder of the build's stages (default: OUT.work; removed once the "
                                      "map is written)")
    b.add_argument("--keep-work", action="store_true", help="keep the work folder after a successful build")
    b.add_argument("--stop-after", choices=["extract", "match", "reconstruct"],
                   help="stop after this stage, keeping the work folder (continue with --resume); exit status 3")
    from ..parallel import add_arguments
    add_arguments(b)
    b.set_defaults(func=_build)

    i = msub.add_parser("info", help="summarise a map", description="Print a map's summary.")
    i.add_argument("map", help="map folder")
    i.add_argument("--json", action="store_true", help="print as JSON")
    i.set_defaults(func=_info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _build(args) -> int:
    import sys

    from ..parallel import executor_from_args
    from ..map.build import BuildInterrupted, MapBuildOptions, build_map
    from . import CliError
    feats = [f.strip() for f in args.features.split(",") if f.strip()]
    if args.retrieval_pairs < 1:
        raise CliError("--retrieval-pairs must be >= 1")
    if args.xfeat_pairs_per_image < 0:
        raise CliError("--xfeat-pairs-per-image must be >= 0")
    opts = MapBuildOptions(features=feats, matching=args.matching, single_camera=args.single_camera,
                           sift_max_keypoints=args.max_keypoints, seed=args.seed, xfeat_matcher=args.xfeat_matcher,
                           xfeat_max_size=args.xfeat_max_size, retrieval_pairs=args.retrieval_pairs,
                           xfeat_pairs_per_image=args.xfeat_pairs_per_image,
                           resume=args.resume, work_dir=args.work_dir, keep_work=args.keep_work,
                           stop_after=args.stop_after, merge_models=args.merge_max_rms > 0,
                           merge_max_rms_m=args.merge_max_rms, num_threads=args.sfm_threads)
    try:
        executor = executor_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    try:
        path = build_map(args.images, args.out, names_file=args.names_file, cameras_csv=args.cameras,
                         align_csv=args.align, options=opts, overwrite=args.overwrite, executor=executor)
    except BuildInterrupted as exc:
        print(f"egoreg map: {exc}", file=sys.stderr)
        return 3
    finally:
        executor.close()
    print(f"map written: {path}")
    return 0


def _info(args) -> int:
    from ..map.format import LocalizationMap
    s = LocalizationMap(args.map).summary()
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"map {s['path']}  (format version {s['format version']}, created {s['created']})")
    print(f"  database images: {s['database images']}   3D points: {s['3D points']}   "
          f"on disk: {s['bytes on disk'] / 1e6:.1f} MB")
    for kind, f in s["features"].items():
        frac = f["with 3D point"] / max(f["keypoints"], 1)
        extra = f"  extras: {', '.join(f['extras'])}" if f["extras"] else ""
        print(f"  {kind}: {f['keypoints']} keypoints ({f['dim']}-d), {f['with 3D point']} with a 3D point "
              f"({100 * frac:.1f}%){extra}")
    st = s.get("stats", {})
    if st:
        print(f"  SfM: {st.get('registered_images')}/{st.get('input_images')} images registered, "
              f"mean track length {st.get('mean_track_length', 0):.2f}, mean reprojection error "
              f"{st.get('mean_reprojection_error_px', 0):.2f} px, {st.get('initialisation')} initialisation, "
              f"{st.get('matching')} matching")
        if st.get("unregistered"):
            print(f"  not registered: {', '.join(st['unregistered'])}")
        t = st.get("timings", {})
        if t:
            print("  build time: " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in t.items()))
        if st.get("peak_rss_mb"):
            print(f"  build peak RSS: {st['peak_rss_mb']:.0f} MB ({st.get('executor', '')})")
    a = s.get("alignment")
    if a:
        print(f"  aligned to ground truth: scale {a['scale']:.4g}, centre RMS {a['center_rms_m']:.3f} m "
              f"(max {a['center_max_m']:.3f} m), median rotation {a.get('rotation_median_deg', float('nan')):.2f} deg, "
              f"{a['cameras']} cameras")
    else:
        print("  frame: SfM (not aligned)")
    for kind, r in s.get("retrieval", {}).items():
        print(f"  retrieval ({kind}): {r['words']} visual words, {r['vocabulary']}")
    return 0

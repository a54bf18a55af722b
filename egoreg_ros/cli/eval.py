"""``egoreg eval``: registration errors of a poses.csv against ground-truth cameras."""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("eval", help="score poses.csv against ground truth",
                       description="Registered / total, median and RMS position (m) and orientation (deg) "
                                   "errors, recall at (0.25 m, 2 deg), (0.5 m, 5 deg), (5 m, 10 deg); "
                                   "unregistered frames count as failures.")
    p.add_argument("--gt", required=True, help="cameras.csv with the ground-truth poses")
    p.add_argument("poses", nargs="+", help="poses.csv file(s) (several: one table row each)")
    p.add_argument("--list", dest="names_file", help="frames to score (default: every row of poses.csv)")
    p.add_argument("--plot", help="write the cumulative registered-vs-threshold curves to this PNG")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from ..io.cameras import read_cameras_csv
    from ..eval.accuracy import evaluate, format_table, plot_cumulative
    from ..io.images import read_names_file
    from ..io.poses import read_poses_csv

    gt = read_cameras_csv(args.gt)
    names = read_names_file(args.names_file) if args.names_file else None
    evals = {}
    for p in args.poses:
        evals[Path(p).stem if len(args.poses) > 1 else "poses"] = evaluate(gt, read_poses_csv(p), names)
    rows = [(k, e.stats()) for k, e in evals.items()]
    if args.json:
        print(json.dumps(dict(rows), indent=2))
    else:
        print(format_table(rows))
    if args.plot:
        plot_cumulative(evals, args.plot)
        print(f"plot written: {args.plot}")
    return 0

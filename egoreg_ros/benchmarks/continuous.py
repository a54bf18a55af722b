"""``egoreg bench continuous``: the continuous localizer (what the node runs per frame) offline.

Per scene, condition (day, night) and method: the whole stream goes through
:func:`~egoreg_ros.registration.register_frames_tracked` (front end, tracker, gates; one
registration in flight, taking effect after its measured CPU time, as the node at 1x on an
idle machine) and is
scored against the ground truth (:mod:`egoreg_ros.eval.continuous`): frames with a pose after
the first one, registered / tracked errors, poses more than 1 m and 5 m off, position NEES,
the camera-thread time per frame (front end + tracking + gates), and the cold start: the
error of the first published pose against the error of the first registration (what
publishing it alone, without ``cold_start_confirm``, would have given).

Scenes: a synthetic data set (``egoreg synth``; every sequence under ``sequences/``, map from
its photos) or a video scene (``images/``, ``images_night/``, ``cameras.csv``; map from every
second frame, errors scored on the others, as ``egoreg bench register`` does).
"""
from __future__ import annotations

import json
import logging
import platform
import time
from pathlib import Path

import numpy as np

from ..config import LocalizerConfig
from . import VIDEO_FPS

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("continuous", help="continuous localization offline: coverage, errors, NEES, cold start",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", action="append", required=True,
                   help="synthetic data set (egoreg synth) or video scene folder (repeatable)")
    p.add_argument("--methods", default="sift,sp_temp,xfeat", help="comma-separated (default: sift,sp_temp,xfeat)")
    p.add_argument("--conditions", default="day,night", help="day,night (default both)")
    p.add_argument("--work", default="bench-work", help="maps and poses go here (reused)")
    p.add_argument("--latency", type=float, default=None,
                   help="fixed registration latency in stream seconds (default: each registration's CPU time)")
    p.add_argument("--xfeat-matcher", default="xfeat", choices=("xfeat", "xfeat_lg"),
                   help="matcher that triangulates the map's XFeat points (default: xfeat, mutual NN)")
    p.add_argument("--fps", type=float, default=0.0, help="frame rate of image folders (default: 30, video: 10)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.add_argument("--config", default=None, help="parameters YAML for every run")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter for every run (repeatable), e.g. --set max_head_speed_m_s=20 "
                        "for a car (kitti-snippet-1 moves 12 m/s)")
    p.add_argument("--calibrate", action="store_true",
                   help="also print the mean position NEES over every published pose for a grid of "
                        "track_noise_px x track_drift_m (the covariance's two scales; the protocol picks the "
                        "pair closest to 3 on the calibration scenes, then checks it on others)")
    p.set_defaults(func=run)


def _streams(scene: Path):
    """[(name, folder of the sequence, gt cameras.csv, map images or None, scored names or None)]."""
    from ..io.cameras import read_cameras_csv
    from ..io.images import list_images
    if (scene / "sequences").is_dir():
        out = []
        for seq in sorted(p for p in (scene / "sequences").iterdir() if p.is_dir()):
            out.append((f"{scene.name}/{seq.name}", seq, seq / "cameras.csv", None, None))
        return out, scene / "images", scene / "cameras.csv", None, 30.0
    names = list_images(scene / "images")
    map_names = names[0::2]
    gt = read_cameras_csv(scene / "cameras.csv")
    scored = {n for n in names if n not in set(map_names) and n in gt}
    return [(scene.name, scene, scene / "cameras.csv", map_names, scored)], scene / "images", \
        scene / "cameras.csv", map_names, VIDEO_FPS


def _map_for(scene: Path, work: Path, photos: Path, cams: Path, map_names, kinds, xfeat_matcher: str) -> Path:
    from ..map.build import MapBuildOptions, build_map
    from ..io.cameras import read_cameras_csv
    map_dir = work / f"{scene.name}-map-{'-'.join(kinds)}"
    if (map_dir / "manifest.json").is_file():
        return map_dir
    names_file = None
    if map_names is not None:
        work.mkdir(parents=True, exist_ok=True)
        names_file = work / f"{scene.name}-map_images.txt"
        names_file.write_text("\n".join(map_names) + "\n")
    gt = read_cameras_csv(cams)
    single = len({(c.width, c.height, c.fx, c.fy, c.cx, c.cy) for c in gt.values()}) == 1
    log.info("building the map of %s (%s)", scene.name, ", ".join(kinds))
    build_map(photos, map_dir, names_file=names_file, cameras_csv=cams, align_csv=cams,
              options=MapBuildOptions(features=list(kinds), single_camera=single, xfeat_matcher=xfeat_matcher),
              overwrite=True)
    return map_dir


def run(args) -> int:
    from ..eval.continuous import continuous_stats, format_continuous
    from ..io.cameras import read_cameras_csv
    from ..io.poses import PoseLogWriter
    from ..io.sources import image_folder_frames
    from ..localizer import Localizer
    from ..map.format import LocalizationMap
    from ..registration import intrinsics_lookup, register_frames_tracked

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    base = LocalizerConfig.from_yaml(args.config) if args.config else LocalizerConfig()
    overrides = {}
    for item in args.set:
        import yaml
        from ..cli import CliError
        if "=" not in item:
            raise CliError(f"--set must be NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        overrides[k.strip()] = yaml.safe_load(v)
    try:
        base = LocalizerConfig.from_mapping({**base.to_dict(), **overrides})
        cfgs = {m: LocalizerConfig(**{**base.to_dict(), "method": m, "track": True}).validate() for m in methods}
    except ValueError as exc:
        from ..cli import CliError
        raise CliError(str(exc)) from None
    kinds = sorted({c.feature_kind for c in cfgs.values()} | {"sift"}, key=lambda k: k != "sift")
    work = Path(args.work)
    results, table, all_parts = {}, [], []
    for scene_arg in args.scene:
        scene = Path(scene_arg)
        streams, photos, cams, map_names, fps = _streams(scene)
        fps = args.fps or fps
        lmap = LocalizationMap(_map_for(scene, work, photos, cams, map_names, kinds, args.xfeat_matcher))
        for label, seq, gt_csv, _, scored in streams:
            gt = read_cameras_csv(gt_csv)
            registrable = _registrable(seq)
            for cond in conditions:
                folder = seq / ("images" if cond == "day" else "images_night")
                for m in methods:
                    loc = Localizer(LocalizerConfig(**{**cfgs[m].to_dict(), "map_path": str(lmap.path)}), map=lmap)
                    regs, track_s, parts = [], [], []

                    def keep(row, o, _track=track_s, _parts=parts, _gt=gt, _scored=scored):
                        if o is None:
                            return
                        if o.has_pose or o.source == "gated":   # frames the tracker worked on
                            _track.append(o.track_time_s)
                        if o.has_pose and o.covariance_unit is not None and row.name in _gt \
                                and (_scored is None or row.name in _scored):
                            d = row.camera.center - _gt[row.name].center
                            _parts.append((d, np.asarray(o.covariance_unit)[:3, :3], o.since_registration_s,
                                           o.residual_px))
                    out = work / f"{label.replace('/', '-')}-{cond}-{m}-tracked.csv"
                    t0 = time.perf_counter()
                    with PoseLogWriter(out, overwrite=True) as w:
                        rows = register_frames_tracked(loc, image_folder_frames(folder, rate_hz=fps),
                                                       intrinsics_lookup(gt), writer=w, latency_s=args.latency,
                                                       on_registration=regs.append, on_row=keep)
                    s = continuous_stats(rows, gt, scored, registrable)
                    s["track_ms_median"] = float(np.median(track_s) * 1e3) if track_s else float("nan")
                    s["track_ms_p95"] = float(np.percentile(track_s, 95) * 1e3) if track_s else float("nan")
                    s.update(_registration_stats(regs, gt, rows))
                    s["wall_s"] = time.perf_counter() - t0
                    all_parts.extend(parts)
                    key = f"{label} {cond} {m}"
                    results[key] = s
                    table.append((key, s))
                    print(format_continuous([(key, s)]).splitlines()[-1], flush=True)
    print()
    print(format_continuous(table))
    print("\ncold start (first published pose vs first registration; registrations by verdict):")
    for key, s in table:
        print(f"  {key}: first pose at frame {s['first_pose_frame']} "
              f"{s['first_pose_error_m']:.3f} m off; first registration {s['first_registration_error_m']:.3f} m off; "
              f"registration median {s['registration_time_median_s']:.2f} s; verdicts {s['verdicts']}; "
              f"tracking + gates {s['track_ms_median']:.1f} ms median, {s['track_ms_p95']:.1f} ms p95 per frame")
    if args.calibrate:
        sig = np.array([p[3] for p in all_parts], float)
        sig = sig[np.isfinite(sig)]
        if sig.size:
            print(f"\ntracking PnP residual sigma: median {np.median(sig):.2f} px, p90 {np.percentile(sig, 90):.2f} px "
                  f"over {sig.size} published tracked poses")
        for residual in (False, True):
            grid = calibration_grid(all_parts, residual=residual)
            print(f"\nmean position NEES over {len(all_parts)} published poses (rows: track_noise_px"
                  f"{' as the floor of the residual sigma' if residual else ''}, columns: track_drift_m in "
                  "m/sqrt(s)); 3 is consistent:")
            drifts = sorted({q for _, q in grid})
            print("noise \\ drift | " + " | ".join(f"{q:g}" for q in drifts))
            for n in sorted({n for n, _ in grid}):
                print(f"{n:g} | " + " | ".join(f"{grid[(n, q)]:.2f}" for q in drifts))
            best = min(grid, key=lambda k: abs(np.log(grid[k] / 3.0)) if np.isfinite(grid[k]) and grid[k] > 0
                       else np.inf)
            print(f"closest to 3: track_noise_px {best[0]:g}, track_drift_m {best[1]:g} (mean NEES {grid[best]:.2f})")
            results["calibration_residual" if residual else "calibration"] = \
                {f"{n:g},{q:g}": v for (n, q), v in grid.items()}
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": f"{platform.machine()} {platform.processor()}",
                                               "latency": args.latency, "results": results}, indent=2, default=str))
    return 0


def _registrable(seq: Path) -> set | None:
    """Frames outside head turns with the landmark in view (labels.csv of ``egoreg synth``), or
    None for a scene without such labels (a real video: every frame counts)."""
    from ..io.files import InputError
    from ..io.labels import registrable_frames
    if not (seq / "labels.csv").is_file():
        return None
    try:
        return set(registrable_frames(seq))
    except InputError:
        return None


def _registration_stats(regs, gt, rows) -> dict:
    from ..geometry import quat_to_rotmat

    def err(jr):
        r = jr.result
        c = -quat_to_rotmat(r.qvec).T @ r.tvec
        return float(np.linalg.norm(c - gt[jr.job.name].center)) if jr.job.name in gt else float("nan")
    ok = [jr for jr in regs if jr.result is not None and jr.result.success and jr.kind == "register"]
    verdicts: dict = {}
    for jr in regs:
        verdicts[jr.verdict] = verdicts.get(jr.verdict, 0) + 1
    first = next((r for r in rows if r.registered), None)
    first_err = float(np.linalg.norm(first.camera.center - gt[first.name].center)) \
        if first is not None and first.name in gt else float("nan")
    times = [jr.cpu_seconds for jr in regs]
    return {"verdicts": verdicts, "first_registration_error_m": err(ok[0]) if ok else float("nan"),
            "first_pose_error_m": first_err, "registrations": len(regs),
            "false_registrations_5m": int(sum(err(jr) > 5.0 for jr in ok)),
            "false_accepted_5m": int(sum(err(jr) > 5.0 for jr in ok if jr.accepted)),
            "registration_time_median_s": float(np.median(times)) if times else float("nan")}


NOISE_GRID = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
DRIFT_GRID = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2)


def calibration_grid(parts, noises=NOISE_GRID, drifts=DRIFT_GRID, residual: bool = False) -> dict:
    """(noise, drift) -> mean position NEES of ``parts`` = [(error (3,), unit PnP position
    covariance (3, 3), seconds since the registration, PnP residual sigma px)] under
    ``s^2 C + drift^2 dt I``, s = noise (``residual``: max(noise, residual sigma))."""
    out = {}
    for n in noises:
        for q in drifts:
            v = []
            for d, C, dt, sig in parts:
                s = max(n, sig) if residual and np.isfinite(sig) else n
                S = s * s * C + q * q * dt * np.eye(3)
                try:
                    v.append(float(d @ np.linalg.solve(S, d)))
                except np.linalg.LinAlgError:
                    pass
            out[(n, q)] = float(np.mean(v)) if v else float("nan")
    return out

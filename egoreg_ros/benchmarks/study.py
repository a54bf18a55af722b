"""``egoreg bench study``: the documented study of the paper's open choices (issue 13).

A grid file (YAML; ``config/study.yaml`` is the one of docs/BENCHMARKS.md) lists

* ``matchers``: matcher settings, each a method plus LocalizerConfig fields that change what
  the matcher returns (kernel_scale, graph_keypoints, spatial_weight, window_length, ...). Each
  is run once per scene and condition, the expensive part: features, retrieval, matching
  against every retrieved image, with the ratio test at its loosest (the grid's largest ratio);
* ``decisions``: lists of values of the fields that only decide on those matches (``ratio``,
  which is ``embedding_ratio`` for the embedding variants; ``verify_min_inliers``,
  ``verify_min_inlier_ratio``, ``verify_inliers_only``, ``min_inliers``, ``chance_margin``),
  crossed with every matcher setting and re-decided on the cached matches
  (``Localizer.pose_from_matches``). A stricter ratio threshold keeps exactly the pairs whose
  distance ratio is below it (the Hungarian step does not depend on the threshold), so this is
  the same result as a full run per setting. The matching stage's results are kept in
  ``WORK/<scene>-<protocol>/study-cache/`` and reused by a later run with the same setting, so
  a new decision grid costs only PnP (``--no-cache`` after a code change that alters matches).

Scenes: ``--scene`` (photos: the queries only) and ``--video`` (every frame through the front
end, the KLT window; the only scenes ``sp_temp`` runs on), each with the registration protocol
of ``bench register`` (maps shared with it through ``--work``). Per setting and scene it prints
correct registrations (within 5 m and 10 deg), false ones (registered, more than 5 m off), the
median PnP inliers of the correct ones and the median seconds per query; then, per method, the
settings ranked by the protocol of docs/BENCHMARKS.md: no false registration first, then the
most correct registrations summed over the scenes, then the most inliers.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import logging
import pickle
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import LocalizerConfig
from . import VIDEO_FPS

log = logging.getLogger(__name__)

DECISION_FIELDS = ("ratio", "verify_min_inliers", "verify_min_inlier_ratio", "verify_inliers_only",
                   "min_inliers", "chance_margin")
NO_POSE = 100000   # min_inliers of the matching stage (the top of its range): it stops before PnP (stage 2 decides)


def register(sub) -> None:
    p = sub.add_parser("study", help="study of the open choices: a grid of settings on the development scenes",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--grid", required=True, help="grid file (YAML: matchers, decisions), e.g. config/study.yaml")
    p.add_argument("--scene", action="append", default=[], help="photo scene folder (repeatable)")
    p.add_argument("--video", action="append", default=[], help="video scene folder (repeatable)")
    p.add_argument("--fps", type=float, default=0.0,
                   help="frame rate of the scenes' frames (default: video scenes 10 Hz, kitti-snippet-1's; photos 30)")
    p.add_argument("--conditions", default="night", help="comma-separated: day, night (default: night)")
    p.add_argument("--protocol", default="every2", choices=["every2", "every5"])
    p.add_argument("--methods", default="", help="only the grid's settings of these methods (comma-separated)")
    p.add_argument("--max-queries", type=int, default=0, help="only the first N queries per scene (0: all)")
    p.add_argument("--work", default="bench-work", help="folder for maps (shared with bench register)")
    p.add_argument("--json", help="also write every result to this JSON file")
    p.add_argument("--no-cache", action="store_true",
                   help="do not reuse or keep the matching stage's results (WORK/<scene>/study-cache/)")
    p.set_defaults(func=run)


def load_grid(path) -> tuple[list[dict], list[dict]]:
    """(matcher settings, decision settings) of a grid file; unknown fields are an error."""
    import yaml
    from ..io.files import InputError
    from ..matchers import METHODS
    data = yaml.safe_load(Path(path).read_text()) or {}
    known = set(LocalizerConfig().to_dict())
    matchers = data.get("matchers") or []
    if not matchers:
        raise InputError(f"{path}: no matcher settings (key 'matchers')")
    for m in matchers:
        if m.get("method") not in METHODS:
            raise InputError(f"{path}: matcher setting {m} has no known method ({', '.join(METHODS)})")
        bad = set(m) - known
        bad |= set(m) & set(DECISION_FIELDS)
        if bad:
            raise InputError(f"{path}: {sorted(bad)} in {m} are not matcher settings")
    dec = data.get("decisions") or {}
    bad = set(dec) - set(DECISION_FIELDS)
    if bad:
        raise InputError(f"{path}: {sorted(bad)} are not decision settings ({', '.join(DECISION_FIELDS)})")
    keys = list(dec)
    values = [v if isinstance(v, list) else [v] for v in dec.values()]
    decisions, seen = [], set()
    for combo in itertools.product(*values):
        d = dict(zip(keys, combo))
        if d.get("verify_min_inliers", 1) == 0:     # no verification: its other settings do nothing
            d = {k: v for k, v in d.items() if not k.startswith("verify_") or k == "verify_min_inliers"}
        key = json.dumps(d, sort_keys=True)
        if key not in seen:
            seen.add(key)
            decisions.append(d)
    return matchers, decisions or [{}]


class _Recorder:
    """The localizer's matcher, recording every query-database match with its distance ratios."""

    def __init__(self, inner):
        self.inner = inner
        self.records: dict[str, list] = {}
        self.keypoints: dict[str, np.ndarray] = {}

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def match(self, query, db):
        m = self.inner.match(query, db)
        r = getattr(self.inner, "last_ratios", None)
        r = np.zeros(len(m)) if r is None or len(r) != len(m) else np.asarray(r, np.float64)
        pid = np.asarray(db.point3D_ids)[m[:, 1]] if len(m) else np.zeros(0, np.int64)
        ok = pid >= 0
        self.keypoints[query.name] = query.features.keypoints
        self.records.setdefault(query.name, []).append((db.name, m[ok, 0], pid[ok], r[ok]))
        return m


def _cache_key(scene: Path, cond: str, config: LocalizerConfig, loosest, queries) -> str:
    """The matching stage's cache file name: scene, condition, the setting's whole config (the
    grid's fields and every default: a changed default is a new key), loosest ratio, queries
    and the package version (a code change that alters matches needs --no-cache or a new version)."""
    from .. import __version__
    blob = json.dumps([str(scene.resolve()), cond, config.to_dict(), loosest, list(queries), __version__],
                      sort_keys=True, default=str)
    return f"{scene.name}-{cond}-{config.method}-" + hashlib.sha1(blob.encode()).hexdigest()[:12]


def _label(setting: dict) -> str:
    rest = ", ".join(f"{k}={v}" for k, v in setting.items() if k != "method")
    return setting["method"] + (f" ({rest})" if rest else "")


def run(args) -> int:
    from ..eval.accuracy import FALSE_REGISTRATION_M, pose_errors
    from ..io.files import InputError
    from ..io.sources import image_folder_frames
    from ..localizer import ImageMatches, Localizer
    from ..matchers import is_embedding
    from ..registration import intrinsics_lookup, register_frames
    from .register import prepare_map

    matchers, decisions = load_grid(args.grid)
    if args.methods:
        keep = {m.strip() for m in args.methods.split(",")}
        matchers = [m for m in matchers if m["method"] in keep]
    scenes = [(Path(s), False) for s in args.scene] + [(Path(v), True) for v in args.video]
    if not scenes:
        raise InputError("give at least one --scene or --video")
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    for c in conditions:
        if c not in ("day", "night"):
            raise InputError(f"unknown condition {c!r}")
    loosest = max([d.get("ratio", 0.0) for d in decisions] + [0.0]) or None
    cfgs = [LocalizerConfig(**m).validate() for m in matchers]
    kinds = sorted({c.feature_kind for c in cfgs} | {"sift"}, key=lambda k: k != "sift")

    results = []   # one per (matcher setting, decision, scene, condition)
    for scene, video in scenes:
        sm = prepare_map(scene, args.protocol, kinds, Path(args.work), max_queries=args.max_queries)
        cams = intrinsics_lookup(sm.gt)
        for cond in conditions:
            folder = scene / ("images" if cond == "day" else "images_night")
            for mset, cfg in zip(matchers, cfgs):
                ratio_field = "embedding_ratio" if is_embedding(cfg.method) else "ratio"
                stage = {"min_inliers": NO_POSE, "verify_min_inliers": 0, "map_path": str(sm.map_dir)}
                if loosest is not None:
                    stage[ratio_field] = loosest
                loc = Localizer(replace(cfg, **stage), map=sm.lmap)
                if loc.needs_tracks and not video:
                    continue                      # sp_temp: sequences only
                cache = (sm.work / "study-cache" / (_cache_key(scene, cond, cfg, loosest, sm.queries) + ".pkl")
                         if not args.no_cache else None)
                if cache is not None and cache.is_file():
                    with open(cache, "rb") as fh:
                        records, kp_of, match_s = pickle.load(fh)
                    log.info("%s %s %s: matches from %s", scene.name, cond, _label(mset), cache)
                else:
                    rec = _Recorder(loc.matcher)
                    loc.matcher = rec
                    t0 = time.perf_counter()
                    frames = image_folder_frames(folder, None if loc.needs_tracks else sm.work / "queries.txt",
                                                 rate_hz=args.fps or (VIDEO_FPS if video else 30.0))
                    rows = register_frames(loc, frames, cams, sequence=loc.needs_tracks,
                                           register_only=set(sm.queries) if loc.needs_tracks else None)
                    match_s = {r.name: r.time_s for r in rows}
                    log.info("%s %s %s: matched %d queries in %.1f s", scene.name, cond, _label(mset), len(rows),
                             time.perf_counter() - t0)
                    records, kp_of = rec.records, rec.keypoints
                    if cache is not None:
                        cache.parent.mkdir(parents=True, exist_ok=True)
                        tmp = cache.with_suffix(".tmp")
                        with open(tmp, "wb") as fh:
                            pickle.dump((records, kp_of, match_s), fh)
                        tmp.replace(cache)
                for dec in decisions:
                    d = dict(dec)
                    thr = d.pop("ratio", None)
                    if not is_embedding(cfg.method) and cfg.method != "sift":
                        if thr is not None and thr != loosest:
                            continue              # no ratio test: one decision per ratio-free setting
                        thr = None
                    dcfg = replace(cfg, **d, map_path=str(sm.map_dir))
                    if thr is not None:
                        dcfg = replace(dcfg, **{ratio_field: thr})
                    out = {"setting": mset, "decision": {**dec} if thr is not None else d,
                           "scene": scene.name, "condition": cond, "queries": len(sm.queries)}
                    correct, false, inliers, times, registered, decide = 0, 0, [], [], 0, []
                    for q in sm.queries:
                        recs = records.get(q)
                        if recs is None or kp_of.get(q) is None:
                            continue
                        per_image = [ImageMatches(n, qi[r < thr] if thr is not None else qi,
                                                  p[r < thr] if thr is not None else p) for n, qi, p, r in recs]
                        res = loc.pose_from_matches(kp_of[q], per_image, cams(q), config=dcfg)
                        times.append(match_s.get(q, 0.0) + res.time_s)
                        decide.append(res.time_s)
                        if not res.success:
                            continue
                        registered += 1
                        dp, dr = pose_errors(sm.gt[q], (res.camera or cams(q)).with_pose(res.qvec, res.tvec))
                        if dp > FALSE_REGISTRATION_M:
                            false += 1
                        elif dr <= 10.0:
                            correct += 1
                            inliers.append(res.num_inliers)
                    out.update(registered=registered, correct=correct, false=false,
                               median_inliers=float(statistics.median(inliers)) if inliers else 0.0,
                               median_time_s=float(statistics.median(times)) if times else float("nan"),
                               median_decide_s=float(statistics.median(decide)) if decide else float("nan"))
                    results.append(out)
                    print(f"{scene.name:18s} {cond:5s} {_label({**mset, **out['decision']}):70s} "
                          f"correct {correct:2d}/{len(sm.queries)}  false {false}  inliers {out['median_inliers']:6.0f}"
                          f"  {out['median_time_s']:.2f} s/query (decision {out['median_decide_s']:.2f} s)", flush=True)
    summary = rank(results)
    print("\nper method, settings ranked (no false registration, then correct, then inliers):")
    for line in format_ranking(summary):
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps({"grid": str(args.grid), "results": results,
                                               "ranking": summary}, indent=2, default=str))
    return 0


def rank(results: list[dict]) -> list[dict]:
    """One row per (setting + decision), summed over scenes and conditions, ranked per method."""
    agg: dict[str, dict] = {}
    for r in results:
        key = json.dumps({**r["setting"], **r["decision"]}, sort_keys=True)
        a = agg.setdefault(key, {"method": r["setting"]["method"], "setting": {**r["setting"], **r["decision"]},
                                 "correct": 0, "false": 0, "queries": 0, "inliers": [], "times": [], "per_scene": {}})
        a["correct"] += r["correct"]
        a["false"] += r["false"]
        a["queries"] += r["queries"]
        a["inliers"].append(r["median_inliers"])
        a["times"].append(r["median_time_s"])
        a["per_scene"][f"{r['scene']} {r['condition']}"] = f"{r['correct']}/{r['queries']} ({r['false']} false)"
    rows = []
    for a in agg.values():
        a["median_inliers"] = float(np.median(a.pop("inliers")))
        a["median_time_s"] = float(np.nanmedian(a.pop("times")))
        rows.append(a)
    rows.sort(key=lambda a: (a["method"], a["false"] > 0, -a["correct"], a["false"], -a["median_inliers"]))
    return rows


def format_ranking(rows: list[dict]) -> list[str]:
    return [f"{_label(a['setting']):80s} correct {a['correct']:3d}/{a['queries']:<3d} false {a['false']:2d}  "
            f"inliers {a['median_inliers']:6.0f}  {a['median_time_s']:.2f} s/query  "
            + "; ".join(f"{k}: {v}" for k, v in a["per_scene"].items()) for a in rows]

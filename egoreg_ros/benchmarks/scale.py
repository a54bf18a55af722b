"""``egoreg bench scale``: landmark-size maps, per number of photos.

Per size N (``--photos 100,300,1000``), in ``--work DIR``:
1. the site scene ``egoreg synth --photos N`` (reused when ``DIR/site<N>`` exists; its query
   sequences walk_a and walk_b are the same walks at every N);
2. ``egoreg map build --features sift,xfeat`` with the ground-truth intrinsics, aligned
   (retrieval pairs: 20 neighbours per image), in a child process, in-process or on local Ray
   (``--build-executor``; an interrupted build of an earlier run is resumed): time by stage (the
   manifest's), peak RSS of that process (``wait4``) and peak PSS of its whole process tree
   (Ray's workers included; sampled every 2 s), disk size;
3. loading: a fresh process opens the map as the node and ``egoreg register`` do
   (``LocalizationMap`` + both retrieval indexes): wall time and peak RSS;
4. registration: every ``--query-step``-th frame of each sequence, by day and night, for each
   of ``--methods``, as independent photos (no front end, so per-query cost is comparable
   across sizes): median / p95 time per query, registered fraction, median position error
   of the registered ones, and retrieval recall@K: the fraction of queries whose
   ground-truth best database image (most map points of that image projecting into the
   query's ground-truth view, occlusion ignored) is among the K retrieved.

``--replicate F``: the largest built map's images repeated F times (renamed, their 3D points
copied with new ids, the retrieval index's rows repeated) make a map of F x N images with
the per-image array sizes of a built one: not a reconstruction, a measure of what loading
and per-query cost do at that size (load time and RSS; registration time, the retrieved
set staying at top-K). Labelled "replicated" in the output.

``--ray-speedup``: at the smallest size, extraction and matching are also run on a local Ray
instance of 1 and of 2 workers (build stopped after matching) and the speed-ups reported.
Figures go to docs/BENCHMARKS.md with this command.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def register(bsub) -> None:
    p = bsub.add_parser("scale", help="landmark-size maps: build, load and registration cost per map size",
                        description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--photos", default="100,300,1000", help="comma-separated map sizes (default 100,300,1000)")
    p.add_argument("--work", required=True, metavar="DIR", help="scenes and maps are made (or reused) here")
    p.add_argument("--methods", default="sift,xfeat", help="registration methods (default sift,xfeat)")
    p.add_argument("--conditions", default="day,night")
    p.add_argument("--query-step", type=int, default=6, help="register every k-th sequence frame (default 6)")
    p.add_argument("--features", default="sift,xfeat", help="map features (default sift,xfeat)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--replicate", type=int, default=0, metavar="F",
                   help="also measure loading and registration on the largest map repeated F times")
    p.add_argument("--ray-speedup", action="store_true",
                   help="also time extraction and matching on local Ray with 1 and 2 workers (smallest size)")
    p.add_argument("--build-executor", choices=("local", "ray"), default="local",
                   help="map builds in-process (local, default: the build's peak RSS is one process's) "
                        "or on a local Ray instance of all CPUs (ray: what `egoreg map build` does by "
                        "default when Ray is installed; memory is then the process tree's PSS)")
    p.add_argument("--json", help="write the results here")
    p.set_defaults(func=run)


def _tree_pss_mb(root: int) -> float:
    """Proportional set size (MB) of process ``root`` and all its descendants (shared pages
    counted once in all: Ray's workers and its object store), from /proc; 0 where unreadable."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d.name))
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, []))
        try:
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1])
                    break
        except (OSError, ValueError):
            pass
    return total / 1024


def _child(cmd: list, sample_s: float = 2.0) -> tuple[float, float, float, list]:
    """Run ``cmd``; (wall s, peak RSS MB of that process (``wait4``), peak PSS MB of its whole
    process tree (Ray workers included), the tree's PSS every ``sample_s`` as (s, MB) pairs,
    thinned to one per 10 s)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd)
    peak, series = 0.0, []
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        pss = _tree_pss_mb(p.pid)
        peak = max(peak, pss)
        t = time.perf_counter() - t0
        if not series or t - series[-1][0] >= 10.0:
            series.append((round(t, 1), round(pss, 1)))
        time.sleep(sample_s)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed with status {p.returncode}")
    return time.perf_counter() - t0, ru.ru_maxrss / 1024, peak, series


def _egoreg(*args) -> list:
    return [sys.executable, "-m", "egoreg_ros", *map(str, args)]


def load_probe(map_dir: str) -> None:
    """(child process) open a map as the node does; print load time and peak RSS as JSON."""
    import resource
    t0 = time.perf_counter()
    from ..map.format import LocalizationMap
    m = LocalizationMap(map_dir)
    for kind in m.feature_kinds:
        m.retrieval(kind)
    t = time.perf_counter() - t0
    print(json.dumps({"load_s": t, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "db_images": len(m.cameras)}))


def replicate_map(src, out, factor: int) -> Path:
    """A map of ``factor`` copies of every database image of ``src`` (see the module doc)."""
    import shutil

    import scipy.sparse as sp

    from ..map.format import LocalizationMap, MapWriter
    from ..retrieval.vocab_tree import index_from_arrays, index_to_arrays
    m = LocalizationMap(src, lazy=False)
    ids = m.point_ids
    step = int(ids.max(initial=0)) + 1
    names = m.db_names
    cams = []
    for k in range(factor):
        cams.extend(replace(m.cameras[n], name=f"r{k}_{n}") for n in names)
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    with MapWriter(out) as w:
        shutil.copytree(Path(src) / "reconstruction", w.path("reconstruction"))
        w.write_cameras(cams)
        with np.load(Path(src) / "points3D.npz") as z:
            tl = z["track_length"]
        w.save_npz("points3D.npz", {"ids": np.concatenate([ids + k * step for k in range(factor)]),
                                    "xyz": np.tile(m.points_xyz, (factor, 1)), "track_length": np.tile(tl, factor)})
        for kind in m.feature_kinds:
            K = m._kind(kind)
            a = K.arrays
            n_kp = int(K.offsets[-1])
            for key in ("keypoints", "scales", "orientations", "descriptors", "scores"):
                arr = np.asarray(a[key])
                w.save_npy(f"features/{kind}/{key}.npy", np.concatenate([arr] * factor))
            pid = np.asarray(a["point3D_ids"])
            w.save_npy(f"features/{kind}/point3D_ids.npy",
                       np.concatenate([np.where(pid >= 0, pid + k * step, -1) for k in range(factor)]))
            w.save_npy(f"features/{kind}/names.npy", np.asarray([f"r{k}_{n}" for k in range(factor) for n in K.names]))
            w.save_npy(f"features/{kind}/offsets.npy", np.concatenate(
                [[0]] + [K.offsets[1:] + k * n_kp for k in range(factor)]).astype(np.int64))
            w.save_npy(f"features/{kind}/image_sizes.npy", np.tile(K.image_sizes, (factor, 1)))
            for rel in (Path(src) / "features" / kind).glob("extra.*.npy"):
                w.save_npy(f"features/{kind}/{rel.name}", np.concatenate([np.load(rel)] * factor))
            with np.load(Path(src) / "retrieval" / f"{kind}.npz") as z:
                arrays = {k: z[k] for k in z.files}
            idx = index_from_arrays(arrays)
            idx.db_vectors = sp.vstack([idx.db_vectors] * factor).tocsr()
            w.save_npz(f"retrieval/{kind}.npz", index_to_arrays(idx))
        man = dict(m.manifest)
        stats = dict(man.get("stats", {}), replicated_from=str(src), replication_factor=factor)
        w.commit(features=m.feature_kinds, parameters=man.get("parameters"), stats=stats,
                 alignment=man.get("alignment"), retrieval=man.get("retrieval"), frame=man.get("frame"))
    return out


def _disk_mb(d: Path) -> float:
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file()) / 1e6


def _best_db_image(m, incidence, names, gt_cam) -> str | None:
    X = m.points_xyz
    R, t = gt_cam.R, np.asarray(gt_cam.tvec, np.float64)
    Xc = X @ R.T + t
    z = Xc[:, 2]
    ok = z > 0.1
    u = gt_cam.fx * Xc[:, 0] / np.where(ok, z, 1) + gt_cam.cx
    v = gt_cam.fy * Xc[:, 1] / np.where(ok, z, 1) + gt_cam.cy
    vis = ok & (u >= 0) & (u < gt_cam.width) & (v >= 0) & (v < gt_cam.height)
    counts = incidence @ vis.astype(np.float64)
    return names[int(np.argmax(counts))] if counts.max() > 0 else None


def _incidence(m, kind: str):
    import scipy.sparse as sp
    row_of = {int(p): r for r, p in enumerate(m.point_ids)}
    names = m.db_names
    rows, cols = [], []
    for i, n in enumerate(names):
        pid = m.db_image(n, kind).point3D_ids
        pid = pid[pid >= 0]
        cols.extend(row_of[int(p)] for p in np.unique(pid))
        rows.extend([i] * len(np.unique(pid)))
    return names, sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(names), len(m.point_ids)))


def _register_queries(map_dir: Path, scene: Path, method: str, condition: str, step: int) -> dict:
    from ..config import LocalizerConfig
    from ..io.cameras import read_cameras_csv
    from ..io.sources import image_folder_frames
    from ..localizer import Localizer
    from ..registration import intrinsics_lookup, register_frames
    cfg = LocalizerConfig(method=method, map_path=str(map_dir))
    loc = Localizer(cfg)
    names, inc = _incidence(loc.map, cfg.feature_kind)
    times, errs, hits, n_q, n_ok = [], [], [], 0, 0
    for seq in sorted((scene / "sequences").iterdir()):
        gt = read_cameras_csv(seq / "cameras.csv")
        folder = seq / ("images" if condition == "day" else "images_night")
        frames = sorted(p.name for p in folder.iterdir())[::step]
        lst = seq / f".bench_scale_{step}.txt"
        lst.write_text("\n".join(frames) + "\n")

        def on_row(row, res, gt=gt):
            nonlocal n_q, n_ok
            n_q += 1
            times.append(row.time_s)
            if row.registered:
                n_ok += 1
                errs.append(float(np.linalg.norm(row.camera.center - gt[row.name].center)))
            best = _best_db_image(loc.map, inc, names, gt[row.name])
            if best is not None and res is not None:
                hits.append(best in res.retrieved)

        register_frames(loc, image_folder_frames(folder, lst), intrinsics_lookup(gt), sequence=False, on_row=on_row)
        lst.unlink()
    return {"queries": n_q, "registered_fraction": n_ok / max(1, n_q),
            "median_time_s": float(np.median(times)) if times else None,
            "p95_time_s": float(np.percentile(times, 95)) if times else None,
            "median_error_m": float(np.median(errs)) if errs else None,
            "recall_at_k": float(np.mean(hits)) if hits else None, "k": cfg.retrieval_top_k}


def _ray_speedup(scene: Path, work: Path, features: str) -> dict:
    out = {}
    for w in (1, 2):
        d = work / f"ray{w}"
        cmd = _egoreg("map", "build", "--images", scene / "images", "--cameras", scene / "cameras.csv",
                      "--features", features, "--out", d / "map", "--work-dir", d / "work", "--workers", w,
                      "--matching", "retrieval", "--stop-after", "match", "--keep-work")
        if (d / "work").exists():
            import shutil
            shutil.rmtree(d / "work")
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode not in (0, 3):
            raise RuntimeError(p.stderr[-2000:])
        st = _parse_stage_times(p.stderr)
        out[w] = st
    return {"workers_1": out[1], "workers_2": out[2],
            "speedup_extract": out[1]["extract_s"] / out[2]["extract_s"],
            "speedup_match": out[1]["match_s"] / out[2]["match_s"]}


def _parse_stage_times(log_text: str) -> dict:
    import re
    t = {}
    for stage in ("extract", "match"):
        m = re.findall(rf"{stage}: (?:.*?)done in ([0-9.]+) s", log_text)
        if m:
            t[f"{stage}_s"] = float(m[-1])
    return t


def run(args) -> int:
    from ..cli import CliError
    try:
        sizes = [int(s) for s in args.photos.split(",") if s.strip()]
    except ValueError:
        raise CliError("--photos takes comma-separated integers") from None
    if not sizes or min(sizes) < 10:
        raise CliError("--photos: sizes of at least 10 photos")
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    methods = [m for m in args.methods.split(",") if m]
    conditions = [c for c in args.conditions.split(",") if c]
    results = {}
    for n in sizes:
        scene, map_dir = work / f"site{n}", work / f"map{n}"
        r = {"photos": n}
        if not (scene / "scene.json").is_file():
            r["synth_s"], r["synth_rss_mb"], _, _ = _child(_egoreg("synth", "--out", scene, "--photos", n,
                                                                   "--seed", args.seed))
        if not (map_dir / "manifest.json").is_file():
            executor = ["--no-ray"] if args.build_executor == "local" else []
            if (map_dir.parent / f"{map_dir.name}.work").is_dir():
                executor.append("--resume")      # an interrupted build of this bench: continue it
            (r["build_wall_s"], r["build_rss_mb"], r["build_tree_pss_mb"],
             r["build_pss_series"]) = _child(_egoreg(
                "map", "build", "--images", scene / "images", "--cameras", scene / "cameras.csv",
                "--align", scene / "cameras.csv", "--features", args.features, "--out", map_dir,
                "--matching", "retrieval", "--seed", args.seed, *executor))
            r["build_executor"] = args.build_executor
        man = json.loads((map_dir / "manifest.json").read_text())
        st = man["stats"]
        r.update({"stage_s": st["timings"], "registered_images": st["registered_images"],
                  "points3D": st["points3D"], "pairs": st.get("pairs"), "verified_pairs": st.get("verified_pairs"),
                  "matching": st.get("matching"), "build_peak_rss_mb": st.get("peak_rss_mb"),
                  "disk_mb": _disk_mb(map_dir)})
        p = subprocess.run([sys.executable, "-c", f"from egoreg_ros.benchmarks.scale import load_probe; "
                                                  f"load_probe({str(map_dir)!r})"], capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        r["load"] = json.loads(p.stdout.strip().splitlines()[-1])
        r["registration"] = {}
        for method in methods:
            for cond in conditions:
                t0 = time.perf_counter()
                q = _register_queries(map_dir, scene, method, cond, args.query_step)
                r["registration"][f"{method}/{cond}"] = q
                log.info("N=%d %s %s: %s (%.0f s)", n, method, cond, q, time.perf_counter() - t0)
        results[n] = r
        _print(r)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    if args.replicate > 1:
        n = max(sizes)
        rep = work / f"map{n}x{args.replicate}"
        if not (rep / "manifest.json").is_file():
            replicate_map(work / f"map{n}", rep, args.replicate)
        r = {"photos": f"{n} x {args.replicate} (replicated)", "disk_mb": _disk_mb(rep)}
        p = subprocess.run([sys.executable, "-c", f"from egoreg_ros.benchmarks.scale import load_probe; "
                                                  f"load_probe({str(rep)!r})"], capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        r["load"] = json.loads(p.stdout.strip().splitlines()[-1])
        r["registration"] = {f"{m}/{c}": _register_queries(rep, work / f"site{n}", m, c, args.query_step)
                             for m in methods for c in conditions}
        results["replicated"] = r
        print(f"\n== replicated map {r['photos']}: disk {r['disk_mb']:.0f} MB, load {r['load']['load_s']:.2f} s, "
              f"{r['load']['rss_mb']:.0f} MB RSS")
        for k, q in r["registration"].items():
            print(f"  {k:12s} median {q['median_time_s']:.2f} s  p95 {q['p95_time_s']:.2f} s  "
                  f"registered {q['registered_fraction']:.0%} of {q['queries']}")
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    if args.ray_speedup:
        n = min(sizes)
        results["ray_speedup"] = _ray_speedup(work / f"site{n}", work / "ray", args.features)
        print("Ray speed-up 1 -> 2 workers:", json.dumps(results["ray_speedup"], indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    return 0


def _print(r: dict) -> None:
    t = r["stage_s"]
    print(f"\n== {r['photos']} photos: {r['registered_images']} registered, {r['points3D']} points, "
          f"{r['pairs']} pairs ({r['matching']}), {r['verified_pairs']} verified")
    print("  build: " + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in t.items())
          + f"; peak RSS {r.get('build_rss_mb') or r.get('build_peak_rss_mb') or 0:.0f} MB"
          + (f" (process tree PSS {r['build_tree_pss_mb']:.0f} MB)" if r.get("build_tree_pss_mb") else "")
          + f"; disk {r['disk_mb']:.0f} MB")
    print(f"  load: {r['load']['load_s']:.2f} s, {r['load']['rss_mb']:.0f} MB RSS")
    def fmt(v, f):
        return "-" if v is None else format(v, f)

    for k, q in r["registration"].items():
        print(f"  {k:12s} median {fmt(q['median_time_s'], '.2f')} s  p95 {fmt(q['p95_time_s'], '.2f')} s  "
              f"registered {q['registered_fraction']:.0%} of {q['queries']}  median err "
              f"{fmt(q['median_error_m'], '.2f')} m  recall@{q['k']} {fmt(q['recall_at_k'], '.2f')}")

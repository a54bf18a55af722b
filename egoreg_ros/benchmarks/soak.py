"""``egoreg bench soak``: the node's memory over a long looped replay (does it leak?).

A recording replays in a loop (``egoreg bag play --loop --restamp``: stamps shifted to the
wall clock at every pass, so they keep increasing) into the localizer node in its own process,
for ``--minutes``. The node's resident set size (VmRSS of its process) is sampled every
``--sample-s`` seconds (10) and printed as it goes, then summarised: at start (the first sample
after the node is up), after the first minute (the map, the models and the allocator's pools
are warm by then), at the end, and the maximum, with the poses received. Target (issue 11):
the end value within 10% of the one-minute value. A benchmark, not a test: run by hand, figures
in docs/BENCHMARKS.md with the command and the machine.

Without ``--bag``/``--map`` it generates the synthetic landmark (``egoreg synth --small``),
builds its SIFT map and writes the day sequence walk_a as a bag, in ``--work`` (a temporary
folder by default; a few minutes on 2 cores).
"""
from __future__ import annotations

import json
import platform
import tempfile
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("soak", help="node memory (RSS) over a long looped replay",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="how long to replay (default: 30)")
    p.add_argument("--sample-s", type=float, default=10.0, help="seconds between RSS samples (default: 10)")
    p.add_argument("--bag", help="rosbag2 to loop (default: the synthetic day sequence, generated)")
    p.add_argument("--map", dest="map_path", help="map folder (default: the synthetic landmark's, built)")
    p.add_argument("--method", default="sift", help="registration method (default: sift)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default: 1)")
    p.add_argument("--work", help="folder for the generated data (default: a temporary folder)")
    p.add_argument("--json", dest="json_out", help="also write the figures to this JSON file")
    p.set_defaults(func=run)


def rss_bytes(pid: int) -> int | None:
    """Resident set size of process ``pid`` (Linux /proc), None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def summarize_rss(samples: list[tuple[float, int]], warm_s: float = 60.0) -> dict:
    """samples: (seconds since start, bytes). Start, after ``warm_s``, end, max (MiB) and the
    end's change relative to the warm value."""
    if not samples:
        return {}
    mib = lambda b: round(b / 2**20, 1)  # noqa: E731
    warm = next((b for t, b in samples if t >= warm_s), samples[-1][1])
    end = samples[-1][1]
    return {"samples": len(samples), "rss_start_mib": mib(samples[0][1]), "rss_after_1_min_mib": mib(warm),
            "rss_end_mib": mib(end), "rss_max_mib": mib(max(b for _, b in samples)),
            "end_vs_1_min_percent": round(100.0 * (end - warm) / warm, 1) if warm else None}


def _synthetic_inputs(work: Path) -> tuple[Path, Path]:
    from ..io.bag import write_bag
    from ..io.sources import frames_from_folder
    from ..io.cameras import read_cameras_csv
    from ..map.build import MapBuildOptions, build_map
    from ..synth import generate
    scene = work / "scene"
    if not (scene / "cameras.csv").is_file():
        print(f"[soak] generating the synthetic landmark in {scene}", flush=True)
        generate(scene, seed=0, preset="small", overwrite=True)
    map_dir = work / "map"
    if not (map_dir / "manifest.json").is_file():
        print(f"[soak] building its map in {map_dir}", flush=True)
        cams = scene / "cameras.csv"
        build_map(scene / "images", map_dir, cameras_csv=cams, align_csv=cams, options=MapBuildOptions(),
                  overwrite=True)
    bag = work / "day.bag"
    if not bag.exists():
        seq = scene / "sequences" / "walk_a"
        write_bag(bag, frames_from_folder(seq / "images", gray=True), cameras=read_cameras_csv(seq / "cameras.csv"),
                  encoding="mono8")
    return map_dir, bag


def run(args) -> int:
    import sys

    from ..cli import CliError
    from ..ros.harness import RosProcess, PoseCollector, allocate_domain_id, ros_env, start_node
    if (args.bag is None) != (args.map_path is None):
        raise CliError("give both --bag and --map, or neither (then the synthetic landmark is used)")
    if not args.minutes > 0 or not args.sample_s > 0:
        raise CliError("--minutes and --sample-s must be positive")
    tmp = None
    if args.bag is None:
        work = Path(args.work) if args.work else Path(tmp := tempfile.mkdtemp(prefix="egoreg-soak-"))
        work.mkdir(parents=True, exist_ok=True)
        map_dir, bag = _synthetic_inputs(work)
    else:
        map_dir, bag = Path(args.map_path), Path(args.bag)
    domain = allocate_domain_id()
    params = {"map_path": str(map_dir.resolve()), "method": args.method}
    collector = PoseCollector(domain)
    node = start_node(domain, params)
    play = None
    samples: list[tuple[float, int]] = []
    try:
        if not collector.wait_for(lambda c: c.pose_publishers() > 0 or node.poll() is not None, 300.0) \
                or node.poll() is not None:
            print(node.log()[-4000:], file=sys.stderr)
            raise CliError("the node did not come up")
        play = RosProcess([sys.executable, "-m", "egoreg_ros", "bag", "play", str(bag), "--loop", "--restamp",
                           "--rate", str(args.rate), "--wait-for-subscribers", "1", "--wait-timeout", "30"],
                          ros_env(domain), "bag-play")
        t0 = time.monotonic()
        deadline = t0 + 60.0 * args.minutes
        next_sample = t0
        while time.monotonic() < deadline:
            if node.poll() is not None or play.poll() is not None:
                print(f"[soak] stopped early: node exit {node.poll()}, player exit {play.poll()}", file=sys.stderr)
                print(node.log()[-3000:], file=sys.stderr)
                break
            if time.monotonic() >= next_sample:
                rss = rss_bytes(node.proc.pid)
                if rss is not None:
                    t = time.monotonic() - t0
                    samples.append((t, rss))
                    print(f"[soak] t={t:7.1f} s  node RSS {rss / 2**20:7.1f} MiB  poses {len(collector.poses)}",
                          flush=True)
                next_sample += args.sample_s
            time.sleep(min(0.5, max(0.0, next_sample - time.monotonic())))
        play.stop()
        diag = collector.last_diagnostics()
        node_rc = node.stop()
    finally:
        collector.close()
        node.close()
        if play is not None:
            play.close()
        if tmp:
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    figures = {"bag": str(bag), "map": str(map_dir), "method": args.method, "minutes": args.minutes,
               "sample_s": args.sample_s, "poses": len(collector.poses), "node_exit": node_rc,
               "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
               **summarize_rss(samples)}
    if diag is not None:
        figures["node_counters"] = {k: diag.values[k] for k in ("frames_received", "registrations", "registered",
                                                                 "frames_dropped") if k in diag.values}
    pct = figures.get("end_vs_1_min_percent")
    figures["target_end_within_10_percent_of_1_min"] = (abs(pct) <= 10.0) if pct is not None else None
    print(json.dumps(figures, indent=2))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(figures, indent=2) + "\n")
    return 0 if node_rc == 0 else 1

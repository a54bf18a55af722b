"""``egoreg bench replay``: the node's pose rate and latency while a recording replays over DDS.

Plays a bag (``egoreg bag play --restamp``: header stamps shifted to the wall clock, so a
pose's stamp is when its image was "captured") to the localizer node in its own process, and
collects ``~/pose`` in this one like an AR app. Reports the sustained pose rate (poses per
second between the first and the last pose), the latency from image stamp to pose reception
(median, p95), the node's own counters from ``/diagnostics`` and, when the bag has
``/ground_truth``, the registered fraction and pose errors. Figures go to docs/BENCHMARKS.md.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import machine_description


def register(sub) -> None:
    p = sub.add_parser("replay", help="pose rate and latency of the node while a bag replays over DDS",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--bag", required=True, help="rosbag2 to replay (e.g. written by `egoreg bag write --rate 30`)")
    p.add_argument("--map", dest="map_path", required=True, help="map folder")
    p.add_argument("--method", default="sift", help="registration method (default: sift)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default: 1)")
    p.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                   help="extra node parameter (repeatable), e.g. --param max_registration_rate:=0.0")
    p.add_argument("--params-file", action="append", default=[], metavar="YAML",
                   help="node parameters from a ROS 2 params file (repeatable, before --param), "
                        "e.g. config/localizer_realtime.yaml")
    p.add_argument("--node-script", default=None, help="run this script instead of `python -m egoreg_ros.ros.node`")
    p.add_argument("--player-qos", choices=["reliable", "best_effort"], default="reliable",
                   help="the bag player's reliability (reliable as ros2 bag play; best_effort as camera drivers)")
    p.add_argument("--no-fastdds-profile", action="store_true",
                   help="node and player without the shipped Fast DDS profile (the middleware's defaults)")
    p.add_argument("--json", dest="json_out", default=None, help="also write the figures to this JSON file")
    p.set_defaults(func=run)


def _parse_params(items) -> dict:
    import yaml
    out = {}
    for it in items:
        if ":=" not in it:
            from ..cli import CliError
            raise CliError(f"--param must be NAME:=VALUE, got {it!r}")
        k, v = it.split(":=", 1)
        out[k] = yaml.safe_load(v)
    return out


def _params_file(path) -> dict:
    """The node's parameters from a params file, checked against LocalizerConfig."""
    import yaml

    from ..cli import CliError
    from ..config import LocalizerConfig, read_params_file
    try:
        LocalizerConfig.from_yaml(path)               # unknown names or bad values: refused here
        return read_params_file(path)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise CliError(f"--params-file {path}: {exc}") from None


def summarize(run, duration_hint_s: float | None = None) -> dict:
    from ..ros.harness import match_ground_truth
    poses = run.poses
    lat = np.array([(p.received_ns - p.stamp_ns) / 1e9 for p in poses])
    recv = np.array([p.received_ns for p in poses]) / 1e9
    rate = (len(poses) - 1) / (recv[-1] - recv[0]) if len(poses) >= 2 and recv[-1] > recv[0] else 0.0
    out = {"poses": len(poses), "pose_rate_hz": round(float(rate), 2),
           "latency_median_s": round(float(np.median(lat)), 3) if lat.size else None,
           "latency_p95_s": round(float(np.percentile(lat, 95)), 3) if lat.size else None}
    if run.ground_truth:
        m = match_ground_truth(poses, run.ground_truth)
        out.update({"frames_with_ground_truth": len(run.ground_truth),
                    "registered_fraction": round(m["registered_fraction"], 3),
                    "median_position_error_m": round(float(np.median(m["position_m"])), 3) if m["position_m"].size else None,
                    "median_rotation_error_deg": round(float(np.median(m["rotation_deg"])), 2) if m["rotation_deg"].size else None,
                    "p95_position_error_m": round(float(np.percentile(m["position_m"], 95)), 3) if m["position_m"].size else None,
                    "max_position_error_m": round(float(m["position_m"].max()), 3) if m["position_m"].size else None,
                    "poses_over_1m_off": int(np.count_nonzero(m["position_m"] > 1.0)),
                    "poses_over_5m_off": int(np.count_nonzero(m["position_m"] > 5.0)),
                    "position_nees_mean": round(float(np.mean(m["position_nees"])), 2) if m["position_nees"].size else None})
    if run.diagnostics:
        out["node_diagnostics"] = run.diagnostics[-1].values
    return out


def run(args) -> int:
    from ..ros.harness import allocate_domain_id, run_replay
    params = {"map_path": str(Path(args.map_path).resolve()), "method": args.method}
    for path in args.params_file:
        params.update(_params_file(path))
    params.update(_parse_params(args.param))
    env = {"EGOREG_FASTDDS_PROFILE": "off"} if args.no_fastdds_profile else None
    r = run_replay(args.bag, params, allocate_domain_id(), node_script=args.node_script, rate=args.rate,
                   restamp=True, startup_timeout=300.0, play_timeout=3600.0, settle_s=3.0, env=env,
                   play_qos=args.player_qos, play_env=env)
    if r.node_rc != 0 or r.play_rc != 0:
        print(r.node_log[-4000:])
        print(r.play_log[-2000:])
    figures = {"bag": str(args.bag), "method": args.method, "rate": args.rate, "params": params,
               "player_qos": args.player_qos, "fastdds_profile": not args.no_fastdds_profile,
               "machine": machine_description(),
               "frames_published": _image_messages(args.bag), **summarize(r)}
    print(json.dumps(figures, indent=2))
    d = figures.get("node_diagnostics", {})
    if figures["frames_published"]:
        got = int(d.get("frames_received", 0))
        print(f"frames: published {figures['frames_published']}, received {got} "
              f"({100.0 * got / figures['frames_published']:.1f} %), front end {d.get('frames_front_end', '?')}, "
              f"registrations {d.get('registrations', '?')}")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(figures, indent=2) + "\n")
    return 0 if r.node_rc == 0 and r.play_rc == 0 else 1


def _image_messages(bag) -> int:
    """Image messages in the bag (what the player publishes once)."""
    from ..io.bag import COMPRESSED_TYPE, IMAGE_TYPE, bag_topics
    return sum(n for t, n in bag_topics(bag).values() if t in (IMAGE_TYPE, COMPRESSED_TYPE))


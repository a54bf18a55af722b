"""``egoreg register``: register query frames (photos, a video, a rosbag2) against a map."""
from __future__ import annotations

import logging

from ..config import LocalizerConfig
from . import CliError

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("register", help="register query frames against a map -> poses.csv",
                       description="Register each query frame: features -> retrieval of the top-K database "
                                   "images -> matching -> 2D-3D correspondences -> PnP RANSAC with covariance. "
                                   "Writes one poses.csv row per frame as it is produced.")
    p.add_argument("--map", required=True, help="map folder (egoreg map build)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="folder of query images (sorted by name)")
    src.add_argument("--video", help="video file (frames in order; a sequence)")
    src.add_argument("--bag", action="append", metavar="BAG",
                     help="rosbag2 recording (mcap or sqlite3; a sequence); repeat it, or give a folder of "
                          "recordings, to register many at once with --out-dir (as parallel tasks, on Ray "
                          "when it is installed)")
    p.add_argument("--list", dest="names_file", help="with --images: text file of image names to register")
    p.add_argument("--topic", help="with --bag: image topic (default: /camera/image_raw or the only image topic)")
    p.add_argument("--cameras", help="cameras.csv with the query intrinsics, by frame name (a file with a "
                                     "single row applies to every frame); else a bag's CameraInfo, or a "
                                     "guess whose focal length PnP estimates")
    p.add_argument("--sequence", action="store_true",
                   help="with --images: the images are consecutive video frames (pruning + KLT window); "
                        "implied for --video, --bag and by --method sp_temp")
    p.add_argument("--fps", type=float, default=None,
                   help="with --images: the frames' rate in Hz, for their stamps (pruning reads the flow "
                        "per 1/30 s, tracking gates by time; default: the folder's sequence.json, else 30)")
    p.add_argument("--track", action="store_true",
                   help="continuous localization, as the node does it: a pose for every frame (tracking between "
                        "registrations, gated registrations); poses.csv gets a row per frame with its source "
                        "(registered, tracked, gated, lost, pruned); implies a sequence")
    p.add_argument("--track-latency", type=float, default=None, metavar="S",
                   help="with --track: stream seconds between a registration's frame and the frame it takes "
                        "effect at (default: the registration's measured CPU time, as in the node at 1x on an idle machine)")
    p.add_argument("--config", help="parameters YAML (config/localizer.yaml format); flags override it")
    p.add_argument("--out", help="output poses.csv (one source)")
    p.add_argument("--out-dir", metavar="DIR",
                   help="with several --bag (or a folder of recordings): one DIR/<recording>.csv each")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    LocalizerConfig.add_arguments(p)
    from ..parallel import add_arguments
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..io.cameras import read_cameras_csv
    from ..localizer import Localizer
    from ..io.poses import PoseLogWriter
    from ..registration import intrinsics_lookup, register_frames, register_frames_tracked
    from ..io.images import list_images
    from ..io.bag import bag_frames
    from ..io.sources import image_folder_frames, video_frames

    base = LocalizerConfig.from_yaml(args.config) if args.config else None
    try:
        cfg = LocalizerConfig.from_args(args, base=base, map_path=args.map)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.names_file and not args.images:
        raise CliError("--list goes with --images")
    cameras = read_cameras_csv(args.cameras) if args.cameras else None
    if cameras is not None and not cameras and not args.images:
        raise CliError(f"{args.cameras}: lists no camera (header only): no intrinsics for any frame")
    if args.bag:
        from ..registration import find_recordings
        bags = find_recordings(args.bag)
        if args.out_dir:
            if args.out:
                raise CliError("--out and --out-dir exclude each other")
            if args.track_latency is not None and (not args.track or args.track_latency < 0):
                raise CliError("--track-latency goes with --track and must be >= 0")
            return _run_many(args, cfg, bags, cameras)
        if len(bags) > 1:
            raise CliError(f"{len(bags)} recordings: give --out-dir DIR (one poses file each)")
        args.bag = str(bags[0])
    if args.out_dir:
        raise CliError("--out-dir goes with --bag (several recordings)")
    if not args.out:
        raise CliError("give --out FILE (poses.csv)")
    if args.images:
        names = list_images(args.images, args.names_file)
        if cameras is not None and len(cameras) != 1:   # a single row applies to every frame
            missing = [n for n in names if n not in cameras]
            if missing:
                raise CliError(f"{args.cameras}: no intrinsics for {len(missing)} of the {len(names)} query "
                               f"image(s): {', '.join(missing[:5])}")
    localizer = Localizer(cfg)
    if args.images:
        from pathlib import Path

        from ..io.labels import sequence_fps
        if args.fps is not None and not args.fps > 0:
            raise CliError(f"--fps must be positive, got {args.fps}")
        rate = args.fps or sequence_fps(Path(args.images).parent)
        frames = image_folder_frames(args.images, args.names_file, rate_hz=rate)
        sequence = args.sequence or localizer.needs_tracks
    elif args.video:
        frames, sequence = video_frames(args.video), True
    else:
        frames, sequence = bag_frames(args.bag, args.topic), True
    if args.track_latency is not None and (not args.track or args.track_latency < 0):
        raise CliError("--track-latency goes with --track and must be >= 0")
    log.info("registering with method %s (%s features), %s, map %s", cfg.method, cfg.feature_kind,
             "continuously (tracking between registrations)" if args.track
             else "as a sequence" if sequence else "as independent photos", args.map)
    with PoseLogWriter(args.out, overwrite=args.overwrite) as writer:
        try:
            if args.track:
                rows = register_frames_tracked(localizer, frames, intrinsics_lookup(cameras), writer=writer,
                                               latency_s=args.track_latency)
            else:
                rows = register_frames(localizer, frames, intrinsics_lookup(cameras), sequence=sequence,
                                       writer=writer)
        except ValueError as exc:  # SequenceRequiredError and config problems found on the first frame
            raise CliError(str(exc)) from None
    n = sum(r.registered for r in rows)
    if args.track:
        from collections import Counter
        by = Counter(r.source for r in rows)
        print(f"{n}/{len(rows)} frames with a pose ({by['registered']} registered, {by['tracked']} tracked; "
              f"{by['gated']} gated, {by['lost']} lost, {by['pruned']} pruned) -> {args.out}")
    else:
        print(f"registered {n}/{len(rows)} frames -> {args.out}")
    return 0


def _run_many(args, cfg, bags, cameras) -> int:
    from ..parallel import executor_from_args
    from ..registration import register_recordings
    try:
        executor = executor_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    try:
        summary = register_recordings(cfg, bags, args.out_dir, executor, topic=args.topic, cameras=cameras,
                                      overwrite=args.overwrite, track=args.track,
                                      track_latency=args.track_latency)
    finally:
        executor.close()
    for name, (n, total) in summary.items():
        print(f"{name}: registered {n}/{total} frames")
    print(f"{len(summary)} recordings -> {args.out_dir}")
    return 0

"""``egoreg bag write|play|info``: rosbag2 recordings of image sequences (see egoreg_ros.io.bag)."""
from __future__ import annotations

import logging
import os
import sys

from . import CliError

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("bag", help="write, play and inspect rosbag2 recordings",
                       description="rosbag2 recordings (mcap or sqlite3) of image sequences.")
    bsub = p.add_subparsers(dest="bag_command", metavar="ACTION")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

    w = bsub.add_parser("write", help="write images or a video to a rosbag2",
                        description="Write Image (or CompressedImage) and CameraInfo messages, and the "
                                    "ground-truth poses when a cameras.csv gives them, to a rosbag2.")
    src = w.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", metavar="DIR", help="folder of images (sorted by name, or --list)")
    src.add_argument("--video", metavar="FILE", help="video file (read with OpenCV)")
    w.add_argument("--list", metavar="FILE", help="with --images: the image names to write, one per line, in order")
    w.add_argument("--cameras", metavar="CSV", help="cameras.csv: CameraInfo from each frame's intrinsics and "
                   "its pose on /ground_truth (frames are looked up by name; video frames are frame_000000, ...)")
    w.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="CameraInfo for every frame when there is no "
                   "cameras.csv (OpenCV pixel convention)")
    w.add_argument("--no-ground-truth", action="store_true", help="do not write /ground_truth")
    w.add_argument("--out", required=True, metavar="BAG", help="bag folder to create")
    w.add_argument("--format", dest="storage", choices=["mcap", "sqlite3"], default="mcap",
                   help="storage plugin (default: mcap)")
    w.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="frame rate of the stamps (default: 30, or the video's own rate)")
    w.add_argument("--encoding", choices=["mono8", "bgr8", "rgb8"], default="bgr8",
                   help="Image encoding (default: bgr8)")
    w.add_argument("--compressed", choices=["jpeg", "png"], default=None,
                   help="write sensor_msgs/CompressedImage on <image-topic>/compressed instead of raw images")
    w.add_argument("--image-topic", default="/camera/image_raw")
    w.add_argument("--camera-info-topic", default="/camera/camera_info")
    w.add_argument("--ground-truth-topic", default="/ground_truth")
    w.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    w.set_defaults(func=_write)

    pl = bsub.add_parser("play", help="publish a bag over ROS 2 with its timing (stand-in for ros2 bag play)",
                         description="Publish a rosbag2 over rclpy with the recorded timing scaled by --rate.")
    pl.add_argument("bag", metavar="BAG")
    pl.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default: 1)")
    pl.add_argument("--loop", action="store_true", help="play again and again")
    pl.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    pl.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                    help="before playing, wait until every played topic has N subscribers (see --wait-timeout)")
    pl.add_argument("--wait-timeout", type=float, default=10.0, metavar="S",
                    help="longest wait for subscribers, then play anyway (default: 10 s)")
    pl.add_argument("--restamp", action="store_true",
                    help="shift header stamps so that the first message is stamped 'now' (live-looking data)")
    pl.add_argument("--qos", choices=["reliable", "best_effort"], default="reliable",
                    help="publisher reliability: reliable (as ros2 bag play, default) or best_effort (as camera drivers)")
    pl.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    pl.set_defaults(func=_play)

    i = bsub.add_parser("info", help="list a bag's topics", description="List a bag's topics, types and counts.")
    i.add_argument("bag", metavar="BAG")
    i.set_defaults(func=_info)


def _parse_intrinsics(text: str):
    from ..geometry import CameraPose
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise CliError(f"--intrinsics must be FX,FY,CX,CY, got {text!r}") from None
    return CameraPose(name="", width=0, height=0, fx=fx, fy=fy, cx=cx, cy=cy)


def _write(args) -> int:
    from ..io.bag import write_bag
    from ..io.sources import frames_from_folder, frames_from_video, video_rate
    from ..io.cameras import read_cameras_csv
    from ..io.images import list_images

    if args.cameras and args.intrinsics:
        raise CliError("give --cameras or --intrinsics, not both")
    if args.list and not args.images:
        raise CliError("--list goes with --images")
    gray = args.encoding == "mono8"
    if args.images:
        names = list_images(args.images, args.list)
        frames = frames_from_folder(args.images, names, gray=gray)
        rate = args.rate or 30.0
    else:
        frames = frames_from_video(args.video, gray=gray)
        rate = args.rate or video_rate(args.video) or 30.0
    cameras = read_cameras_csv(args.cameras) if args.cameras else None
    intrinsics = _parse_intrinsics(args.intrinsics) if args.intrinsics else None
    summary = write_bag(args.out, frames, cameras=cameras, intrinsics=intrinsics,
                        ground_truth=not args.no_ground_truth, rate_hz=rate, storage=args.storage,
                        encoding=args.encoding, compressed=args.compressed, overwrite=args.overwrite,
                        image_topic=args.image_topic, camera_info_topic=args.camera_info_topic,
                        ground_truth_topic=args.ground_truth_topic)
    counts = ", ".join(f"{t}: {n}" for t, n in sorted(summary.counts.items()))
    print(f"wrote {summary.path} ({args.storage}): {summary.frames} frames over {summary.duration_s:.2f} s at "
          f"{rate:g} Hz; {counts}")
    return 0


def _play(args) -> int:
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    from ..ros.dds import use_shipped_profile
    use_shipped_profile()        # before rclpy loads the middleware: large images through shared memory
    import rclpy

    from ..ros.player import play
    rclpy.init(args=None)
    try:
        stats = play(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                     wait_for_subscribers=args.wait_for_subscribers, wait_timeout_s=args.wait_timeout,
                     restamp=args.restamp, reliability=args.qos)
    except KeyboardInterrupt:
        stats = None
    finally:
        rclpy.try_shutdown()
    if stats is None or stats.interrupted:
        done = f" after {stats.published} messages" if stats else ""
        print(f"egoreg bag play: interrupted{done}", file=sys.stderr)
        return 130
    print(f"played {args.bag}: {stats.published} messages in {stats.duration_s:.2f} s")
    return 0


def _info(args) -> int:
    from ..io.bag import bag_topics
    topics = bag_topics(args.bag)
    width = max((len(t) for t in topics), default=5)
    for t, (msgtype, count) in sorted(topics.items()):
        print(f"{t:<{width}}  {msgtype:<36} {count}")
    return 0

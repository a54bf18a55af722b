"""``egoreg synth``: write the synthetic egocentric landmark data set (see egoreg_ros.synth)."""
from __future__ import annotations

import argparse

from ..synth import PRESETS, generate
from ..synth.dataset import __doc__ as LAYOUT_DOC


def register(sub) -> None:
    p = sub.add_parser(
        "synth", help="write the synthetic landmark data set (photos + egocentric day/night sequences)",
        description="Write a synthetic landmark data set in the layout of the shared registration "
                    "data: a daytime photo collection (and the same views at night) for mapping, "
                    "30 Hz egocentric sequences by day and by night with fast head turns and motion "
                    "blur, exact ground-truth poses and per-frame stability labels. Deterministic "
                    "for a seed.",
        epilog=("output layout:" + LAYOUT_DOC.split("::", 1)[1].split("Labels,", 1)[0].rstrip()
                if LAYOUT_DOC else None),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; must be empty)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="size preset: default (one landmark: 36 photos, 2 x 120 frames at 640x480), small "
                        "(tests: 14 photos, 2 x 45 frames at 320x240) or site (the landmark-size site: the "
                        "palace and --facades buildings around a square, photos up to 1024 px at several times "
                        "of day). Without --preset: site when --photos or --facades is given, else default")
    p.add_argument("--small", dest="preset", action="store_const", const="small", help="same as --preset small")
    p.add_argument("--photos", type=int, help="number of daytime photos (default: from the preset; without "
                                              "--preset, --photos N makes the landmark-size site)")
    p.add_argument("--facades", type=int, help="site: buildings around the square besides the palace (default 6)")
    p.add_argument("--frames", type=int, help="frames per sequence (default: from the preset)")
    p.add_argument("--sequences", type=int, help="number of egocentric sequences (default: from the preset)")
    p.add_argument("--width", type=int, help="sequence frame width (default: from the preset)")
    p.add_argument("--height", type=int, help="sequence frame height (default: from the preset)")
    p.add_argument("--workers", type=int, help="rendering processes (default: up to 2; the output "
                   "does not depend on it)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    preset = args.preset or ("site" if args.photos is not None or args.facades is not None else "default")
    out = generate(args.out, seed=args.seed, preset=preset, overwrite=args.overwrite, workers=args.workers,
                   photos=args.photos, frames=args.frames, sequences=args.sequences,
                   width=args.width, height=args.height, facades=args.facades)
    print(out)
    return 0

"""Night variants of a labelled image sequence: darker, noisier, gamma, glare, exposure
flicker, lower frame rates (issue 9: the pruning features must hold on them).

A variant is a ``+``-joined list of steps, applied in order to every frame (in floating point,
clipped to 8 bits at the end), for instance ``dark+noisy`` or ``gamma+noisy+rate3``:

* ``dark``: brightness x 0.25 (a quarter of the exposure);
* ``darker``: x 0.1;
* ``gamma``: 255 (x / 255)^2.2 (mid-tones pushed down, as an underexposed sensor with a
  linear response looks after a display gamma);
* ``noisy``: signal-dependent sensor noise, Gaussian with sigma^2 = 0.5 x + 4^2 (shot + read);
* ``noisier``: sigma^2 = 1.0 x + 8^2;
* ``glare``: two to three floodlight blooms (Gaussian, 4-9 % of the width, saturating),
  fixed in the image (lens glare), placed by the seed;
* ``flicker``: the exposure gain changing from frame to frame by up to +-15 % (auto exposure);
* ``rate2``, ``rate3``: every second / third frame (15 / 10 Hz from 30 Hz): the labels stay
  (a frame's blur does not depend on the frame rate), the sequence's ``fps`` is divided;
* ``drop2``, ``drop3``: the same frames, but the sequence keeps its ``fps``: a stream whose
  rate the consumer does not know (an image folder read at the default 30 Hz, a driver that
  stamps badly), where a head-speed-per-frame reading of the flow overstates the motion.

Labels are the source's (a frame's motion blur is the same in its night variant: the
variants change photometry and sampling, not the exposure's motion). Deterministic for a seed.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..io.files import InputError, atomic_write_text

PHOTOMETRIC = ("dark", "darker", "gamma", "noisy", "noisier", "glare", "flicker")
RATES = {"rate2": 2, "rate3": 3}
DROPS = {"drop2": 2, "drop3": 3}   # frames dropped, fps kept


@dataclass(frozen=True)
class Variant:
    name: str               # the spec as given, e.g. "dark+noisy+rate2"
    steps: tuple            # photometric steps in order
    step: int               # keep every step-th frame
    fps_step: int = 1       # the sequence's fps is divided by this (rate*: = step; drop*: 1)


def parse_variant(spec: str) -> Variant:
    steps, step, fps_step = [], 1, 1
    for part in (p.strip() for p in spec.split("+")):
        if part in PHOTOMETRIC:
            steps.append(part)
        elif part in RATES:
            step *= RATES[part]
            fps_step *= RATES[part]
        elif part in DROPS:
            step *= DROPS[part]
        else:
            raise InputError(f"unknown variant step {part!r} in {spec!r}: choose from "
                             f"{', '.join(PHOTOMETRIC + tuple(RATES) + tuple(DROPS))}")
    if not steps and step == 1:
        raise InputError(f"variant {spec!r} changes nothing")
    return Variant(spec, tuple(steps), step, fps_step)


def _glare_map(shape, rng) -> np.ndarray:
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(2, 4))):
        cx, cy = rng.uniform(0.1, 0.9) * w, rng.uniform(0.05, 0.6) * h
        sigma = rng.uniform(0.04, 0.09) * w
        out += rng.uniform(180, 320) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma ** 2))
    return out


class VariantRenderer:
    """Applies one variant's photometric steps frame after frame (glare and flicker keep state)."""

    def __init__(self, variant: Variant, seed: int = 0):
        self.variant = variant
        self.rng = np.random.default_rng(seed)
        self._glare = None

    def apply(self, gray: np.ndarray) -> np.ndarray:
        x = np.asarray(gray, np.float32)
        rng = self.rng
        for s in self.variant.steps:
            if s == "dark":
                x = x * 0.25
            elif s == "darker":
                x = x * 0.1
            elif s == "gamma":
                x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** 2.2
            elif s in ("noisy", "noisier"):
                a, b = (0.5, 4.0) if s == "noisy" else (1.0, 8.0)
                x = x + rng.standard_normal(x.shape).astype(np.float32) * np.sqrt(a * np.clip(x, 0, None) + b * b)
            elif s == "glare":
                if self._glare is None or self._glare.shape != x.shape:
                    self._glare = _glare_map(x.shape, rng)
                x = x + self._glare
            elif s == "flicker":
                x = x * float(rng.uniform(0.85, 1.15))
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def write_variant(seq, out_dir, spec: str, seed: int = 0, cameras_csv=None) -> int:
    """Write ``seq`` (a :class:`~egoreg_ros.io.labels.LabelledSequence`) in variant ``spec`` to
    ``out_dir`` (images/, labels.csv, cameras.csv when given, sequence.json); returns the number
    of frames written."""
    from ..io.cameras import read_cameras_csv, write_cameras_csv
    from ..io.images import read_gray
    from ..io.labels import SEQUENCE_INFO, write_labels_csv
    variant = parse_variant(spec)
    out = Path(out_dir)
    images = out / "images"
    images.mkdir(parents=True, exist_ok=True)
    names = seq.names[::variant.step]
    renderer = VariantRenderer(variant, seed)
    for n in names:
        img = renderer.apply(read_gray(seq.image_dir / n)) if variant.steps else read_gray(seq.image_dir / n)
        if not cv2.imwrite(str(images / n), img):
            raise InputError(f"could not write {images / n}")
    if seq.labels is not None:
        write_labels_csv(out / "labels.csv", [seq.labels[n] for n in names])
    if cameras_csv is not None and Path(cameras_csv).is_file():
        cams = read_cameras_csv(cameras_csv)
        write_cameras_csv(out / "cameras.csv", [cams[n] for n in names if n in cams])
    atomic_write_text(out / SEQUENCE_INFO, json.dumps({"fps": seq.fps / variant.fps_step, "variant": spec,
                                                       "seed": seed, "source": str(seq.image_dir)}, indent=1) + "\n")
    return len(names)

"""labels.csv, the per-frame labels of a sequence folder, and the labelled sequences on disk.

A sequence folder (as ``egoreg synth`` writes ``DIR/sequences/<name>/``) holds ``images/``,
optionally ``images_night/`` (the same frames at night, same labels), ``cameras.csv`` and
``labels.csv``: ``name,unstable,angular_speed_deg_s,blur_px[,landmark_fraction]``, with
``unstable`` 0/1 by the generator's rule (``egoreg synth``: blur_px above
``synth.params.MotionParams.unstable_blur_px``), the head's angular speed (deg/s), the
largest image-space motion during the exposure (pixels) and the fraction of the view the
landmark covers. This module is the one reader and writer of that file.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from .files import InputError, atomic_write_text, read_csv_file
from .images import list_images, read_gray

LABEL_COLUMNS = ["name", "unstable", "angular_speed_deg_s", "blur_px"]
LANDMARK_FRACTION = "landmark_fraction"     # optional fifth column


@dataclass(frozen=True)
class FrameLabel:
    name: str
    unstable: int
    angular_speed_deg_s: float
    blur_px: float
    landmark_fraction: float | None = None


def format_label_row(label: FrameLabel) -> str:
    """One labels.csv row (``landmark_fraction`` only when the label has it)."""
    row = f"{label.name},{label.unstable},{label.angular_speed_deg_s:.3f},{label.blur_px:.3f}"
    return row if label.landmark_fraction is None else row + f",{label.landmark_fraction:.3f}"


def write_labels_csv(path, labels) -> None:
    """Write labels.csv atomically; the ``landmark_fraction`` column when every label has one."""
    labels = list(labels)
    with_fraction = bool(labels) and all(lb.landmark_fraction is not None for lb in labels)
    columns = LABEL_COLUMNS + ([LANDMARK_FRACTION] if with_fraction else [])
    rows = [format_label_row(lb if with_fraction else replace(lb, landmark_fraction=None)) for lb in labels]
    atomic_write_text(path, "\n".join([",".join(columns)] + rows) + "\n")


def read_labels_csv(path) -> dict[str, FrameLabel]:
    """labels.csv -> {image name: FrameLabel}; InputError on a missing or malformed file."""
    return read_csv_file(path, "labels", _read_labels)


def _read_labels(path: Path) -> dict[str, FrameLabel]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        missing = [c for c in LABEL_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise InputError(f"{path}: missing columns {missing}; expected {','.join(LABEL_COLUMNS)}")
        out = {}
        for line, row in enumerate(reader, start=2):
            try:
                unstable = int(row["unstable"])
                if unstable not in (0, 1):
                    raise ValueError("unstable must be 0 or 1")
                frac = (row.get(LANDMARK_FRACTION) or "").strip()
                out[row["name"]] = FrameLabel(row["name"], unstable, float(row["angular_speed_deg_s"]),
                                              float(row["blur_px"]), float(frac) if frac else None)
            except (TypeError, ValueError) as exc:
                raise InputError(f"{path}:{line}: bad label row ({exc})") from None
    return out


def registrable_frames(sequence_dir, min_landmark_fraction: float = 0.3) -> list[str]:
    """The frames of a sequence folder labelled stable whose view the landmark covers by at
    least ``min_landmark_fraction`` (labels.csv with ``landmark_fraction``, as ``egoreg synth``
    writes it), in name order: the frames a registration can be scored on."""
    labels = read_labels_csv(Path(sequence_dir) / "labels.csv")
    missing = [n for n, lb in labels.items() if lb.landmark_fraction is None]
    if missing:
        raise InputError(f"{sequence_dir}/labels.csv has no {LANDMARK_FRACTION} column")
    return sorted(n for n, lb in labels.items()
                  if not lb.unstable and lb.landmark_fraction >= min_landmark_fraction)


# ---------------------------------------------------------------- sequences on disk
IMAGE_VARIANTS = {"day": "images", "night": "images_night"}
DEFAULT_SEQUENCE_FPS = 30.0
SEQUENCE_INFO = "sequence.json"   # optional: {"fps": ...} (egoreg pruning make-variants writes it)


def sequence_fps(folder, default: float = DEFAULT_SEQUENCE_FPS) -> float:
    """The frame rate of a sequence folder: its sequence.json's ``fps``, else ``default``."""
    import json
    path = Path(folder) / SEQUENCE_INFO
    if not path.is_file():
        return float(default)
    try:
        fps = float(json.loads(path.read_text()).get("fps", default))
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: not a JSON object with a numeric fps ({exc})") from None
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"{path}: fps must be positive, got {fps}")
    return fps


@dataclass
class LabelledSequence:
    """One image sequence of a sequence folder (``images/`` or ``images_night/``)."""
    name: str                          # "<folder>" or "<folder>/night"
    image_dir: Path
    names: list[str]                   # sorted image names
    labels: dict[str, FrameLabel] | None
    fps: float = DEFAULT_SEQUENCE_FPS  # frame rate: sequence.json's "fps" if the folder has one

    def unstable(self) -> np.ndarray | None:
        if self.labels is None:
            return None
        return np.array([self.labels[n].unstable for n in self.names], dtype=np.int64)


def find_sequences(dirs, variant: str = "both", require_labels: bool = False,
                   fps: float | None = None) -> list[LabelledSequence]:
    """Sequences under each of ``dirs``: a sequence folder itself (it has ``images/``), or a
    folder of sequence folders (also ``DIR/sequences/*``, the layout ``egoreg synth`` writes).

    ``variant``: "day" (images/), "night" (images_night/) or "both" (images_night/ where present
    counts as a second sequence with the same labels). ``fps``: the frame rate of every sequence
    (default: each folder's sequence.json, else 30).
    """
    if variant not in ("day", "night", "both"):
        raise InputError(f"unknown image variant {variant!r}: choose day, night or both")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise InputError(f"--fps must be positive, got {fps}")
    out = []
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            raise InputError(f"sequence folder not found: {d}")
        if (d / "images").is_dir():
            folders = [d]
        else:
            base = d / "sequences" if (d / "sequences").is_dir() else d
            folders = sorted(p for p in base.iterdir() if (p / "images").is_dir())
            if not folders:
                raise InputError(f"{d}: neither a sequence folder (no images/) nor a folder of sequences")
        for folder in folders:
            labels_path = folder / "labels.csv"
            labels = read_labels_csv(labels_path) if labels_path.is_file() else None
            if labels is None and require_labels:
                raise InputError(f"{folder}: no labels.csv (columns {','.join(LABEL_COLUMNS)})")
            wanted = ["day", "night"] if variant == "both" else [variant]
            for v in wanted:
                image_dir = folder / IMAGE_VARIANTS[v]
                if not image_dir.is_dir():
                    if variant == "both" and v == "night":
                        continue
                    raise InputError(f"{folder}: no {IMAGE_VARIANTS[v]}/ folder")
                names = list_images(image_dir)
                if labels is not None:
                    missing = [n for n in names if n not in labels]
                    if missing:
                        raise InputError(f"{labels_path}: no label for {len(missing)} image(s) of "
                                         f"{image_dir}: {', '.join(missing[:5])}")
                name = folder.name if v == "day" else f"{folder.name}/night"
                out.append(LabelledSequence(name, image_dir, names, labels,
                                            float(fps) if fps else sequence_fps(folder)))
    return out


def iter_frames(seq: LabelledSequence, size=None):
    """(name, grey frame) in order; ``size`` = (width, height) resizes every frame."""
    for n in seq.names:
        img = read_gray(seq.image_dir / n)
        if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
            img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
        yield n, img

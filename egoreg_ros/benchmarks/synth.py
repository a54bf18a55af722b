"""``egoreg bench synth --data DIR``: how hard is a synthetic data set (egoreg synth)?

OpenCV SIFT (default parameters unless --contrast) + Lowe's ratio test (0.8), every match scored with the
ground-truth epipolar geometry (symmetric point-line distance to the fundamental matrix of
the two GT poses below ``--px``):

- day photo vs the next day photo (sorted names: neighbouring viewpoints);
- night photo vs the neighbouring day photo (the registration protocol: map = even photos
  by day, queries = odd photos by night);
- sequence frames (stable ones, by day and by night) vs the day photo that gives the most
  GT-consistent matches (an oracle stand-in for retrieval);

and the label statistics of each sequence; with ``--blur-curve`` also the SIFT matches of
every day frame against its best photo, binned by the frame's blur_px label (what the
unstable threshold rests on). Figures go to docs/BENCHMARKS.md.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from ..geometry import CameraPose
from ..io.cameras import read_cameras_csv
from ..io.files import InputError
from ..io.images import read_gray
from ..io.labels import read_labels_csv


def fundamental_from_poses(c1: CameraPose, c2: CameraPose) -> np.ndarray:
    """F with x2^T F x1 = 0 for pixels of c1 and c2 (OpenCV pixel convention)."""
    R = c2.R @ c1.R.T
    t = np.asarray(c2.tvec) - R @ np.asarray(c1.tvec)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(c2.K).T @ tx @ R @ np.linalg.inv(c1.K)


def epipolar_error(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """max of the two point-to-epipolar-line distances, per match."""
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    l2, l1 = h1 @ F.T, h2 @ F
    d2 = np.abs(np.sum(l2 * h2, 1)) / np.hypot(l2[:, 0], l2[:, 1])
    d1 = np.abs(np.sum(l1 * h1, 1)) / np.hypot(l1[:, 0], l1[:, 1])
    return np.maximum(d1, d2)


class _Sift:
    def __init__(self, ratio: float, contrast_threshold: float):
        self.sift = cv2.SIFT_create(contrastThreshold=contrast_threshold)
        self.ratio = ratio
        self.cache = {}

    def features(self, path: Path):
        if path not in self.cache:
            k, d = self.sift.detectAndCompute(read_gray(path), None)
            self.cache[path] = (np.array([p.pt for p in k], np.float64).reshape(-1, 2), d)
        return self.cache[path]

    def match(self, p1: Path, p2: Path):
        (k1, d1), (k2, d2) = self.features(p1), self.features(p2)
        if d1 is None or d2 is None or len(k1) < 2 or len(k2) < 2:
            return np.zeros((0, 2)), np.zeros((0, 2))
        knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
        good = [m for m, n in (p for p in knn if len(p) == 2) if m.distance < self.ratio * n.distance]
        return k1[[m.queryIdx for m in good]].reshape(-1, 2), k2[[m.trainIdx for m in good]].reshape(-1, 2)


def _score(sift, p1, c1, p2, c2, px):
    x1, x2 = sift.match(p1, p2)
    if len(x1) == 0:
        return 0, 0
    return len(x1), int((epipolar_error(fundamental_from_poses(c1, c2), x1, x2) < px).sum())


def _summary(label: str, pairs: list) -> dict:
    m = np.array([p[0] for p in pairs], float)
    i = np.array([p[1] for p in pairs], float)
    ratio = i / np.maximum(m, 1)
    return {"what": label, "pairs": len(pairs), "matches_median": float(np.median(m)),
            "consistent_median": float(np.median(i)), "consistent_min": float(i.min()),
            "consistent_max": float(i.max()), "ratio_median": float(np.median(ratio)),
            "pairs_with_20_consistent": int((i >= 20).sum())}


BLUR_BINS = (0.0, 2.0, 4.0, 8.0, 16.0, 32.0, np.inf)


def blur_curve(sift, seq: Path, photos: dict, data: Path, px: float) -> dict:
    """GT-consistent matches of every day frame with the best of the 3 photos looking most
    the same way, binned by the frame's blur_px label: what motion blur does to SIFT."""
    gt = read_cameras_csv(seq / "cameras.csv")
    labels = read_labels_csv(seq / "labels.csv")
    names = sorted(photos)
    axes = np.array([photos[n].R[2] for n in names])
    centres = np.array([photos[n].center for n in names])
    per_bin = {i: [] for i in range(len(BLUR_BINS) - 1)}
    for r in labels.values():
        cam = gt[r.name]
        score = axes @ cam.R[2] - 0.02 * np.linalg.norm(centres - cam.center, axis=1)
        best = max(_score(sift, seq / "images" / r.name, cam, data / "images" / names[k], photos[names[k]], px)[1]
                   for k in np.argsort(-score)[:3])
        b = int(np.searchsorted(BLUR_BINS, r.blur_px, side="right") - 1)
        per_bin[b].append(best)
    out = {"what": f"{seq.name} images: GT-consistent matches with the best photo vs blur_px"}
    for i, v in per_bin.items():
        if v:
            out[f"blur[{BLUR_BINS[i]:g},{BLUR_BINS[i + 1]:g})"] = f"{np.median(v):.0f} (n={len(v)})"
    return out


def run_benchmark(data: Path, px: float = 3.0, ratio: float = 0.8, frames_per_sequence: int = 10,
                  contrast_threshold: float = 0.04, blur: bool = False) -> dict:
    data = Path(data)
    if not (data / "cameras.csv").is_file() or not (data / "images").is_dir():
        raise InputError(f"not a synthetic data set (no cameras.csv / images/): {data}")
    photos = read_cameras_csv(data / "cameras.csv")
    names = sorted(photos)
    sift = _Sift(ratio, contrast_threshold)
    out = {"data": str(data), "epipolar_px": px, "ratio": ratio, "contrast_threshold": contrast_threshold,
           "results": []}
    img = lambda sub, n: data / sub / n                                  # noqa: E731
    out["results"].append(_summary("day photo vs next day photo", [
        _score(sift, img("images", a), photos[a], img("images", b), photos[b], px)
        for a, b in zip(names[:-1], names[1:])]))
    if (data / "images_night").is_dir():
        out["results"].append(_summary("night photo (odd) vs day photo (even neighbour)", [
            _score(sift, img("images_night", a), photos[a], img("images", b), photos[b], px)
            for a, b in zip(names[1::2], names[0::2])]))
    for seq in sorted((data / "sequences").iterdir()) if (data / "sequences").is_dir() else []:
        gt = read_cameras_csv(seq / "cameras.csv")
        labels = list(read_labels_csv(seq / "labels.csv").values())
        stable = [r.name for r in labels if not r.unstable]
        probe = stable[::max(1, len(stable) // frames_per_sequence)][:frames_per_sequence]
        for cond in ("images", "images_night"):
            best = []
            for n in probe:
                scores = [_score(sift, seq / cond / n, gt[n], img("images", p), photos[p], px) for p in names]
                best.append(max(scores, key=lambda s: s[1]))
            kp = np.median([len(sift.features(seq / cond / n)[0]) for n in probe])
            res = _summary(f"{seq.name} {cond} frame vs best day photo", best)
            res["keypoints_median"] = float(kp)
            out["results"].append(res)
        blur_px = np.array([r.blur_px for r in labels])
        speed = np.array([r.angular_speed_deg_s for r in labels])
        unstable = np.array([r.unstable for r in labels], bool)
        if blur:
            out["results"].append(blur_curve(sift, seq, photos, data, px))
        out["results"].append({"what": f"{seq.name} labels", "frames": len(labels),
                               "unstable": int(unstable.sum()),
                               "stable_blur_px_max": float(blur_px[~unstable].max()) if (~unstable).any() else None,
                               "unstable_blur_px_min": float(blur_px[unstable].min()) if unstable.any() else None,
                               "angular_speed_max": float(speed.max())})
    return out


def register(sub) -> None:
    p = sub.add_parser("synth", help="SIFT match figures and label statistics of a synthetic data set",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None)
    p.add_argument("--data", required=True, help="folder written by `egoreg synth`")
    p.add_argument("--px", type=float, default=3.0, help="epipolar distance for a consistent match (px)")
    p.add_argument("--ratio", type=float, default=0.8, help="Lowe ratio (default: 0.8)")
    p.add_argument("--frames", type=int, default=10, help="stable frames probed per sequence")
    p.add_argument("--contrast", type=float, default=0.04,
                   help="SIFT contrastThreshold (OpenCV default 0.04; the project's extractor uses 0.02)")
    p.add_argument("--blur-curve", action="store_true",
                   help="also match every day frame (slow): SIFT matches vs the blur_px label")
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.set_defaults(func=_run)


def _run(args) -> int:
    t0 = time.perf_counter()
    res = run_benchmark(Path(args.data), args.px, args.ratio, args.frames, args.contrast, args.blur_curve)
    for r in res["results"]:
        print("  ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0

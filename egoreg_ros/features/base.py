"""The feature layer: one small interface that SIFT and learned features (XFeat) share.

Every extractor returns :class:`Features` in the pixels of the *original* image (OpenCV
convention: centre of the first pixel at (0, 0)), whatever resolution it works at inside.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Features:
    """Keypoints and descriptors of one image.

    keypoints:    (N, 2) float32, x, y in original-image pixels (OpenCV convention)
    scales:       (N,) float32, keypoint scale in pixels (SIFT: the Gaussian sigma of the
                  detection, i.e. cv2.KeyPoint.size / 2; learned detectors: a nominal size)
    orientations: (N,) float32, radians (0 where the detector has none)
    descriptors:  (N, D) float32, L2-normalised rows
    scores:       (N,) float32, detector response
    image_size:   (width, height) of the original image
    kind:         name of the feature family ("sift", "xfeat")
    """
    keypoints: np.ndarray
    scales: np.ndarray
    orientations: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    image_size: tuple[int, int]
    kind: str
    extras: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    def subset(self, idx) -> "Features":
        """The keypoints at ``idx`` (with their extras), e.g. the map build's canonical order."""
        idx = np.asarray(idx)
        return Features(self.keypoints[idx], self.scales[idx], self.orientations[idx],
                        self.descriptors[idx], self.scores[idx], self.image_size, self.kind,
                        {k: v[idx] for k, v in self.extras.items()})

    @staticmethod
    def empty(kind: str, dim: int, image_size=(0, 0)) -> "Features":
        z = np.zeros((0,), np.float32)
        return Features(np.zeros((0, 2), np.float32), z, z.copy(), np.zeros((0, dim), np.float32),
                        z.copy(), tuple(image_size), kind)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        out = {prefix + "keypoints": self.keypoints, prefix + "scales": self.scales,
               prefix + "orientations": self.orientations, prefix + "descriptors": self.descriptors,
               prefix + "scores": self.scores,
               prefix + "image_size": np.asarray(self.image_size, np.int64)}
        for k, v in self.extras.items():
            out[prefix + "extra_" + k] = v
        return out


class FeatureExtractor:
    """Interface: ``extract(gray uint8 HxW) -> Features``. Subclasses set ``name`` and ``dim``."""
    name: str = ""
    dim: int = 0
    default_conf: dict = {}

    def __init__(self, **conf):
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ValueError(f"unknown options for {self.name} features: {sorted(unknown)}")
        self.conf = {**self.default_conf, **conf}

    def extract(self, gray: np.ndarray) -> Features:
        raise NotImplementedError


def l2_normalize(d: np.ndarray) -> np.ndarray:
    d = np.asarray(d, dtype=np.float32)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(n, 1e-12)

"""DoG-SIFT keypoints with RootSIFT descriptors (OpenCV), used by the map and the queries.

The same extractor runs on map images (its keypoints and descriptors go into the COLMAP
database for SfM) and on queries, so descriptors are always comparable. RootSIFT (L1
normalise, square root) is what COLMAP uses by default; rows end up with unit L2 norm.
"""
from __future__ import annotations

import cv2
import numpy as np

from .base import Features, FeatureExtractor


class SiftExtractor(FeatureExtractor):
    name = "sift"
    dim = 128
    default_conf = {
        "max_keypoints": 4000,      # strongest N keypoints (by DoG response)
        "max_image_size": 1600,     # longer side above this is downscaled first
        "contrast_threshold": 0.02,  # lower than OpenCV's 0.04: night images are low-contrast
        "edge_threshold": 10.0,
        "sigma": 1.6,
    }

    def __init__(self, **conf):
        super().__init__(**conf)
        c = self.conf
        # nfeatures=0: keep all, then select the strongest ourselves (deterministic).
        self._sift = cv2.SIFT_create(nfeatures=0, contrastThreshold=c["contrast_threshold"],
                                     edgeThreshold=c["edge_threshold"], sigma=c["sigma"])

    def extract(self, gray: np.ndarray) -> Features:
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError("SiftExtractor.extract expects an 8-bit single-channel image")
        h, w = gray.shape
        scale = 1.0
        m = self.conf["max_image_size"]
        img = gray
        if m and max(h, w) > m:
            scale = m / max(h, w)
            img = cv2.resize(gray, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)
        kps, desc = self._sift.detectAndCompute(img, None)
        if desc is None or len(kps) == 0:
            return Features.empty(self.name, self.dim, (w, h))
        resp = np.array([k.response for k in kps], np.float32)
        n = self.conf["max_keypoints"]
        order = np.argsort(-resp, kind="stable")
        if n and len(order) > n:
            order = order[:n]
        kps = [kps[i] for i in order]
        desc = desc[order]
        xy = np.array([k.pt for k in kps], np.float32)
        # back to original pixels (pixel-centre aware)
        xy = (xy + 0.5) / scale - 0.5
        scales = np.array([k.size for k in kps], np.float32) / 2.0 / scale
        ori = np.deg2rad(np.array([k.angle for k in kps], np.float32))
        return Features(xy.astype(np.float32), scales, ori.astype(np.float32), root_sift(desc),
                        resp[order], (w, h), self.name)


def root_sift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT: L1-normalise, element-wise sqrt; rows then have unit L2 norm."""
    d = np.asarray(desc, dtype=np.float32)
    d = d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12)
    return np.sqrt(d)


def to_colmap_uint8(desc: np.ndarray) -> np.ndarray:
    """Unit-norm float descriptors -> COLMAP's uint8 storage (x 512, clipped), as COLMAP does."""
    return np.clip(np.round(np.asarray(desc, np.float32) * 512.0), 0, 255).astype(np.uint8)

"""The K+1-frame sliding window with pyramidal Lucas-Kanade tracks (the temporal term's input).

The window keeps the last K+1 accepted frames; the current frame's keypoints are tracked
back through it (forward-backward checked). Keypoints not tracked through the whole window
are marked invalid: the temporal matcher discards them, as the paper does.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Tracks:
    """KLT tracks of the current frame's keypoints through the window.

    positions: (K+1, N, 2) float32; positions[0] are the keypoints in the current frame T,
               positions[p] their tracked location in frame T-p (OpenCV pixel convention)
    valid:     (N,) bool; True where the keypoint was tracked through all K previous frames
    """
    positions: np.ndarray
    valid: np.ndarray

    @property
    def length(self) -> int:
        """K: number of previous frames."""
        return int(self.positions.shape[0]) - 1

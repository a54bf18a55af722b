"""The matcher interface: a query frame against one database image -> index pairs.

Every matcher (the SIFT baseline, the paper's embedding variants, XFeat) implements
:class:`Matcher`; the pipeline picks one by name (``matchers.get_matcher``). Adding a
matcher is one new module and one line in ``matchers/__init__.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Optional

import numpy as np

from ..features.base import Features

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry import CameraPose
    from ..frontend.window import Tracks


@dataclass
class QueryFrame:
    """A query frame as matchers see it.

    image:    the frame, 8-bit grey, original resolution
    features: its keypoints/descriptors (kind as the matcher needs)
    tracks:   KLT tracks of ``features`` back through the K+1 window (``window.Tracks``),
              or None when no sequence exists (single image)
    cache:    per-frame results a matcher computes once and reuses against every retrieved
              image (e.g. the frame's context descriptors, its spatial/temporal graph)
    """
    image: np.ndarray
    features: Features
    tracks: Optional["Tracks"] = None
    name: str = ""
    cache: dict = field(default_factory=dict)


@dataclass
class DbImage:
    """A database image of the map (or the second image of a pair in ``egoreg match``).

    extras holds per-keypoint arrays precomputed at map-build time by
    ``Matcher.db_extras`` (e.g. ``"context"``: the context descriptors); a matcher that
    finds its extra missing computes it from ``image`` when that is available.
    """
    name: str
    features: Features
    point3D_ids: np.ndarray            # (N,) int64, -1 where the keypoint has no 3D point
    camera: Optional["CameraPose"] = None
    extras: dict = field(default_factory=dict)
    image: Optional[np.ndarray] = None


class SequenceRequiredError(ValueError):
    """A temporal matcher was given a single frame without a window of previous frames."""


class Matcher:
    """Interface. Subclasses set ``name``, ``feature_kind`` and ``default_conf``."""
    name: str = ""
    feature_kind: str = "sift"
    needs_tracks: bool = False
    default_conf: dict = {}

    def __init__(self, **conf):
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ValueError(f"unknown options for matcher {self.name}: {sorted(unknown)}")
        self.conf = {**self.default_conf, **conf}

    @property
    def track_cap(self) -> int:
        """For a matcher that uses tracks: it keeps at most this many of the strongest keypoints
        that track through the window, so the caller may track only those
        (``frontend.window.track_strongest``); 0: it may use any keypoint, track them all."""
        return 0

    def db_extras(self, image: np.ndarray, features: Features) -> dict[str, np.ndarray]:
        """Per-keypoint arrays to precompute for a database image at map-build time."""
        return {}

    def match(self, query: QueryFrame, db: DbImage) -> np.ndarray:
        """Return (M, 2) int64 pairs (query keypoint index, db keypoint index)."""
        raise NotImplementedError

    def check_query(self, query: QueryFrame) -> None:
        if self.needs_tracks and query.tracks is None:
            raise SequenceRequiredError(
                f"method {self.name!r} needs a sequence (previous frames for the KLT window); "
                "give --sequence DIR, a video, a bag or an image folder of consecutive frames")


def empty_matches() -> np.ndarray:
    return np.zeros((0, 2), np.int64)

"""Feature extractors by name. Learned ones are imported lazily (torch is optional)."""
from __future__ import annotations

from .base import Features, FeatureExtractor  # noqa: F401

FEATURE_KINDS = ("sift", "xfeat")


def get_extractor(kind: str, **conf) -> FeatureExtractor:
    if kind == "sift":
        from .sift import SiftExtractor
        return SiftExtractor(**conf)
    if kind == "xfeat":
        from .xfeat import XFeatExtractor
        return XFeatExtractor(**conf)
    raise ValueError(f"unknown feature kind {kind!r}; choose from {', '.join(FEATURE_KINDS)}")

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


def extractor_for_config(cfg) -> FeatureExtractor:
    """The extractor of the configured method's feature family, with the config's limits."""
    if cfg.feature_kind == "sift":
        return get_extractor("sift", max_keypoints=cfg.sift_max_keypoints)
    return get_extractor(cfg.feature_kind, max_keypoints=cfg.xfeat_max_keypoints,
                         max_image_size=cfg.xfeat_max_size, num_threads=cfg.num_threads)

"""Matchers by ``--method`` name."""
from __future__ import annotations

from .base import DbImage, Matcher, QueryFrame, SequenceRequiredError  # noqa: F401

# method name -> (module, class). Imported lazily: learned matchers need torch.
_REGISTRY = {
    "sift": ("nearest_neighbor", "RatioTestMatcher"),
    "torki": ("embedding", "TorkiMatcher"),
    "eq4": ("embedding", "Eq4Matcher"),
    "sp": ("embedding", "SpatialMatcher"),
    "sp_temp": ("embedding", "SpatioTemporalMatcher"),
    "xfeat": ("learned", "XFeatMNNMatcher"),
    "xfeat_lg": ("learned", "LighterGlueMatcher"),
}


def available_methods() -> list[str]:
    return list(_REGISTRY)


def matcher_class(method: str) -> type:
    if method not in _REGISTRY:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(_REGISTRY)}")
    import importlib
    mod, cls = _REGISTRY[method]
    return getattr(importlib.import_module(f"{__name__}.{mod}"), cls)


def get_matcher(method: str, **conf) -> Matcher:
    return matcher_class(method)(**conf)


def matcher_for_config(cfg, **overrides) -> Matcher:
    """The configured matcher (``cfg.method``). Its options named like a LocalizerConfig field
    take that field's value (embedding_dim, context_roi_scale, kernel_rule, kernel_scale,
    context_kernel_scale, spatial_weight, spatial_scale, window_length, min_tracked,
    keep_untracked, num_threads); ``ratio`` is ``embedding_ratio`` for the embedding variants
    (``ratio`` for sift), ``features`` the config's feature family, ``graph_keypoints`` sets
    both graph caps (max_query_keypoints, max_db_keypoints), ``graph_k``, ``graph_dense_max_nodes``,
    ``graph_edge_min`` and ``spatial_k`` set k_cross, dense_max_nodes, edge_min and k_spatial,
    ``lg_min_conf`` LighterGlue's min_conf. ``overrides`` apply to the options the matcher has
    and are ignored otherwise."""
    cls = matcher_class(cfg.method)
    embedding = _REGISTRY[cfg.method][0] == "embedding"
    values = {**cfg.to_dict(), "features": cfg.feature_kind,
              "ratio": cfg.embedding_ratio if embedding else cfg.ratio,
              "max_query_keypoints": cfg.graph_keypoints, "max_db_keypoints": cfg.graph_keypoints,
              "k_cross": cfg.graph_k, "dense_max_nodes": cfg.graph_dense_max_nodes, "edge_min": cfg.graph_edge_min,
              "k_spatial": cfg.spatial_k, "min_conf": cfg.lg_min_conf}
    conf = {k: values[k] for k in cls.default_conf if k in values}
    conf.update({k: v for k, v in overrides.items() if k in cls.default_conf})
    return cls(**conf)

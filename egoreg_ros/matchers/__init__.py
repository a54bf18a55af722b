"""Matchers by ``--method`` name: the one registry of methods.

:data:`METHODS` is the list every consumer reads (config.py's choices and ``feature_kind``,
the CLI, the node, the benchmarks, the embedding matcher); :func:`feature_kind` is the one
method -> feature-family rule. Adding a method is one module and one :class:`MethodSpec` line.
"""
from __future__ import annotations

from typing import NamedTuple

from ..features import FEATURE_KINDS
from .base import DbImage, Matcher, QueryFrame, SequenceRequiredError  # noqa: F401


class MethodSpec(NamedTuple):
    module: str          # module of matchers/ holding the class (imported lazily: learned ones need torch)
    cls: str
    family: str          # the feature family it matches ("" for the embedding variants: configurable)
    embedding: bool      # one of the paper's embedding variants (torki, eq4, sp, sp_temp)


_REGISTRY: dict[str, MethodSpec] = {
    "sift": MethodSpec("nearest_neighbor", "RatioTestMatcher", "sift", False),
    "torki": MethodSpec("embedding", "TorkiMatcher", "", True),
    "eq4": MethodSpec("embedding", "Eq4Matcher", "", True),
    "sp": MethodSpec("embedding", "SpatialMatcher", "", True),
    "sp_temp": MethodSpec("embedding", "SpatioTemporalMatcher", "", True),
    "xfeat": MethodSpec("learned", "XFeatMNNMatcher", "xfeat", False),
    "xfeat_lg": MethodSpec("learned", "LighterGlueMatcher", "xfeat", False),
}
METHODS: tuple[str, ...] = tuple(_REGISTRY)
EMBEDDING_METHODS: tuple[str, ...] = tuple(m for m, s in _REGISTRY.items() if s.embedding)


def available_methods() -> list[str]:
    return list(METHODS)


def method_spec(method: str) -> MethodSpec:
    if method not in _REGISTRY:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    return _REGISTRY[method]


def is_embedding(method: str) -> bool:
    return method_spec(method).embedding


def feature_kind(method: str, features: str = "") -> str:
    """The feature family ``method`` matches: its own (sift, xfeat, xfeat_lg), or for the
    embedding variants ``features`` (sift when empty). ``features`` naming another family for a
    method with its own is an error only where it cannot apply (ValueError)."""
    spec = method_spec(method)
    if features and features not in FEATURE_KINDS:
        raise ValueError(f"unknown features {features!r}; choose from {', '.join(FEATURE_KINDS)}")
    return spec.family or features or "sift"


def matcher_class(method: str) -> type:
    import importlib
    spec = method_spec(method)
    return getattr(importlib.import_module(f"{__name__}.{spec.module}"), spec.cls)


def get_matcher(method: str, **conf) -> Matcher:
    return matcher_class(method)(**conf)


def matcher_for_config(cfg, **overrides) -> Matcher:
    """The configured matcher (``cfg.method``). Its options named like a LocalizerConfig field
    take that field's value (embedding_dim, embedding_seed, context_roi_scale, kernel_rule, kernel_scale,
    context_kernel_scale, spatial_weight, spatial_scale, window_length, min_tracked,
    keep_untracked, num_threads); ``ratio`` is ``embedding_ratio`` for the embedding variants
    (``ratio`` for sift), ``features`` the config's feature family, ``graph_keypoints`` sets
    both graph caps (max_query_keypoints, max_db_keypoints), ``graph_k``, ``graph_dense_max_nodes``,
    ``graph_edge_min``, ``spatial_k`` and ``embedding_eig_tol`` set k_cross, dense_max_nodes, edge_min,
    k_spatial and eig_tol,
    ``lg_min_conf`` LighterGlue's min_conf. ``overrides`` apply to the options the matcher has
    and are ignored otherwise."""
    cls = matcher_class(cfg.method)
    values = {**cfg.to_dict(), "features": cfg.feature_kind,
              "ratio": cfg.embedding_ratio if is_embedding(cfg.method) else cfg.ratio,
              "max_query_keypoints": cfg.graph_keypoints, "max_db_keypoints": cfg.graph_keypoints,
              "k_cross": cfg.graph_k, "dense_max_nodes": cfg.graph_dense_max_nodes, "edge_min": cfg.graph_edge_min,
              "k_spatial": cfg.spatial_k, "min_conf": cfg.lg_min_conf, "eig_tol": cfg.embedding_eig_tol}
    conf = {k: values[k] for k in cls.default_conf if k in values}
    conf.update({k: v for k, v in overrides.items() if k in cls.default_conf})
    return cls(**conf)

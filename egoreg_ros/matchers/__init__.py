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

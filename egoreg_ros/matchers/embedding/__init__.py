"""The paper's matcher: the joint Laplacian embedding of a frame's and a database image's
keypoints (:mod:`.laplacian`: the graph of descriptor, context, spatial and temporal
affinities and its eigenproblem), Hungarian assignment with a ratio test
(:mod:`.assignment`), and the four variants as matchers (:mod:`.matcher`)."""
from .matcher import (EmbeddingMatcher, Eq4Matcher, SpatialMatcher, SpatioTemporalMatcher,  # noqa: F401
                      TorkiMatcher, effective_window)

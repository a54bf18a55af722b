# `egoreg bench study` grid of docs/BENCHMARKS.md ("Study of the open choices"), round 1.
# matchers: each setting is run once per scene and condition (features, retrieval, matching);
# decisions: crossed with every setting, re-decided on the cached matches.
matchers:
  - {method: sift}
  - {method: eq4}
  - {method: eq4, kernel_scale: 0.25}
  - {method: sp}
  - {method: sp, kernel_scale: 0.25}
  - {method: sp_temp}                      # video scenes only
  - {method: sp_temp, kernel_scale: 0.25}
decisions:
  ratio: [0.7, 0.8, 0.9]                   # embedding_ratio for the embedding variants
  verify_min_inliers: [0, 6, 12, 24]
  verify_inliers_only: [false, true]

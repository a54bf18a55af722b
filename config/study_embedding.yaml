# `egoreg bench study` grid for the embedding variants (docs/BENCHMARKS.md, "Study of the open
# choices"): the settings of config/study.yaml with a smaller decision grid (the CPU of a shared
# 2-core machine allowed no more); its loosest ratio is the same, so the matching stage's cache
# of a config/study.yaml run is reused.
matchers:
  - {method: sift}
  - {method: eq4}
  - {method: eq4, kernel_scale: 0.25}
  - {method: sp}
  - {method: sp, kernel_scale: 0.25}
  - {method: sp_temp}                      # video scenes only
  - {method: sp_temp, kernel_scale: 0.25}
decisions:
  ratio: [0.8, 0.9]                        # embedding_ratio for the embedding variants
  verify_min_inliers: [0, 6, 12]
  verify_inliers_only: [true]

# `egoreg bench study` grid of docs/BENCHMARKS.md (issue 13, Round 2): the changes that round 2
# adopts one factor at a time (config/study_round2.yaml), together, on the methods that use
# more than one of them: sp (context_kernel_scale 0.25 + spatial_weight 0.5, photo scenes) and
# sp_temp (the two + window_length 2, video). eq4 uses only context_kernel_scale (measured in
# config/study_round2.yaml). Decisions at the defaults, as there.
matchers:
  - {method: sp, context_kernel_scale: 0.25, spatial_weight: 0.5}
  - {method: sp_temp, context_kernel_scale: 0.25, spatial_weight: 0.5, window_length: 2}
decisions:
  ratio: [0.9]                                      # embedding_ratio for the embedding variants
  verify_min_inliers: [6]
  verify_inliers_only: [true]

# `egoreg bench study` grid of docs/BENCHMARKS.md ("Per-image verification and the study of
# the open choices (issue 13)", Round 2): the matcher choices round 1 left open, one factor at
# a time around the current defaults (kernel_rule nn, kernel_scale 1, context_kernel_scale 1,
# graph_k 8, graph_edge_min 1e-8, graph_keypoints 1024, embedding_dim 60, spatial_weight 1,
# spatial_scale 1, window_length 5, keep_untracked false). Each line changes one field.
# matchers: each setting is run once per scene and condition (features, retrieval, matching);
# the settings are listed in the order of the issue's evidence (what it found to matter
# first), and a run over a scene goes through them in this order, so a run cut short for
# time has the first ones; after the fountain-P11 run (the cheap scene, run first), the
# slower dense graph (graph_k 0) went after the keypoint cap, and last for sp (0/5 there).
# decisions: fixed at the current defaults (round 1 chose them): embedding_ratio 0.9,
# verify_min_inliers 6, verify_inliers_only true.
# eq4 and sp on the photo scenes (fountain-P11, castle-P30 night); sp_temp on the video only
# (kitti-snippet-1 night): the window length K and keep_untracked only act there.
matchers:
  - {method: eq4}                                   # the defaults
  - {method: eq4, kernel_scale: 0.25}               # descriptor kernel P 4x narrower (issue: 92 inliers against 51)
  - {method: eq4, context_kernel_scale: 0.25}       # context kernel R 4x narrower
  - {method: eq4, kernel_rule: local}               # self-tuning bandwidth (7th neighbour), both kernels
  - {method: eq4, graph_keypoints: 2048}            # keypoint cap 1024 -> 2048 per side
  - {method: eq4, graph_k: 0}                       # dense cross graph (the paper's sum over all pairs; 2x the time)
  - {method: eq4, kernel_rule: median}              # classic median heuristic, both kernels
  - {method: eq4, graph_edge_min: 0.001}            # stronger weight cut
  - {method: eq4, embedding_dim: 120}
  - {method: eq4, embedding_dim: 30}
  - {method: sp}
  - {method: sp, kernel_scale: 0.25}
  - {method: sp, context_kernel_scale: 0.25}
  - {method: sp, kernel_rule: local}
  - {method: sp, spatial_weight: 0.5}               # the within-frame term S at half weight
  - {method: sp, spatial_scale: 0.25}               # S's bandwidth 4x narrower
  - {method: sp, graph_keypoints: 2048}
  - {method: sp, kernel_rule: median}
  - {method: sp, graph_edge_min: 0.001}
  - {method: sp, embedding_dim: 120}
  - {method: sp, embedding_dim: 30}
  - {method: sp, graph_k: 0}                        # last: 0/5 on fountain, 2x the time
  - {method: sp_temp}                               # video scenes only
  - {method: sp_temp, window_length: 2}
  - {method: sp_temp, window_length: 10}
  - {method: sp_temp, keep_untracked: true}
  - {method: sp_temp, window_length: 20}            # the paper's longest window
  - {method: sp_temp, context_kernel_scale: 0.25}   # the shared kernel field that led on eq4 + sp
  - {method: sp_temp, spatial_weight: 0.5}          # the shared S field that led on sp
  - {method: sp_temp, context_kernel_scale: 0.25, window_length: 2}   # not one factor: the two leaders together
decisions:
  ratio: [0.9]                                      # embedding_ratio for the embedding variants
  verify_min_inliers: [6]
  verify_inliers_only: [true]

# `egoreg bench study` grid of docs/BENCHMARKS.md ("A converged embedding"): the eigensolver's
# tolerance, one factor at a time around the defaults. At embedding_eig_tol 0.1 (the default)
# ARPACK's 60-dimensional subspace has a mean principal cosine of ~0.5 to the exact one; at
# 1e-3 it is the exact subspace (cosine > 0.98) at ~3x the eigenproblem's time; 0.02 is between.
# Read against the seed replicates of config/study_seeds.yaml (the noise band of the default).
# eq4 and sp on the photo scenes (fountain-P11, castle-P30 night); sp_temp on the video
# (kitti-snippet-1 night). Decisions at the defaults.
matchers:
  - {method: eq4}
  - {method: eq4, embedding_eig_tol: 0.02}
  - {method: eq4, embedding_eig_tol: 0.001}
  - {method: sp}
  - {method: sp, embedding_eig_tol: 0.02}
  - {method: sp, embedding_eig_tol: 0.001}
  - {method: sp_temp}
  - {method: sp_temp, embedding_eig_tol: 0.02}
  - {method: sp_temp, embedding_eig_tol: 0.001}
decisions:
  ratio: [0.9]
  verify_min_inliers: [6]
  verify_inliers_only: [true]

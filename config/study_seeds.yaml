# `egoreg bench study` grid of docs/BENCHMARKS.md ("Seed replicates: how much of the study is
# eigensolver noise"): the defaults of each embedding variant run five times, changing only
# the seed of the eigensolver's start vector (embedding_seed 0 is the defaults' own run).
# At the loose ARPACK tolerance (EIG_TOL 0.1) the Ritz subspace is far from converged, so the
# matches, and the registrations counted by the study, change with the seed: the spread of
# these five rows is the noise band against which the study's one-factor differences are read.
# eq4 and sp on the photo scenes (fountain-P11, castle-P30 night); sp_temp on the video
# (kitti-snippet-1 night). Decisions at the defaults.
matchers:
  - {method: eq4}
  - {method: eq4, embedding_seed: 1}
  - {method: eq4, embedding_seed: 2}
  - {method: eq4, embedding_seed: 3}
  - {method: eq4, embedding_seed: 4}
  - {method: sp}
  - {method: sp, embedding_seed: 1}
  - {method: sp, embedding_seed: 2}
  - {method: sp, embedding_seed: 3}
  - {method: sp, embedding_seed: 4}
  - {method: sp_temp}
  - {method: sp_temp, embedding_seed: 1}
  - {method: sp_temp, embedding_seed: 2}
  - {method: sp_temp, embedding_seed: 3}
  - {method: sp_temp, embedding_seed: 4}
decisions:
  ratio: [0.9]
  verify_min_inliers: [6]
  verify_inliers_only: [true]

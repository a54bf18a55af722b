# The paper's literal settings (Alletto, Serra, Cucchiara, CVIU; /work/shared/METHOD.md), as one
# preset beside the project's defaults, so both can be shown side by side (issue 13). Load it
# after config/localizer.yaml (or alone: every other parameter keeps its default):
#   ros2 run egoreg_ros localizer --ros-args --params-file config/localizer.yaml \
#       --params-file config/paper.yaml -p map_path:=/path/to/map
# What the paper states is set here; what it leaves open ("s empirically fixed": the kernel
# bandwidths) keeps the project's scale-free reading (kernel_rule nn, scale 1). Cost: dense
# graphs on every keypoint (4000 + 4000 nodes, 16 M edges per retrieved image) take minutes and
# gigabytes per frame on a small CPU; this preset is for comparisons, not for the node.
# Keyed /** (any node name or namespace), as every params file of the package.
/**:
  ros__parameters:
    # "we experimentally fix K = 25" top ranked images
    retrieval_top_k: 25
    # Lowe's ratio test, 0.8, for the SIFT baseline and after the Hungarian assignment
    ratio: 0.8
    embedding_ratio: 0.8
    # d_e = 60 from the spectral-gap analysis
    embedding_dim: 60
    # context RoI: base size 24 x 24 times the keypoint scale, scale factor 1
    context_roi_scale: 1.0
    # the bandwidths the paper leaves open: the scale-free reading at scale 1 for both affinities
    # (the project's defaults narrow the context kernel to 0.25: issue-13 study, round 2)
    kernel_rule: nn
    kernel_scale: 1.0
    context_kernel_scale: 1.0
    # Eq. 4-11 sum over all pairs: a dense graph (no k-NN sparsification), no weight cut,
    # every keypoint (no graph cap)
    graph_k: 0
    graph_edge_min: 0.0
    graph_keypoints: 0
    # S x G enters the Laplacian as it is (uniform weights)
    spatial_weight: 1.0
    spatial_scale: 1.0
    # "the previous T frames ... with T up to 20"; keypoints not tracked through the whole
    # window are discarded, and the window is not shortened by survivor counts
    window_length: 20
    min_tracked: 0
    keep_untracked: false
    window_restart_link_fraction: 0.3
    # the matches of the 25 retrieved images are pooled into one PnP RANSAC: no per-image
    # verification, no permutation test (the paper has neither)
    verify_min_inliers: 0
    chance_margin: 0.0

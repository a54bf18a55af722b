# A faster parameter set for the egoreg_localizer node on a small CPU (measured on 2 cores:
# docs/BENCHMARKS.md, "ROS replay"). It overrides only what sets the time per registration;
# every other parameter keeps its default (config/localizer.yaml). Load both, this one last:
#   ros2 run egoreg_ros localizer --ros-args --params-file config/localizer.yaml \
#       --params-file config/localizer_realtime.yaml -p map_path:=/path/to/map
# The paper's settings (retrieval of the top 25 images, graphs of 1024 keypoints per side)
# are the defaults; this trades some of their reach at night for the pose rate.
/**:
  ros__parameters:
    # database images matched per frame (default 25)
    retrieval_top_k: 5
    # SIFT keypoints of the query frame (default 4000)
    sift_max_keypoints: 1500
    # embedding graph size per side for torki/eq4/sp/sp_temp (default 1024)
    graph_keypoints: 512

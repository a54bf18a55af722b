# Parameters of the egoreg_localizer node (ROS 2 params file).
#   ros2 run egoreg_ros localizer --ros-args --params-file config/localizer.yaml
# Each value is the default of egoreg_ros.config.LocalizerConfig (a test keeps them equal;
# regenerate with `python -m egoreg_ros.config > config/localizer.yaml`);
# set map_path to the map folder made by `egoreg map build`. Keyed /** so that it applies
# under any node name or namespace (ros2 launch egoreg_ros localizer.launch.py namespace:=rig).
/**:
  ros__parameters:
    # Localization map folder (made by `egoreg map build`).
    map_path: ""
    # Matcher: sift (baseline), torki, eq4, sp, sp_temp (the paper's full method), xfeat, xfeat_lg.
    method: "sift"
    # Feature family for the embedding variants (sift or xfeat); empty: the method's own (sift for
    # the paper's variants).
    features: ""
    # Number of database images retrieved per frame (paper: 25).
    retrieval_top_k: 25
    # Lowe ratio-test threshold.
    ratio: 0.8
    # Dimension of the joint Laplacian embedding (paper: 60).
    embedding_dim: 60
    # Context-descriptor RoI scale factor (side = 24 x scale x keypoint scale; paper: 1).
    context_roi_scale: 1.0
    # K: previous frames in the sliding window for the temporal term (window holds K+1 frames;
    # paper: up to 20).
    window_length: 5
    # Embedding variants: strongest keypoints per side of each frame-database graph (0: all); sets
    # their time per database image.
    graph_keypoints: 1024
    # Maximum SIFT keypoints per query frame.
    sift_max_keypoints: 4000
    # Maximum XFeat keypoints per image.
    xfeat_max_keypoints: 4096
    # Longer image side fed to XFeat (input resolution).
    xfeat_max_size: 640
    # Torch CPU threads for learned features (leave a core for tracking).
    num_threads: 1
    # Minimum PnP inliers to accept a pose.
    min_inliers: 12
    # PnP RANSAC reprojection threshold (pixels).
    ransac_max_error_px: 8.0
    # Permutation test: accept a pose only if its inlier ratio is at least this many times the ratio
    # RANSAC reaches on the same matches randomly re-paired (chance); 0 disables.
    chance_margin: 2.0
    # Drop unstable frames (fast head turns, blur) before matching.
    pruning_enabled: true
    # Pruning classifier weights (.npz); empty: the shipped default.
    pruning_model: ""
    # Drop a frame when P(unstable) >= this; 0: the model's own threshold (0.5 for the shipped one).
    pruning_threshold: 0.0
    # Restart the KLT window after more than this many consecutive pruned frames (0: after any
    # pruned frame).
    window_max_gap: 15
    # Restart the KLT window when fewer than this fraction of corners track from the previous
    # accepted frame.
    window_min_link_fraction: 0.3
    # Lucas-Kanade window side (pixels) of the KLT tracks.
    klt_win_size: 21
    # Lucas-Kanade pyramid levels above full resolution.
    klt_max_level: 3
    # Forward-backward KLT check: largest round-trip error (pixels).
    klt_fb_max_error_px: 1.0
    # Track in local-contrast-normalised frames (LK assumes constant brightness, which night frames
    # break).
    klt_normalize_contrast: true
    # When every frame has been pruned for this long (seconds), still keep the best frame of the run
    # for registration (0: never).
    pruning_fallback_s: 1.0
    # Track the pose between registrations (KLT + motion-only PnP), so that every frame gets a pose;
    # `egoreg register --track` offline.
    track: true
    # 2D-3D correspondences tracked from frame to frame (a registration's inliers, then replenished
    # from the map).
    track_max_points: 150
    # Tracking is lost below this many PnP inliers.
    track_min_points: 12
    # Tracked-point noise (pixels, 1 sigma) that scales a tracked pose's covariance.
    track_noise_px: 1.0
    # Position drift of tracking (m per sqrt(s) since the last registration) added to the
    # covariance.
    track_drift_m: 0.05
    # Rotation drift of tracking (deg per sqrt(s) since the last registration) added to the
    # covariance.
    track_drift_deg: 1.0
    # When fewer than this fraction of track_max_points are tracked, the next registration slot
    # replenishes the set from the map around the tracked pose (guided matching) instead of a full
    # registration (0: never).
    replenish_below: 0.5
    # Guided matching: search radius around a projected map point (pixels).
    replenish_radius_px: 12.0
    # Gate: a registration whose position differs from the tracked pose by more than this squared
    # Mahalanobis distance (both covariances; chi^2 3 dof 99.9 %) is held back until a second
    # registration confirms it.
    gate_mahalanobis: 16.27
    # Gate: differences below this (m) pass whatever the covariances.
    gate_min_position_m: 0.25
    # Gate: a registration more than this (m) from the tracked pose is held back.
    gate_max_position_m: 1.0
    # Gate: a registration more than this (deg) from the tracked pose is held back.
    gate_max_rotation_deg: 10.0
    # Fastest plausible camera motion (m/s): consecutive published poses, and two registrations that
    # confirm each other, never differ by more.
    max_head_speed_m_s: 3.0
    # Fastest plausible head turn (deg/s), as max_head_speed_m_s.
    max_head_rate_deg_s: 400.0
    # Cold start (and after tracking was lost for longer than lost_recovery_s): publish only once a
    # second independent registration confirms the first (false starts ~0 instead of the chance
    # test's rate).
    cold_start_confirm: true
    # After tracking was lost, a registration within reach of the last pose (max head speed) is
    # accepted alone during this long (seconds).
    lost_recovery_s: 2.0
    # sensor_msgs/Image topic (relative: resolved in the node's namespace, so `__ns:=/rig` reads
    # /rig/camera/image_raw).
    image_topic: "camera/image_raw"
    # Subscribe to <image_topic>/compressed (sensor_msgs/CompressedImage) instead of raw images.
    compressed: false
    # sensor_msgs/CameraInfo topic (relative, as image_topic).
    camera_info_topic: "camera/camera_info"
    # Subscribe to images with reliable QoS instead of best effort (which matches both reliable and
    # best-effort publishers; a reliable subscription does not match best-effort camera drivers).
    image_reliable: false
    # frame_id of published poses (the map's frame).
    map_frame_id: "map"
    # Upper bound on registrations per second (Hz; 0: no limit).
    max_registration_rate: 10.0
    # Intrinsics from parameters (used when > 0 instead of CameraInfo).
    camera_fx: 0.0
    # Focal length y for camera_fx intrinsics (0: same as camera_fx).
    camera_fy: 0.0
    # Principal point x for camera_fx intrinsics, OpenCV pixel convention (0: the image centre).
    camera_cx: 0.0
    # Principal point y for camera_fx intrinsics, OpenCV pixel convention (0: the image centre).
    camera_cy: 0.0
    # The camera's optical frame (z forward, x right, y down); empty: the image header's frame_id.
    camera_frame_id: ""
    # Publish the pose of this frame (e.g. base_link) instead of the camera's, through
    # base_to_camera; empty: the camera optical frame's pose.
    base_frame_id: ""
    # Static transform of the camera optical frame in base_frame_id: [x, y, z, qx, qy, qz, qw] (as
    # `ros2 run tf2_ros static_transform_publisher` takes it: translation in metres, then the
    # rotation quaternion).
    base_to_camera: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # Broadcast the pose on /tf: map_frame_id -> base_frame_id (or the camera frame), or
    # map_frame_id -> odom_frame_id when odom_frame_id is set and the odom -> base transform has
    # been received on /tf.
    publish_tf: false
    # Odometry frame (e.g. odom): with publish_tf, broadcast map -> odom so that odom -> base stays
    # the odometry's (as AMCL does); empty: map -> base.
    odom_frame_id: ""
    # Poses kept in the published nav_msgs/Path.
    path_max_length: 1000
    # Assumed keypoint noise (pixels, 1 sigma) that scales the published pose covariance (pycolmap's
    # is for unit noise).
    keypoint_noise_px: 1.0

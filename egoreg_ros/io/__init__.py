"""Files and streams in and out, no science and no ROS: cameras.csv (:mod:`.cameras`),
poses.csv (:mod:`.poses`), labels.csv (:mod:`.labels`), images and atomic writes
(:mod:`.images`, :mod:`.files`), frame sources (:mod:`.sources`), rosbag2 recordings
(:mod:`.bag`), image message codecs (:mod:`.image_codec`), CameraInfo and the intrinsics of
each incoming frame (:mod:`.camera_info`, :mod:`.intake`)."""

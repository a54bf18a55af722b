"""egoreg_ros: egocentric video registration under day and night illumination changes.

The science lives in plain modules (no rclpy): features, retrieval, context, embedding,
assignment, pose, pruning, window, map, evaluation, synth. The node (``node``) and the
command line (``cli``) are thin layers over them.
"""
__version__ = "0.1.0"

"""Benchmark commands (``egoreg bench NAME``). Not tests: run by hand, results in docs/BENCHMARKS.md."""

# the frame rate of the development data's video scenes (kitti-snippet-1, data README); photo
# folders and synthetic walks are stamped at 30 Hz
VIDEO_FPS = 10.0

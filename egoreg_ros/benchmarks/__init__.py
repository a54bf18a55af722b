"""Benchmark commands (``egoreg bench NAME``). Not tests: run by hand, results in docs/BENCHMARKS.md."""

# the frame rate of the development data's video scenes (kitti-snippet-1, data README); photo
# folders and synthetic walks are stamped at 30 Hz
VIDEO_FPS = 10.0


def machine_description() -> str:
    """"x86_64, <processor or cpu>, N cores": the machine line of a benchmark's figures."""
    import os
    import platform
    return f"{platform.machine()}, {platform.processor() or 'cpu'}, {os.cpu_count() or 0} cores"

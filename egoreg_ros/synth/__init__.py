"""Synthetic egocentric landmark data set: ``egoreg synth`` (the demo's and core tests' data).

A textured non-planar landmark (scene.py, textures.py), rendered by ray casting with
mip-mapped textures by day and under fixed floodlights by night (render.py), seen by a
daytime photo collection for mapping and by egocentric 30 Hz sequences with head bob,
jitter and fast head turns with motion blur (trajectory.py), written with exact ground
truth and per-frame stability labels (dataset.py; the layout and the label rule are in
its docstring). The "site" preset (``egoreg synth --photos N [--facades M]``, site.py) puts
M more buildings around a square in front of the landmark, photographed at several times
of day, for landmark-size maps. All tunable numbers live in params.py. ROS-free.
"""
from .dataset import generate, sequence_name, unstable_rule
from .params import PRESETS, SynthOptions, make_options

__all__ = ["generate", "make_options", "PRESETS", "SynthOptions", "sequence_name", "unstable_rule"]

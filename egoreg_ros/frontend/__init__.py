"""The egocentric front end, what runs at camera rate on every frame: frame pruning
(:mod:`.pruning`, paper Sec. 3), the K+1-frame KLT window (:mod:`.window`) and the two
together over a stream (:mod:`.front_end`)."""
from .front_end import FrameState, FrontEnd  # noqa: F401

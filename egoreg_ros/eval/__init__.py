"""Scoring against ground truth: registration accuracy (:mod:`.accuracy`), matches of an
image pair against its ground-truth geometry (:mod:`.pairs`), pruning precision/recall
(:mod:`.pruning`)."""

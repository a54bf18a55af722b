"""Scoring the frame pruner against labels.csv: precision and recall of the unstable class."""
from __future__ import annotations

import numpy as np


def precision_recall(unstable_true, pruned) -> dict:
    """Precision and recall of the unstable class (pruned = predicted unstable)."""
    t = np.asarray(unstable_true, dtype=bool)
    p = np.asarray(pruned, dtype=bool)
    tp, fp, fn = int(np.sum(t & p)), int(np.sum(~t & p)), int(np.sum(t & ~p))
    return {"tp": tp, "fp": fp, "fn": fn, "tn": int(np.sum(~t & ~p)),
            "precision": tp / (tp + fp) if tp + fp else float("nan"),
            "recall": tp / (tp + fn) if tp + fn else float("nan")}

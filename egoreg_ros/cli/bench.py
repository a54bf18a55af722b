"""``egoreg bench ...``: benchmark commands. Each benchmark is a module in
``egoreg_ros.benchmarks`` exposing ``register(subparsers)``; figures go to docs/BENCHMARKS.md."""
from __future__ import annotations

import importlib

_BENCHMARKS = ["register", "match", "study", "pruning", "replay", "continuous", "track", "soak", "speed", "synth", "scale",
               "xfeat_pairs", "xfeat_speed", "xfeat_retrieval", "xfeat_triangulation", "disk_lg"]


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (registration, matching, pruning, replay, soak, map scale)",
                       description="Benchmarks: run by hand, figures recorded in docs/BENCHMARKS.md.")
    bsub = p.add_subparsers(dest="bench", metavar="BENCHMARK")
    for name in _BENCHMARKS:
        try:
            mod = importlib.import_module(f"egoreg_ros.benchmarks.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"egoreg_ros.benchmarks.{name}":
                continue
            raise
        mod.register(bsub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

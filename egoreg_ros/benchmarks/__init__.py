"""Benchmark commands (``egoreg bench NAME``). Not tests: run by hand, results in docs/BENCHMARKS.md."""

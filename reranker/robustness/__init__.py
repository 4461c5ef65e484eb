"""Fuzzing and fault injection of the public surface: does every bad input get a typed error?

``harness`` runs cases and classifies each outcome (``Outcome``); ``cases`` builds the cases of each
class (malformed ``select`` and checker inputs, valid decisions, corrupted checkpoints and calibration
files, untrusted encoder folders, scorer-worker faults, dataset resume, the env); ``memory`` measures the
peak memory of a decision at the largest supported batch. ``tests/test_robustness_fuzz.py`` runs a fast
subset; ``benchmarks/bench_robustness.py`` the full run, whose figures go to ``BENCHMARKS.md``.
"""

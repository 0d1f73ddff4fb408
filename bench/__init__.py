"""warpfit benchmarks: one script per kernel family, a fitting iteration and a whole frame.

``python -m bench [--device cuda] [--json OUT] [--quick] [--only distance,carve]`` runs them all and
prints one table. Timings live here, never in the tests.
"""

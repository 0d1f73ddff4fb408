"""warpfit benchmarks: one script per kernel family, the fitting iteration, a whole frame, and the accuracy.

``python -m bench [--device cuda] [--json OUT] [--quick] [--only distance,carve]`` runs the timing scripts and
prints one table; ``python bench/accuracy.py`` measures the fit against synthetic ground truth;
``bench/longrun_memory.py`` checks memory over a long tracked run; ``bench/gpu/`` holds what is carried to the
GPU machine. Timings live here, never in the tests; the current figures per device are in ``bench/RESULTS.md``.
"""

"""Stage timing and the progress bar of a run."""

from __future__ import annotations

import sys
import time

# the stages a frame's progress bar counts (the escape and the sequence's joint shape fit are added as they run)
FIRST_FRAME_STAGES = ("masks", "hull", "skeleton", "ik", "pose", "shape", "refine", "outputs")
TRACKED_FRAME_STAGES = ("masks", "hull", "skeleton", "track", "outputs")


class StageTimer:
    """Times the stages of one frame (``times``: stage -> seconds) and drives the progress bar (or None)."""

    def __init__(self, bar, frame: int):
        self.bar, self.frame, self.times = bar, frame, {}

    def run_extra(self, name, fn, *args, **kwargs):
        """run() for a stage the bar's total did not count (one that runs only when needed)."""
        if self.bar is not None:
            self.bar.total += 1
            self.bar.refresh()
        return self.run(name, fn, *args, **kwargs)

    def run(self, name, fn, *args, **kwargs):
        if self.bar is not None:
            self.bar.set_description(f"frame {self.frame:06d} {name:<8}")
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0
        if self.bar is not None:
            self.bar.update(1)
        return out


def progress_bar(total: int, enabled: bool):
    """A tqdm bar on stderr counting stages, or None (disabled, or no tqdm on this machine)."""
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # a bare GPU machine may lack tqdm: run without a bar
        return None
    return tqdm(total=total, file=sys.stderr, unit="stage", leave=True, dynamic_ncols=True)

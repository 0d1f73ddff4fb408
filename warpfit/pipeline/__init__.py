"""warpfit.pipeline."""

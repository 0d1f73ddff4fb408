"""warpfit.capture."""

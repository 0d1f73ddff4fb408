"""warpfit.output."""

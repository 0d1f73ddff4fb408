"""warpfit.fitting."""

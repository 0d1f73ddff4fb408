"""warpfit.body."""

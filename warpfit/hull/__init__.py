"""warpfit.hull."""

"""Visual outputs: the only package that imports plotting libraries (matplotlib for PNGs, rerun)."""

"""The denoise pipeline: axis, 40 m tiles, per-tile segmentation, merge, exact label mapping."""
from tunnelclean.denoise.runners import denoise

__all__ = ["denoise"]

"""Geometry on numpy arrays: voxel grids, tunnel axis, tiling along chainage, profile fitting."""

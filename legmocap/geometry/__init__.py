"""Rotations, rigid transforms, voxel grids and nearest neighbours (pure NumPy/SciPy)."""

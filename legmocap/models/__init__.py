"""The articulated leg: joint centres, segmentation, frames, kinematic chain (no file I/O)."""

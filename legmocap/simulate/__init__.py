"""Synthetic subject and Kinect v2 depth renderer with ground truth."""

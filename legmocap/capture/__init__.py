"""Depth sources behind one protocol: Kinect v2 over USB, raw replay, simulated sensor."""

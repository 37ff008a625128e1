"""Frame processing: depth to points, background subtraction, floor and outlier removal."""

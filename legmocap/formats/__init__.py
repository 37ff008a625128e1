"""Every file that goes in or out of legmocap, one module per format, and nothing else."""

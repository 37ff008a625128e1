"""Runs stages on files (the only layer that knows their order); batch runs on Dask."""

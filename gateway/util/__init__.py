"""Shared helpers: atomic output files, progress bars, plotting, error metrics, the parallel
map (dask.distributed or this process), the array types of the annotations."""

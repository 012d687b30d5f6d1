"""Shared helpers: atomic output files, progress bars, plotting, error metrics."""

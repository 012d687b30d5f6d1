"""Offline work over files: CSV and trace input, estimate over a file, fleet review."""

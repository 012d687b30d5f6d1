"""Robustness: bad input, bus and sensor faults, fuzzing and damaged recordings."""

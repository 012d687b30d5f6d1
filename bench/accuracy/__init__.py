"""Accuracy: force-estimation error of the observers on simulated runs."""

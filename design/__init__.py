"""Offline observer design toolchain (cvxpy + Clarabel): never imported by the runtime.

:mod:`design.lmi` holds the LMI formulations and their verification,
:mod:`design.synthesize` turns a design specification into an observer file and
:mod:`design.analysis` draws the frequency responses and runs the robustness study.
This module itself imports nothing heavy, so the CLI can list the methods cheaply.
"""

METHODS = ("h2", "hinf", "kalman", "paper", "published")

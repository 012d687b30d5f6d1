"""Offline observer design toolchain (cvxpy + Clarabel): never imported by the runtime.

:mod:`design.lmi` holds the LMI formulations and their verification,
:mod:`design.synthesize` turns a design specification into an observer file and
:mod:`design.analysis` draws the frequency responses and runs the robustness study.
:mod:`design.spec` (the design specification) imports no solver, so the CLI can show
defaults and check arguments without loading cvxpy.
"""

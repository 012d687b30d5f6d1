"""Simulation: ISO 8608 scenarios, the quarter-car plant and its sensors, fault injection,
the plant emulator and the in-process lockstep of emulator and gateway."""

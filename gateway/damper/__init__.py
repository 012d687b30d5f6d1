"""The damper alone: force models (the paper's, Bouc–Wen, Spencer's), characterization
records, and their identification (``damper-gateway identify``, ``predict``).

Modules: ``models`` (the force from deflection, velocity and command), ``record`` (a dyno
record: columns, units, rates), ``fit`` (least squares, validation, identifiability),
``file`` (the identified damper's TOML).
"""

"""damper-gateway: real-time damper-force estimation for a semi-active suspension over CAN.

The runtime package: the quarter-car model (:mod:`gateway.model`), the discrete-time
observer (:mod:`gateway.observer`), plant simulation and scenarios, and the CLI. The
offline observer synthesis lives in the separate :mod:`design` package.
"""

__version__ = "0.1.0"

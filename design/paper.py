"""The paper's published result (Pham, Sename & Dugard 2019, Section 4.1): the reference.

No solver here: the published gain is packaged as an observer file through the same exact
discretization as every other observer, so the runtime and the benchmarks can compare.
"""

from __future__ import annotations

import numpy as np

from gateway._version import __version__
from gateway.model import Parameters, QuarterCar
from gateway.observer import ObserverFile, continuous_to_runtime

#: The gain L printed in the paper, continuous time, for ε = 2.
PUBLISHED_L = np.array(
    [
        [-0.1947, -0.0051],
        [-1.1537, -0.0321],
        [-12.7490, -167.4689],
        [-0.2154, 0.9968],
        [-87.9502, -1.4818],
    ]
)
PUBLISHED_GAMMA = 1.1938


def published_observer(
    rate_hz: float = 1000.0, parameters: Parameters | None = None
) -> ObserverFile:
    """The published L at ``rate_hz``, as an observer file (not verified: not re-solved)."""
    params = parameters or Parameters()
    model = QuarterCar(params)
    poles = np.linalg.eigvals(model.A - PUBLISHED_L @ model.C)
    certificate = {
        "u_range": None,
        "gamma": PUBLISHED_GAMMA,
        "continuous": True,
        "verified": False,
        "note": "published gain, not re-solved",
        "L": PUBLISHED_L.tolist(),
        "continuous_poles": [[float(p.real), float(p.imag)] for p in poles],
    }
    return ObserverFile(
        method="published",
        sample_rate_hz=rate_hz,
        parameters=params,
        matrices=continuous_to_runtime(model, PUBLISHED_L, 1.0 / rate_hz),
        certificate=certificate,
        description=f"damper-gateway {__version__}: the paper's published L",
    )

"""The array types of the annotations: one place for the dtype an array of numbers has."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: an array of float64: states, matrices, signals
FloatArray = NDArray[np.float64]

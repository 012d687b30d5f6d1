"""Results as tables: a :class:`pandas.DataFrame` of named columns, where pandas is installed.

pandas is optional (no extra needs it): ``to_dataframe()`` on a result imports it then, and
without it says how to install it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from gateway.errors import DamperGatewayError

#: what to_dataframe() says where pandas is not installed
NO_PANDAS = "to_dataframe() needs pandas: pip install pandas"


def dataframe(columns: Mapping[str, np.ndarray | list[Any]]) -> Any:
    """The columns, in order, as one :class:`pandas.DataFrame` (a column each)."""
    try:
        import pandas as pd
    except ImportError:
        raise DamperGatewayError(NO_PANDAS) from None
    return pd.DataFrame(dict(columns))

"""Offline work over files: CSV and trace input, estimate over a file, fleet review.

Modules: ``csvread`` (the CSV input, validated in chunks), ``csvparse`` (its compiled
parser), ``csvformat`` (the output's numbers, block by block), ``csvwrite`` (the CSV
output), ``estimate`` (the observer over recorded samples), ``fleet`` (one row per recording
and corner over many recordings).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gateway._lazy import lazy_exports

if TYPE_CHECKING:
    from gateway.offline.csvformat import FORMAT_ROWS, format_block
    from gateway.offline.csvread import (
        ACCEL_LIMIT_MPS2,
        ACCEL_RANGE_MPS2,
        INPUT_COLUMNS,
        TRUTH_COLUMN,
        SampleReader,
        Samples,
        prefetch,
        read_samples,
    )
    from gateway.offline.csvwrite import CsvWriter, format_csv, write_csv
    from gateway.offline.estimate import StreamingEstimator
    from gateway.offline.fleet import (
        FleetError,
        FleetResult,
        find_recordings,
        review_fleet,
        review_on,
        review_on_client,
        review_path,
        review_serial,
        write_outputs,
    )

#: imported when first asked for: the CSV input needs neither the observer nor the fleet
#: review's recording reader
_WHERE = {
    "FORMAT_ROWS": "csvformat",
    "format_block": "csvformat",
    "ACCEL_LIMIT_MPS2": "csvread",
    "ACCEL_RANGE_MPS2": "csvread",
    "INPUT_COLUMNS": "csvread",
    "TRUTH_COLUMN": "csvread",
    "SampleReader": "csvread",
    "Samples": "csvread",
    "prefetch": "csvread",
    "read_samples": "csvread",
    "CsvWriter": "csvwrite",
    "format_csv": "csvwrite",
    "write_csv": "csvwrite",
    "StreamingEstimator": "estimate",
    "FleetError": "fleet",
    "FleetResult": "fleet",
    "find_recordings": "fleet",
    "review_fleet": "fleet",
    "review_on": "fleet",
    "review_on_client": "fleet",
    "review_path": "fleet",
    "review_serial": "fleet",
    "write_outputs": "fleet",
}


__getattr__ = lazy_exports(__name__, _WHERE)


__all__ = [
    "ACCEL_LIMIT_MPS2",
    "ACCEL_RANGE_MPS2",
    "FORMAT_ROWS",
    "INPUT_COLUMNS",
    "TRUTH_COLUMN",
    "CsvWriter",
    "FleetError",
    "FleetResult",
    "SampleReader",
    "Samples",
    "StreamingEstimator",
    "find_recordings",
    "format_block",
    "format_csv",
    "prefetch",
    "read_samples",
    "review_fleet",
    "review_on",
    "review_on_client",
    "review_path",
    "review_serial",
    "write_csv",
    "write_outputs",
]

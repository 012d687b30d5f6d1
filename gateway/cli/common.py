"""What the subcommands share: argument types, the checks made before any work, the
observer and scenario loaded with their errors reported as the user's."""

from __future__ import annotations

import argparse
import math
import os
import signal
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the subcommands import what they use when they run
    from gateway.config import Config
    from gateway.observer import ObserverFile
    from gateway.sim import Scenario

#: the signals that stop ``run`` and ``emulate`` cleanly, a hang-up (terminal or ssh session
#: gone) as SIGTERM: no reload (the recording's writer process ignores all three)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def finite(text: str) -> float:
    """An ``argparse`` type: a finite number (``nan``, ``inf`` refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def load_scenario_checked(name: str | Path) -> Scenario:
    """:func:`gateway.sim.scenario_file.load_scenario`, a file first read through ``read_toml``.

    Binary, non-UTF-8, huge or deeply nested files are then one clean ``ConfigError``.
    """
    from gateway.errors import ConfigError
    from gateway.sim import load_scenario
    from gateway.util.fsutil import check_input_file, read_toml

    if Path(name).exists():  # a FIFO or a device would block or never end
        check_input_file(name, ConfigError, "scenario")
        read_toml(name, ConfigError, "scenario")
    return load_scenario(name)


#: Peak bytes the plant simulation holds per output sample (measured: ≈ 1 430 at a
#: 10 kHz plant rate and 1 kHz sensors: states, sensors, road and noise arrays)
SIM_BYTES_PER_SAMPLE = 1500


def check_scenario_size(
    sc: Scenario, *, output_bytes_per_sample: int = 0, output: str | Path | None = None
) -> None:
    """Refuse, before any work, a scenario whose samples cannot fit in memory (or on disk)."""
    import shutil

    from gateway.errors import ConfigError

    if not math.isfinite(sc.duration_s) or sc.duration_s <= 0:
        raise ConfigError(
            f"scenario {sc.name!r}: duration_s = {sc.duration_s!r}: expected a finite number > 0"
        )
    n = sc.duration_s * sc.sample_rate_hz
    need = n * SIM_BYTES_PER_SAMPLE
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        avail = None
    if avail and need > 0.8 * avail:
        raise ConfigError(
            f"scenario {sc.name!r}: duration_s = {sc.duration_s:g} s at "
            f"{sc.sample_rate_hz:g} Hz is {n:.3g} samples, about "
            f"{need / 2**30:.3g} GiB to simulate; {avail / 2**30:.3g} GiB free"
        )
    if output is not None and output_bytes_per_sample:
        directory = Path(output).parent
        try:
            free = shutil.disk_usage(directory).free
        except OSError:
            return
        size = n * output_bytes_per_sample
        if size > free:
            raise ConfigError(
                f"scenario {sc.name!r}: {n:.3g} samples make about "
                f"{size / 2**30:.3g} GiB of output; {directory} has "
                f"{free / 2**30:.3g} GiB free"
            )


def load_observer(path: str | Path | None) -> ObserverFile:
    """:meth:`ObserverFile.read <gateway.observer.file.ObserverFile.read>`: the observer file
    read and checked once, any value fault in it reported as its error."""
    from gateway.observer import ObserverFile

    return ObserverFile.read(path)


def check_config_inputs(config: Config) -> None:
    """The files a configuration names (DBC, observer), checked before a library reads them."""
    from gateway.errors import ConfigError
    from gateway.util.fsutil import check_input_file

    if config.dbc is not None:
        check_input_file(config.dbc, ConfigError, "DBC (gateway.dbc, --dbc)", limit=64 << 20)
    if config.observer is not None:
        check_input_file(config.observer, ConfigError, "observer file (gateway.observer)")

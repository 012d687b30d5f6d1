"""Estimate the damper force over a CSV of accelerometer samples, from Python.

    python examples/estimate_from_csv.py [IN.csv] [--seconds S]

IN.csv has the columns ``damper-gateway estimate`` reads (docs/offline.md): ``time_s``,
``sprung_accel_mps2``, ``unsprung_accel_mps2``, ``duty_cycle``, and optionally the truth
``true_damper_force_n``. Without IN.csv the shipped scenario ``iso-c`` is simulated first
(S seconds, 3 by default) into a temporary file, as ``damper-gateway simulate iso-c -o
IN.csv`` writes it. Prints the force NRMSE against the truth where the file has it, the
paper's gain beside it, and the first rows (a pandas DataFrame where pandas is installed).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
from pathlib import Path

import gateway
from gateway import Observer, ObserverFile, estimate, nrmse, read_samples


def simulated_csv(directory: Path, seconds: float) -> Path:
    """The shipped scenario iso-c, ``seconds`` long, as ``damper-gateway simulate`` writes it."""
    from gateway.offline import write_csv

    scenario = gateway.load_scenario("iso-c").with_overrides(duration_s=seconds)
    return write_csv(directory / "iso-c.csv", gateway.simulate(scenario).columns())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", nargs="?", type=Path, help="input CSV (default: simulate iso-c)")
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated length")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.csv or simulated_csv(Path(tmp), args.seconds)
        samples = read_samples(path)  # validated: DataError names the line and column
    observer_file = ObserverFile.load()  # the shipped default observer
    print(
        f"{path.name}: {len(samples)} samples; observer {observer_file.method} "
        f"at {observer_file.sample_rate_hz:g} Hz"
    )

    # the observer over arrays, sample by sample: row k uses samples 0..k only
    force, _states = Observer(observer_file).run(samples.accel, samples.duty_cycle)
    # the same with gap bridging and the output columns of `damper-gateway estimate`
    result = estimate(samples, observer_file)
    assert (result.force_n == force).all()  # no gaps here: the same numbers, bit for bit

    if samples.true_force_n is not None:
        from design.paper import published_observer

        paper = estimate(samples, published_observer(observer_file.sample_rate_hz))
        for name, f in (("this observer", result.force_n), ("the paper's gain", paper.force_n)):
            print(f"force NRMSE, {name}: {nrmse(f, samples.true_force_n, samples.time_s):.5f}")
    if importlib.util.find_spec("pandas") is not None:
        print(result.to_dataframe().iloc[:5, :4])
    else:  # the same few rows and columns without pandas
        columns = dict(list(result.columns().items())[:4])
        print("  ".join(columns), "(pip install pandas: to_dataframe())")
        for k in range(min(5, len(samples))):
            print("  ".join(f"{columns[c][k]:.6g}" for c in columns))
    return 0


if __name__ == "__main__":
    sys.exit(main())

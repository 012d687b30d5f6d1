"""A matrix of bad and unusual inputs run against the real command line, checked against the
project's standard for bad input.

    python bench/robustness/edge_matrix.py [--only SUBSTRING] [--jobs 2] [--show-all]

Each case writes its files into a fresh temporary directory, runs
``damper-gateway SUBCOMMAND …`` there in a subprocess and checks:

- ``error`` cases: exit status 2, standard error ends with one ``error: …`` line, no
  ``Traceback``; no output left behind (the named outputs absent, no ``.*.tmp`` file) and
  every input unchanged;
- ``ok`` cases (unusual but valid input): exit status 0, no traceback, the outputs there;
- ``either``: 0 or a clean error, as above;
- a case may also name a fragment the error line must contain (the file, key, line).

The cases, section by section, are in ``bench/robustness/edges/``. Prints a table (case,
status, the last line of standard error, PASS/FAIL) and the counts; exit status 1 when a
case fails.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository: bench.robustness
from bench.robustness.edges import design, estimate, identify, other, simulate
from bench.robustness.edges.common import BASE, ROWS, Case

ROOT = Path(__file__).resolve().parents[2]
EXE = [sys.executable, "-m", "gateway"]


@dataclass
class Result:
    case: Case
    status: int | None
    last: str
    ok: bool
    why: str
    seconds: float


def cases() -> list[Case]:
    """The matrix: the sections of ``edges`` in order."""
    return [
        *other.help_and_version(),
        *estimate.csv_layout(),
        *estimate.csv_time(),
        *estimate.csv_cells(),
        *estimate.csv_header_and_bytes(),
        *estimate.csv_time_jumps(),
        *estimate.inputs(),
        *estimate.output_places(),
        *estimate.output_names(),
        *estimate.plot_and_other_outputs(),
        *estimate.stops(),
        *estimate.observer_shapes(),
        *estimate.observer_adaptation(),
        *estimate.observer_paths(),
        *simulate.scenario_top_level(),
        *simulate.scenario_road(),
        *simulate.scenario_duty(),
        *simulate.scenario_sensors_actuator_damper(),
        *simulate.scenario_plant_and_keys(),
        *simulate.scenario_vehicle(),
        *simulate.scenario_files(),
        *simulate.duration_and_seed(),
        *simulate.noise_corner_and_output(),
        *design.spec_keys(),
        *design.spec_files(),
        *design.flags(),
        *design.outputs(),
        *design.analyze_numbers(),
        *design.analyze_choices_and_paths(),
        *other.busload_flags(),
        *other.busload_config(),
        *other.busload_env(),
        *other.compile_paths(),
        *other.demo_scenarios_and_paths(),
        *other.demo_live_and_scenarios(),
        *identify.identify_records(),
        *identify.identify_and_predict_paths(),
    ]


# ------------------------------------------------------------------------------ running
def _snapshot(d: Path, names: tuple[str, ...]) -> dict[str, bytes | None]:
    out: dict[str, bytes | None] = {}
    for n in names:
        p = d / n
        out[n] = p.read_bytes() if p.is_file() else None
    return out


def _signalled(proc: subprocess.Popen, case: Case) -> bytes:
    """Feed a long input (``-`` as input), send ``case.signum`` to the process group after
    ``case.signal_after`` s, drain its output meanwhile; its standard error."""
    import threading

    assert case.signal_after is not None
    chunks: dict[str, list[bytes]] = {"out": [], "err": []}
    deadline = time.monotonic() + case.signal_after

    def drain(name: str, stream) -> None:
        for block in iter(lambda: stream.read(65536), b""):
            chunks[name].append(block)

    def feed() -> None:
        assert proc.stdin is not None
        k = 0
        try:
            proc.stdin.write(BASE.encode())
            k = len(ROWS)
            while time.monotonic() < deadline:
                rows = (f"{(k + i) / 1000:.3f},0.1,0.2,0.1,0\n" for i in range(2000))
                proc.stdin.write("".join(rows).encode())
                k += 2000
            proc.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass

    threads = [
        threading.Thread(target=drain, args=("out", proc.stdout), daemon=True),
        threading.Thread(target=drain, args=("err", proc.stderr), daemon=True),
    ]
    if "-" in case.argv[1:2]:  # a stdin that keeps coming: a long estimate
        threads.append(threading.Thread(target=feed, daemon=True))
    for t in threads:
        t.start()
    time.sleep(max(0.0, deadline - time.monotonic()))
    os.killpg(proc.pid, case.signum)
    proc.wait(timeout=case.timeout)
    for t in threads[:2]:
        t.join(timeout=10)
    return b"".join(chunks["err"])


def run_case(case: Case) -> Result:
    d = Path(tempfile.mkdtemp(prefix="edge-"))
    try:
        for name, body in case.files.items():
            p = d / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(body.encode() if isinstance(body, str) else body)
        if case.setup:
            case.setup(d)
        before = _snapshot(d, case.protect)
        env = {**os.environ, "PYTHONPATH": str(ROOT), **case.env}
        env.pop("CI", None)
        t0 = time.monotonic()
        stdin: int | None = subprocess.DEVNULL
        if case.stdin is not None or case.signal_after is not None:
            stdin = subprocess.PIPE
        proc = subprocess.Popen(
            EXE + case.argv,
            cwd=d,
            env=env,
            stdin=stdin,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        try:
            if case.signal_after is not None:
                err = _signalled(proc, case)
            else:
                _out, err = proc.communicate(case.stdin, timeout=case.timeout)
            status: int | None = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _out, err = proc.communicate()
            status = None
        except BrokenPipeError:
            _out, err = proc.communicate()
            status = proc.returncode
        seconds = time.monotonic() - t0
        text = err.decode("utf-8", "replace")
        lines = [line for line in text.splitlines() if line.strip()]
        last = lines[-1] if lines else ""
        why = _judge(case, d, status, text, lines, before)
        return Result(case, status, last, not why, why, seconds)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _judge(case: Case, d: Path, status, text: str, lines: list[str], before) -> str:
    if status is None:
        return f"hung (> {case.timeout:g} s)"
    if "Traceback" in text:
        return "traceback"
    after = _snapshot(d, case.protect)
    for n in case.protect:
        if after[n] != before[n]:
            return f"{n} changed"
    leftovers = [p.name for p in d.rglob(".*.tmp")]
    if leftovers:
        return f"temporary file left: {leftovers[0]}"
    wanted_error = case.expect_status if case.expect_status is not None else 2
    if case.expect == "ok" or (case.expect == "either" and status == 0):
        if status != 0:
            return f"exit {status}, expected 0"
        if case.expect == "ok":
            for n in case.outputs:
                if not (d / n).exists():
                    return f"{n} missing"
        return ""
    if status != wanted_error:
        return f"exit {status}, expected {wanted_error}"
    for n in case.outputs:
        p = d / n
        if p.exists() or p.is_symlink():
            return f"{n} left behind"
    if wanted_error == 2:
        errors = [line for line in lines if line.startswith(("error:", "<3>error:"))]
        usage = any(line.startswith("usage:") for line in lines)
        if not errors and not any(": error: " in line for line in lines):
            return "no error: line"
        if len(errors) > 1:
            return "more than one error: line"
        if case.fragment and not usage and case.fragment not in (errors or lines)[-1]:
            return f"error line lacks {case.fragment!r}"
    return ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="run the cases whose name contains this")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    ap.add_argument("--show-all", action="store_true", help="print passing cases too")
    ap.add_argument(
        "--root", type=Path, help="run the command line of this checkout instead (a baseline)"
    )
    args = ap.parse_args(argv)
    if args.root:
        global ROOT
        ROOT = args.root.resolve()
    todo = [c for c in cases() if not args.only or args.only in c.name]
    t0 = time.monotonic()
    results: list[Result] = []
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        for r in pool.map(run_case, todo):  # in order, each printed as it is known
            results.append(r)
            if r.ok and not args.show_all:
                continue
            mark = "PASS" if r.ok else "FAIL"
            print(
                f"{mark}  {r.case.name:58.58s} exit {r.status!s:>4}  {r.seconds:5.1f} s  "
                f"{r.last[:110]}" + ("" if r.ok else f"\n      -> {r.why}"),
                flush=True,
            )
    failed = [r for r in results if not r.ok]
    print(
        f"\n{len(results)} cases, {len(results) - len(failed)} passed, {len(failed)} failed "
        f"({time.monotonic() - t0:.0f} s)"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

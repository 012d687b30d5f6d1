"""Fleet review: one row per recording and corner, over many recordings, on dask.distributed.

Each recording is reviewed where it lies: a task gets the path (a path every worker sees),
reads the file, summarizes it and returns its rows, a few hundred bytes; the recording's
bytes never go through the scheduler. A recording that cannot be read is a row with its
error, never a failed run. Without dask (``pip install 'damper-gateway[fleet]'``) the same
function runs over the recordings in this process.

Columns (:data:`COLUMNS`, then the estimate's final values): the recording's duration, the
corner's samples, status shares, rejected (bad CRC, repeated counter) and lost frames,
accelerometer gaps, processing latency p50/p99/max, the force NRMSE against the plant truth
where truth frames are present,

    NRMSE = rms(F̂ − F) / (max F − min F),

and at the end the corner's last estimate as the recording has it: ``final_<state>`` for each
observer state, ``final_<group>_<name>`` for any other group of named values the estimate
carries (offsets, adapted parameters); a column a recording lacks is empty.
"""

from __future__ import annotations

import csv
import io
import math
import os
import pickle
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gateway.errors import DamperGatewayError
from gateway.recording.reader import input_formats
from gateway.util.deps import missing
from gateway.util.fsutil import atomic_write_text
from gateway.util.parallel import Batch, Engine, engine, size_batches, task_bytes

#: the suffixes of the files taken from a directory (a file named explicitly is always taken)
#: What a directory search takes: MCAP and python-can's trace formats; a ``.csv`` (a table as
#: often as a trace) only when named.
RECORDING_SUFFIXES = tuple(f for f in input_formats() if f != ".csv")
STATUSES = ("INIT", "OK", "STALE", "DEGRADED")
COLUMNS = (
    "path",
    "corner",
    "error",
    "duration_s",
    "samples",
    *(f"share_{s}" for s in STATUSES),
    "rejected_frames",
    "lost_frames",
    "bridged_samples",
    "stale_events",
    "send_errors",
    "gaps",
    "longest_gap_s",
    "latency_p50_us",
    "latency_p99_us",
    "latency_max_us",
    "force_nrmse",
    "frames_rx",
    "frames_tx",
    "malformed_frames",
    "sample_rate_hz",
    "time",
    "observer_method",
    "unfinished",
    "file_bytes",
)


class FleetError(DamperGatewayError, ValueError):
    """Fleet review cannot start: no recordings, a path that does not exist, no scheduler."""


Row = dict[str, Any]


# --- one recording ---------------------------------------------------------------------


def _review(path: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The one call into :mod:`gateway.recording`: the streaming review of one recording
    (:class:`gateway.recording.review.Review`) and each corner's last estimate record."""
    from gateway.recording.reader import RecordingSource
    from gateway.recording.review import Review

    src = RecordingSource([path], desc="fleet", bar=False)  # the fleet's bar counts files
    review = Review(src, src.codec()).run()
    summary = review.summary()
    summary["observer_method"] = src.info.get("observer_method")
    return summary, {
        n: c.last_estimate for n, c in review.corners.items() if c.last_estimate is not None
    }


def _final_columns(last: dict[str, Any]) -> Row:
    out: Row = {}
    for key, value in last.items():
        if isinstance(value, dict):
            prefix = "final_" if key == "states" else f"final_{key}_"
            out.update(
                {f"{prefix}{k}": float(v) for k, v in value.items() if isinstance(v, (int, float))}
            )
    return out


def review_path(path: str) -> list[Row]:
    """The rows of one recording (one per corner), or one row with its error.

    This is the task each worker runs; it never raises for a bad recording.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as err:
        return [{"path": path, "corner": "", "error": f"{path}: cannot read: {err.strerror}"}]
    try:
        summary, last = _review(p)
    except DamperGatewayError as err:
        return [{"path": path, "corner": "", "error": str(err), "file_bytes": size}]
    except Exception as err:  # whatever a damaged file makes a parser raise: still a row
        return [
            {
                "path": path,
                "corner": "",
                "error": f"{path}: {type(err).__name__}: {err}",
                "file_bytes": size,
            }
        ]
    common = {
        "path": path,
        "duration_s": summary["duration_s"],
        "sample_rate_hz": summary.get("sample_rate_hz"),
        "observer_method": summary.get("observer_method"),
        "time": summary.get("time"),
        "unfinished": "; ".join(summary["unfinished"]) or None,
        "file_bytes": size,
    }
    if not summary["corners"]:
        why = (
            "cut short before its first sample (unfinished)"
            if summary["unfinished"]
            else "no corner of the gateway in it (no /observer/<corner> channel, no frames "
            "of a corner's DBC messages): a recording of something else?"
        )
        return [{**common, "corner": "", "error": f"{path}: {why}"}]
    rows = []
    for corner, c in summary["corners"].items():
        counters = summary["counters"].get(corner, {})
        lat = c["latency_us"]
        frames = summary["frames"]
        malformed = summary.get("malformed")
        row = {
            **common,
            "corner": corner,
            "error": None,
            "samples": c["samples"],
            **{
                f"share_{s}": c["status_share"].get(s, 0.0) if c["status_share"] else None
                for s in STATUSES
            },
            "rejected_frames": (counters["bad_crc"] + counters["repeated"]) if counters else None,
            "lost_frames": counters.get("lost"),
            "bridged_samples": counters.get("bridged"),
            "stale_events": counters.get("stale_events"),
            "send_errors": counters.get("send_errors"),
            "gaps": c["gaps"]["count"],
            "longest_gap_s": c["gaps"]["longest_s"],
            "latency_p50_us": lat.get("median"),
            "latency_p99_us": lat.get("p99"),
            "latency_max_us": lat.get("max"),
            "force_nrmse": c.get("force_nrmse"),
            "frames_rx": sum(
                n for k, n in frames.items() if k.startswith("rx ") and k.endswith(f"_{corner}")
            ),
            "frames_tx": sum(
                n for k, n in frames.items() if k.startswith("tx ") and k.endswith(f"_{corner}")
            ),
            "malformed_frames": None
            if malformed is None
            else sum(n for k, n in malformed.items() if k.endswith(f"_{corner}")),
        }
        row.update(_final_columns(last.get(corner, {})))
        rows.append(row)
    return rows


# --- many recordings -------------------------------------------------------------------


def find_recordings(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given, directories searched recursively for :data:`RECORDING_SUFFIXES`;
    absolute, each once, sorted."""
    found: set[Path] = set()
    for p in map(Path, paths):
        if p.is_dir():
            found.update(
                f
                for f in p.rglob("*")
                if f.is_file()
                and f.suffix.lower() in RECORDING_SUFFIXES
                and not f.name.startswith(".")
            )
        elif p.exists():
            found.add(p)
        else:
            raise FleetError(f"{p}: no such file or directory")
    if not found:
        raise FleetError(
            "no recordings ("
            + ", ".join(RECORDING_SUFFIXES)
            + ") under "
            + ", ".join(map(str, paths))
        )
    return sorted({f.resolve() for f in found})  # one row set per file, however named


@dataclass
class FleetResult:
    """The table and how it was made."""

    rows: list[Row]
    recordings: int
    engine: str  #: "in-process", "LocalCluster(N)" or the scheduler address
    workers: int
    elapsed_s: float  #: from the first task submitted to the last result
    bytes_read: int = 0  #: the recordings' bytes, read by the workers where they lie
    bytes_sent: int = 0  #: task arguments, serialized (client → scheduler → worker)
    bytes_returned: int = 0  #: results, serialized (worker → scheduler → client)
    notes: list[str] = field(default_factory=list)

    @property
    def columns(self) -> list[str]:
        extra = sorted({k for r in self.rows for k in r} - set(COLUMNS))
        return [*COLUMNS, *extra]

    @property
    def errors(self) -> list[Row]:
        return [r for r in self.rows if r.get("error")]


def _sorted(rows: list[Row]) -> list[Row]:
    return sorted(rows, key=lambda r: (r["path"], r.get("corner") or ""))


def _accounting(
    result: FleetResult, paths: Sequence[str], results: list[list[Row]], batch: Batch = 1
) -> None:
    result.bytes_read = sum(r[0].get("file_bytes") or 0 for r in results if r)
    result.bytes_sent = task_bytes(review_path, paths, batch=batch)
    result.bytes_returned = sum(len(pickle.dumps(r)) for r in results)


def _task_failed(path: str, err: BaseException) -> list[Row]:
    return [
        {"path": path, "corner": "", "error": f"{path}: task failed: {type(err).__name__}: {err}"}
    ]


def review_on(
    eng: Engine, recordings: Sequence[Path], *, batch: Batch | None = None
) -> FleetResult:
    """Every recording on ``eng``: paths go out, rows come back; ``batch`` recordings a task,
    by default (None) :func:`size_batches` (in this process: one at a time)."""
    paths = [str(p) for p in recordings]
    workers = eng.workers
    if batch is None:
        batch = 1
        if eng.client is not None:
            sizes = []
            for p in recordings:
                try:
                    sizes.append(p.stat().st_size)
                except OSError:
                    sizes.append(0)  # the task says why
            batch = size_batches(sizes, workers)
    t0 = time.perf_counter()
    results = eng.map(
        review_path, paths, batch=batch, failed=_task_failed, desc="fleet", unit="rec"
    )
    res = FleetResult(
        _sorted([r for rows in results for r in rows]),
        len(paths),
        eng.name,
        workers,
        time.perf_counter() - t0,
        notes=list(eng.notes),
    )
    _accounting(res, paths, results, batch)
    return res


def review_serial(recordings: Sequence[Path]) -> FleetResult:
    """Every recording in this process, one after the other."""
    return review_on(Engine(None, "in-process"), recordings)


def review_on_client(
    client: Any, recordings: Sequence[Path], engine: str, batch: Batch | None = None
) -> FleetResult:
    """Every recording on ``client``'s cluster (see :func:`review_on`)."""
    return review_on(Engine(client, engine), recordings, batch=batch)


def review_fleet(
    paths: Iterable[str | Path],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 10.0,
    batch: Batch | None = None,
) -> FleetResult:
    """Review every recording under ``paths`` on :func:`engine` (``workers``, ``scheduler``,
    ``connect_timeout_s`` as there), ``batch`` recordings a task (see :func:`review_on`)."""
    if workers is not None and workers < 0:
        raise FleetError(f"workers = {workers}: expected ≥ 0")
    recordings = find_recordings(paths)
    with engine(workers=workers, scheduler=scheduler, connect_timeout_s=connect_timeout_s) as eng:
        return review_on(eng, recordings, batch=batch)


# --- outputs ---------------------------------------------------------------------------


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def to_csv(result: FleetResult) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = result.columns
    w.writerow(cols)
    for r in result.rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def write_parquet(result: FleetResult, path: Path) -> Path | None:
    """``fleet.parquet`` if pyarrow is installed (temporary file + rename), else None."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = result.columns
    table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in result.rows])
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _num(rows: list[Row], key: str) -> np.ndarray:
    v = [r.get(key) for r in rows]
    return np.array([x for x in v if isinstance(x, (int, float)) and not math.isnan(x)], float)


def worst(result: FleetResult, n: int = 10) -> list[Row]:
    """The ``n`` worst rows: unreadable recordings first, then by force NRMSE, then by the
    share of samples not OK after INIT, then by latency p99 (largest first); each with a
    ``why`` naming the figure against the fleet's median."""
    ok = [r for r in result.rows if not r.get("error")]
    med = {
        k: float(np.median(a)) if len(a) else math.nan
        for k in ("force_nrmse", "latency_p99_us")
        for a in [_num(ok, k)]
    }

    def not_ok(r: Row) -> float:
        return (r.get("share_STALE") or 0.0) + (r.get("share_DEGRADED") or 0.0)

    def key(r: Row) -> tuple[float, float, float]:
        return (r.get("force_nrmse") or -1.0, not_ok(r), r.get("latency_p99_us") or -1.0)

    out = [{**r, "why": r["error"]} for r in sorted(result.errors, key=lambda r: r["path"])]
    for r in sorted(ok, key=key, reverse=True):
        why = []
        if r.get("force_nrmse") is not None:
            why.append(
                f"force NRMSE {r['force_nrmse']:.5f} (fleet median {med['force_nrmse']:.5f})"
            )
        if not_ok(r) > 0:
            why.append(f"STALE/DEGRADED {100 * not_ok(r):.1f} %")
        if r.get("latency_p99_us") is not None:
            why.append(
                f"latency p99 {r['latency_p99_us']:.0f} µs (median {med['latency_p99_us']:.0f})"
            )
        out.append({**r, "why": "; ".join(why)})
    return out[:n]


WORST_COLUMNS = (
    "path",
    "corner",
    "why",
    "force_nrmse",
    "latency_p99_us",
    "share_OK",
    "rejected_frames",
    "lost_frames",
    "error",
)


def worst_csv(rows: list[Row]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(WORST_COLUMNS)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in WORST_COLUMNS])
    return buf.getvalue()


def plot_distributions(result: FleetResult, path: Path) -> Path:
    """Histograms over the fleet: force NRMSE, latency p50/p99, status shares, rejected and
    lost frames, duration, accelerometer gaps (series in one panel share their bins)."""
    from gateway.util.plotting import _pyplot, save_figure

    plt = _pyplot()
    ok = [r for r in result.rows if not r.get("error")]
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    panels = (
        ("force NRMSE", (("force_nrmse", "force NRMSE", "tab:blue", 1.0),)),
        (
            "processing latency (µs)",
            (
                ("latency_p50_us", "p50", "tab:green", 1.0),
                ("latency_p99_us", "p99", "tab:red", 1.0),
            ),
        ),
        (
            "status share (% of samples)",
            tuple(
                (f"share_{s}", s, c, 100.0)
                for s, c in zip(
                    STATUSES, ("tab:gray", "tab:green", "tab:orange", "tab:red"), strict=True
                )
            ),
        ),
        (
            "frames per recording",
            (
                ("rejected_frames", "rejected", "tab:purple", 1.0),
                ("lost_frames", "lost", "tab:orange", 1.0),
            ),
        ),
        ("duration (s)", (("duration_s", "duration", "tab:brown", 1.0),)),
        ("accelerometer gaps per recording", (("gaps", "gaps", "tab:cyan", 1.0),)),
    )
    for ax, (xlabel, series) in zip(axes.ravel(), panels, strict=True):
        data = [(label, color, scale * _num(ok, key)) for key, label, color, scale in series]
        present = [d for d in data if len(d[2])]
        data = [d for d in present if len(series) == 1 or np.any(d[2] != 0)]
        if data:
            allv = np.concatenate([d[2] for d in data])
            lo, hi = float(allv.min()), float(allv.max())
            if hi - lo < 1e-12 * max(1.0, abs(hi)):
                lo, hi = lo - 0.5, hi + 0.5
            bins = np.linspace(lo, hi, min(40, max(6, len(allv) // 3)) + 1)
            for label, color, v in data:
                ax.hist(
                    v,
                    bins=bins,
                    color=color,
                    alpha=0.6,
                    label=f"{label} (median {np.median(v):.4g})",
                )
            ax.legend(fontsize=8)
        else:
            what = " and ".join(d[0] for d in present)
            ax.text(
                0.5,
                0.5,
                f"{what}: 0 in every row" if present else "not in these recordings",
                ha="center",
                transform=ax.transAxes,
            )
        ax.set_xlabel(xlabel)
        ax.set_ylabel("rows")
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"{result.recordings} recordings: {len(ok)} corner rows, {len(result.errors)} unreadable"
    )
    fig.tight_layout()
    return save_figure(fig, path)


def write_outputs(result: FleetResult, out: Path, *, n_worst: int = 10) -> dict[str, str]:
    """``fleet.csv`` (+ ``fleet.parquet``), ``worst.csv`` and ``fleet.png`` in ``out``."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        written = {"csv": str(atomic_write_text(out / "fleet.csv", to_csv(result)))}
        pq = write_parquet(result, out / "fleet.parquet")
        if pq is not None:
            written["parquet"] = str(pq)
        written["worst"] = str(
            atomic_write_text(out / "worst.csv", worst_csv(worst(result, n_worst)))
        )
    except OSError as err:
        raise FleetError(f"{out}: cannot write: {err.strerror or err}") from None
    if missing("matplotlib") is None:  # without it no figure (the CLI says so beforehand)
        try:
            written["plot"] = str(plot_distributions(result, out / "fleet.png"))
        except DamperGatewayError as err:
            print(f"warning: no plot: {err}", file=sys.stderr)
    return written


def summary(result: FleetResult, written: dict[str, str], n_worst: int = 10) -> dict[str, Any]:
    """What ``--json`` prints."""
    ok = [r for r in result.rows if not r.get("error")]

    def stats(key: str) -> dict[str, float] | None:
        a = _num(ok, key)
        return (
            {
                "median": float(np.median(a)),
                "p90": float(np.percentile(a, 90)),
                "max": float(a.max()),
            }
            if len(a)
            else None
        )

    return {
        "recordings": result.recordings,
        "rows": len(result.rows),
        "unreadable": len(result.errors),
        "engine": result.engine,
        "workers": result.workers,
        "elapsed_s": result.elapsed_s,
        "recordings_per_s": result.recordings / result.elapsed_s if result.elapsed_s else None,
        "bytes_read": result.bytes_read,
        "bytes_sent": result.bytes_sent,
        "bytes_returned": result.bytes_returned,
        "force_nrmse": stats("force_nrmse"),
        "latency_p99_us": stats("latency_p99_us"),
        "worst": [{k: r.get(k) for k in ("path", "corner", "why")} for r in worst(result, n_worst)],
        "outputs": written,
        "notes": result.notes,
    }

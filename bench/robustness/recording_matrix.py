"""A matrix of recordings as users meet them, through the commands as a user runs them.

    python bench/robustness/recording_matrix.py [--kills N] [--seed S] [--keep DIR]

Makes real recordings (lockstep runs recorded by the real writer: one corner, the four-corner
FD bench, one sample, two runs of the daemon in one directory, runs killed with SIGKILL of
the whole process group at random moments), files of other programs (a valid MCAP with
unknown channels, an empty MCAP), damaged files (empty, text, the magic alone, cut inside the
header, an attachment, a chunk, the summary) and runs ``review``, ``replay``, ``export``,
``recover`` and ``fleet`` on each in a child process. Each case has the exit status the
README documents and, where it applies, a check of the result: a killed run's file read as it is by
``mcap.reader.make_reader``, a recovered file opened by
``mcap.reader.make_reader`` with its index and every message counted, nothing that was
readable before recovery lost, an export read back by python-can, the fleet's rows equal to
``review --json`` of each file. Prints one line a case (case, exit status, expected, the
first line of stderr, PASS/FAIL) and the count; exit status 0 when every case passes.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
from mcap.reader import make_reader
from mcap.writer import Writer

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "gateway"]

MAKE = """
import dataclasses, sys
from pathlib import Path
from gateway.config import Config, load_config
from gateway.sim import run_lockstep
from gateway.sim import load_scenario
kind, out, duration, seed = sys.argv[1], Path(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
if kind == "fd":
    sc = load_scenario("vehicle-iso-c").with_overrides(duration_s=duration, seed=seed)
    config = dataclasses.replace(
        load_config(Path(sys.argv[5])), stale_after_s=1.0, record_dir=out
    )
else:
    sc = load_scenario("iso-c").with_overrides(duration_s=duration, seed=seed)
    config = Config(stale_after_s=1.0, record_dir=out)
run_lockstep(sc, config)
"""


def make(kind: str, out: Path, duration: float, seed: int = 1) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-c", MAKE, kind, str(out), str(duration), str(seed)]
    if kind == "fd":
        argv.append(str(ROOT / "configs" / "vehicle-fd.toml"))
    subprocess.run(argv, check=True, capture_output=True, cwd=ROOT)
    return sorted(out.glob("*.mcap"))


def make_killed(out: Path, after_s: float, seed: int) -> list[Path]:
    """A lockstep run recording, its process group (the loop and the writer) killed with
    SIGKILL ``after_s`` seconds after its first frames were on disk (the header and the
    attachments come first; on a loaded machine the loop takes a while to start)."""
    out.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-c", MAKE, "iso", str(out), "4", str(seed)]
    p = subprocess.Popen(argv, cwd=ROOT, start_new_session=True, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120

    def size() -> int:
        return sum(f.stat().st_size for f in out.glob("*.mcap"))

    while not size() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.01)  # the plant is simulated first; the recording starts after
    header = size()
    while size() <= header and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.01)
    time.sleep(after_s)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    return sorted(out.glob("*.mcap"))


def foreign(path: Path, messages: int) -> Path:
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros1", "another program")
        sid = w.register_schema("foo/Bar", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/imu", "json", sid)
        for k in range(messages):
            w.add_message(cid, log_time=k * 10**6, publish_time=k * 10**6, data=b'{"a": 1}')
        w.finish()
    return path


@dataclass
class Case:
    name: str
    argv: list[str]
    expect: int
    check: Callable[[subprocess.CompletedProcess], str | None] | None = None
    rc: int = -1
    first_err: str = ""
    failure: str | None = None
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def run_case(case: Case) -> Case:
    t = time.monotonic()
    p = subprocess.run([*CLI, *case.argv], capture_output=True, text=True, cwd=ROOT)
    case.seconds = time.monotonic() - t
    case.rc = p.returncode
    lines = [ln for ln in p.stderr.splitlines() if " INFO " not in ln and ln.strip()]
    case.first_err = lines[0] if lines else ""
    if "Traceback" in p.stderr:
        case.failure = "traceback"
    elif p.returncode != case.expect:
        case.failure = f"exit {p.returncode}, expected {case.expect}"
    elif case.check is not None:
        try:
            case.failure = case.check(p)
        except Exception as err:  # a check that cannot run is a failure of the case
            case.failure = f"check: {type(err).__name__}: {err}"
    return case


def indexed_messages(path: Path) -> int:
    """Messages through the index; the summary's count must agree."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise ValueError(f"{path}: no summary")
        n = sum(1 for _ in reader.iter_messages())
    if n != summary.statistics.message_count:
        raise ValueError(f"{path}: {n} messages read, statistics say {summary.statistics}")
    return n


def frames_of(paths: list[Path]) -> list[tuple]:
    from gateway.recording.reader import read_recordings

    return [(f.t, f.id, f.data) for f in read_recordings(paths).frames]


def recovered_check(src: Path, out: Path) -> Callable[[subprocess.CompletedProcess], str | None]:
    def check(_: subprocess.CompletedProcess) -> str | None:
        indexed_messages(out)
        before, after = frames_of([src]), frames_of([out])
        if after[: len(before)] != before:
            return f"recovered frames are not a continuation of the {len(before)} read before"
        return None

    return check


def library_check(src: Path) -> Callable[[subprocess.CompletedProcess], str | None]:
    """A cut recording read as it is by the mcap library's own reader, as a user would."""

    def check(_: subprocess.CompletedProcess) -> str | None:
        with open(src, "rb") as fh:
            n = sum(1 for _ in make_reader(fh).iter_messages())
        return None if n else "make_reader(f).iter_messages() reads no message"

    return check


def export_check(out: Path, n: int) -> Callable[[subprocess.CompletedProcess], str | None]:
    """Every frame read back by python-can, CAN FD frames with their flags."""

    def check(_: subprocess.CompletedProcess) -> str | None:
        msgs = list(can.LogReader(out))
        if len(msgs) != n:
            return f"{len(msgs)} frames read back, {n} recorded"
        lost = [m for m in msgs if len(m.data) > 8 and not (m.is_fd and m.bitrate_switch)]
        return f"{len(lost)} CAN FD frames read back without FD/BRS" if lost else None

    return check


def fleet_check(
    out: Path, files: list[Path]
) -> Callable[[subprocess.CompletedProcess], str | None]:
    """Each good recording's rows equal ``review --json`` of that file alone."""

    def check(_: subprocess.CompletedProcess) -> str | None:
        with open(out / "fleet.csv", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        by = {(r["path"], r["corner"]): r for r in rows}
        for f in files:
            p = subprocess.run([*CLI, "review", str(f), "--json"], capture_output=True, text=True)
            s = json.loads(p.stdout)
            for corner, c in s["corners"].items():
                r = by.get((str(f), corner))
                if r is None:
                    return f"{f} {corner}: no row"
                pairs = [
                    ("samples", c["samples"]),
                    ("duration_s", s["duration_s"]),
                    ("force_nrmse", c.get("force_nrmse")),
                    ("latency_p99_us", c["latency_us"].get("p99")),
                    ("gaps", c["gaps"]["count"]),
                ]
                for key, want in pairs:
                    got = float(r[key]) if r[key] else None
                    if (got is None) != (want is None) or (
                        want is not None and abs(got - want) > 1e-9 * max(1.0, abs(want))
                    ):
                        return f"{f.name} {corner} {key}: fleet {got}, review {want}"
        return None

    return check


@dataclass
class Made:
    """The recordings made and the files made of them, under ``d``."""

    d: Path
    good: Path
    fd: Path
    tiny: Path
    two: list[Path]
    killed: list[tuple[float, Path]]
    made_s: float
    bad: Path = Path()
    cuts: dict[str, bytes] = field(default_factory=dict)
    other: Path = Path()
    other_empty: Path = Path()
    out: Path = Path()


def make_all(d: Path, kills: int, rnd: random.Random) -> Made:
    """The real recordings: one corner, the FD bench, one sample, two runs in one directory,
    ``kills`` runs killed at random moments."""
    t0 = time.monotonic()
    good = make("iso", d / "good", 1.5)[0]
    fd = make("fd", d / "fd", 1.0)[0]
    tiny = make("iso", d / "tiny", 0.001)[0]
    make("iso", d / "two", 1.0, seed=2)
    two = make("iso", d / "two", 0.8, seed=3)
    killed = []
    for k in range(kills):
        after = rnd.uniform(0.0, 3.0)
        files = make_killed(d / f"killed-{k}", after, seed=10 + k)
        if files:
            killed.append((after, files[-1]))
    return Made(d, good, fd, tiny, two, killed, time.monotonic() - t0)


def make_damaged(m: Made) -> None:
    """The damaged files (bad/), the other programs' files, the output directory (out/)."""
    m.bad = m.d / "bad"
    m.bad.mkdir(exist_ok=True)
    data = m.good.read_bytes()
    with open(m.good, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    att = max(summary.attachment_indexes, key=lambda a: a.length)
    chunk = summary.chunk_indexes[1]
    m.cuts = {
        "empty.mcap": b"",
        "text.mcap": b"these are notes, not a recording\n" * 4,
        "magic.mcap": data[:8],
        "cut-header.mcap": data[:20],
        "cut-attachment.mcap": data[: att.offset + att.length // 2],
        "cut-chunk.mcap": data[: chunk.chunk_start_offset + chunk.chunk_length // 2],
        "cut-summary.mcap": data[:-40],
    }
    for name, b in m.cuts.items():
        (m.bad / name).write_bytes(b)
    m.other = foreign(m.d / "foreign.mcap", 100)
    m.other_empty = foreign(m.d / "foreign-empty.mcap", 0)
    m.out = m.d / "out"
    if m.out.exists():
        shutil.rmtree(m.out)
    m.out.mkdir()


def readable_cases(m: Made) -> list[Case]:
    """review and replay of the readable files, export to every format."""
    good, fd, two, out = m.good, m.fd, m.two, m.out
    n_good = len(frames_of([good]))
    cases: list[Case] = []
    for f, expect_review, expect_replay in [
        (good, 0, 0),
        (fd, 0, 0),
        (m.tiny, 0, 0),
        (m.other, 0, 3),
        (m.other_empty, 0, 3),
    ]:
        cases += [
            Case(
                f"review {f.parent.name}/{f.name[:24]}", ["review", str(f), "--json"], expect_review
            ),
            Case(f"replay {f.parent.name}/{f.name[:24]}", ["replay", str(f)], expect_replay),
        ]
    cases += [
        Case("review two runs", ["review", *map(str, two), "--json"], 0),
        Case("replay two runs", ["replay", *map(str, two)], 0),
        Case("export two runs .asc", ["export", *map(str, two), "-o", str(out / "two.asc")], 0),
    ]
    for ext in (".log", ".asc", ".blf", ".csv", ".trc", ".log.gz"):
        target = out / f"good{ext}"
        cases.append(
            Case(
                f"export {ext}",
                ["export", str(good), "-o", str(target)],
                0,
                export_check(target, n_good),
            )
        )
        cases.append(Case(f"review {ext} export", ["review", str(target), "--json"], 0))
    n_fd = len(frames_of([fd]))
    for ext, want in ((".log", 0), (".blf", 0), (".asc", 0), (".trc", 2), (".csv", 2), (".db", 2)):
        target = out / f"fd{ext}"
        check = export_check(target, n_fd) if want == 0 else None
        cases.append(Case(f"export FD {ext}", ["export", str(fd), "-o", str(target)], want, check))
    return cases


def damaged_cases(m: Made) -> list[Case]:
    """review and recover of the damaged and the killed files; paths the commands refuse."""
    d, good, bad, out = m.d, m.good, m.bad, m.out
    cases: list[Case] = []
    for name in m.cuts:
        f = bad / name
        damaged = name in ("empty.mcap", "text.mcap", "magic.mcap", "cut-header.mcap")
        cases.append(Case(f"review {name}", ["review", str(f)], 2 if damaged else 0))
        target = out / f"rec-{name}"
        cases.append(
            Case(
                f"recover {name}",
                ["recover", str(f), "-o", str(target)],
                2 if damaged else 0,
                None if damaged else recovered_check(f, target),
            )
        )
    for after, f in m.killed:
        target = out / f"rec-killed-{after:.2f}.mcap"
        cases.append(
            Case(f"review killed at {after:.2f} s", ["review", str(f)], 0, library_check(f))
        )
        cases.append(
            Case(
                f"recover killed at {after:.2f} s",
                ["recover", str(f), "-o", str(target)],
                0,
                recovered_check(f, target),
            )
        )
        cases.append(Case(f"replay killed at {after:.2f} s", ["replay", str(f)], 0))
    fifo = out / "fifo"
    os.mkfifo(fifo)
    cases += [
        Case("recover -o input", ["recover", str(good), "-o", str(good)], 2),
        Case("recover -o missing dir", ["recover", str(good), "-o", str(out / "no" / "x.mcap")], 2),
        Case("recover -o FIFO", ["recover", str(bad / "cut-chunk.mcap"), "-o", str(fifo)], 2),
        Case("recover -o -", ["recover", str(bad / "cut-chunk.mcap"), "-o", "-"], 2),
        Case("recover a directory", ["recover", str(d / "good")], 2),
        Case("export -o FIFO", ["export", str(good), "-o", str(fifo)], 2),
        Case("export unknown format", ["export", str(good), "-o", str(out / "x.xyz")], 2),
        Case("review a directory", ["review", str(d / "good")], 2),
        Case("review missing file", ["review", str(d / "nope.mcap")], 2),
    ]
    return cases


def fleet_cases(m: Made) -> list[Case]:
    """The fleet over everything: good, corrupt, empty, unrelated files, a loop of links."""
    d, good, tiny, two, fd, bad, other, out = (
        m.d,
        m.good,
        m.tiny,
        m.two,
        m.fd,
        m.bad,
        m.other,
        m.out,
    )
    fleet_in = d / "fleet-in"
    if fleet_in.exists():
        shutil.rmtree(fleet_in)
    (fleet_in / "sub" / "deeper").mkdir(parents=True)
    for f in (good, tiny, *two):
        shutil.copy(f, fleet_in / f.name)
    shutil.copy(fd, fleet_in / "sub" / "deeper" / "fd.mcap")
    for name in m.cuts:
        shutil.copy(bad / name, fleet_in / "sub" / name)
    shutil.copy(other, fleet_in / other.name)
    (fleet_in / "notes.txt").write_text("not a recording")
    (fleet_in / "sub" / "loop").symlink_to("..")
    (fleet_in / "dangling.mcap").symlink_to(d / "nowhere.mcap")
    fleet_good = [fleet_in / f.name for f in (good, tiny, *two)] + [fleet_in / "sub/deeper/fd.mcap"]
    return [
        Case(
            "fleet mixed directory",
            ["fleet", str(fleet_in), "--out", str(out / "fleet"), "--workers", "0"],
            3,
            fleet_check(out / "fleet", fleet_good),
        ),
        Case(
            "fleet good only",
            ["fleet", *map(str, fleet_good), "--out", str(out / "fleet-good"), "--workers", "0"],
            0,
            fleet_check(out / "fleet-good", fleet_good),
        ),
        Case(
            "fleet nothing found", ["fleet", str(d / "bad" / "none"), "--out", str(out / "f0")], 2
        ),
    ]


def run_all(cases: list[Case], made_s: float, d: Path) -> int:
    """Run the cases, one line each as it ends, and the count; the number failed."""
    failed = 0
    width = max(len(c.name) for c in cases)
    print(f"{len(cases)} cases on recordings made in {made_s:.1f} s under {d}")
    for c in cases:
        run_case(c)
        failed += c.failure is not None
        verdict = "PASS" if c.failure is None else f"FAIL ({c.failure})"
        print(f"{c.name:<{width}}  exit {c.rc} (want {c.expect})  {verdict}  | {c.first_err[:110]}")
    print(f"{len(cases) - failed} of {len(cases)} cases pass")
    return failed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=4, help="runs killed with SIGKILL")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", metavar="DIR", help="make the files here and keep them")
    args = ap.parse_args()
    rnd = random.Random(args.seed)
    d = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="recording-matrix-"))
    d.mkdir(parents=True, exist_ok=True)
    m = make_all(d, args.kills, rnd)
    make_damaged(m)
    cases = [*readable_cases(m), *damaged_cases(m), *fleet_cases(m)]
    failed = run_all(cases, m.made_s, d)
    if not args.keep:
        shutil.rmtree(d, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

"""What an input file is, from its first bytes (and name): a CSV of samples for
``estimate``, or a recording (MCAP, a python-can trace) for ``review``/``replay``/``export``,
so that a file given to the wrong command is told which one reads it."""

from __future__ import annotations

import re
from pathlib import Path

#: the MCAP file magic (its specification: 0x89, "MCAP", the major version "0", CR LF)
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: the first bytes of binary traces python-can reads: BLF, ASAM MDF, SQLite
BINARY_TRACES = {b"LOGG": "BLF", b"MDF     ": "MF4", b"SQLite format 3\0": "SQLite"}
#: python-can's CSV trace header
CAN_CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
#: the endings of the traces python-can reads (``.csv`` aside: the samples' ending too)
TRACE_SUFFIXES = (".asc", ".blf", ".log", ".trc", ".mf4", ".db")
#: a candump -L line: ``(1.000000) can0 123#1122``
_CANDUMP = re.compile(rb"\(\s*\d+(?:\.\d*)?\)\s+\S+\s+[0-9A-Fa-f]{1,8}#")
#: what reads a recording, for the message of a command that does not
RECORDING_COMMANDS = (
    "use `damper-gateway review` (its summary and plot), `replay` (the observer over it "
    "again) or `export` (its frames in another format)"
)
#: what reads a CSV of samples
SAMPLES_COMMAND = "use `damper-gateway estimate FILE -o OUT.csv`"
#: the columns that make a CSV one of samples
SAMPLE_MARK = "time_s"


def recording_kind(head: bytes, name: str | Path | None = None) -> str | None:
    """``"an MCAP recording"``, ``"a CAN trace (…)"``, or None, from the file's first bytes;
    with ``name``, a file ending as a python-can trace does (``.log``, ``.asc``, … also
    gzipped) is one too."""
    if head.startswith(MCAP_MAGIC):
        return "an MCAP recording"
    for magic, kind in BINARY_TRACES.items():
        if head.startswith(magic):
            return f"a CAN trace ({kind})"
    first = head.lstrip(b"\xef\xbb\xbf \t\r\n").split(b"\n", 1)[0]
    if _CANDUMP.match(first):
        return "a CAN trace (candump log)"
    if first.startswith((b"date ", b"base hex", b"base dec")):
        return "a CAN trace (ASC)"
    if first.startswith(b";$FILEVERSION"):
        return "a CAN trace (TRC)"
    if first.strip().startswith(CAN_CSV_HEADER.encode()):
        return "a CAN trace (python-can CSV)"
    if name is not None:
        suffixes = [s.lower() for s in Path(name).suffixes]
        if suffixes[-1:] == [".gz"]:
            suffixes.pop()
        if suffixes[-1:] == [".mcap"]:
            return "an MCAP recording"
        if suffixes and suffixes[-1] in TRACE_SUFFIXES:
            return f"a CAN trace ({suffixes[-1]})"
    return None


def not_samples(source: str, kind: str) -> str:
    """The message for ``estimate`` given a recording."""
    return f"{source}: this is {kind}, not a CSV of samples: {RECORDING_COMMANDS}"


def samples_not_trace(source: str, header: str) -> str | None:
    """For ``review`` given a ``.csv``: the message when it is not python-can's CSV trace
    (a CSV of samples: which command reads it), else None."""
    if header.strip().startswith(CAN_CSV_HEADER):
        return None
    if SAMPLE_MARK in [c.strip() for c in re.split(r"[,;\t]", header)]:
        return f"{source}: this is a CSV of samples, not a recording: {SAMPLES_COMMAND}"
    return (
        f"{source}: not python-can's CSV trace (its header: {CAN_CSV_HEADER}); "
        f"a CSV of samples (time_s, …): {SAMPLES_COMMAND}"
    )

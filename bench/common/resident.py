"""A child's own resident high-water mark, wall and CPU time.

``ru_maxrss`` of a child that ``subprocess`` started is not the child's alone: Linux keeps
the high-water mark across ``execve``, and before the exec the child is the benchmark's own
image (forked, or borrowed by ``vfork``), so every child "uses" at least what the benchmark
held when it spawned it (measured: a parent of 300 MB gives ``python -c pass`` 311 MB).
:func:`run_measured` starts the command from a fresh, small launcher interpreter (about
10 MB) that forks and execs it: the launcher's ``wait4`` then reports the child's figure.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

_LAUNCHER = r"""
import json, os, sys, time
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    os.execv(sys.argv[2], sys.argv[2:])
_, status, usage = os.wait4(pid, 0)
with open(sys.argv[1], "w") as fh:
    json.dump({"wall_s": time.perf_counter() - t0, "cpu_s": usage.ru_utime + usage.ru_stime,
               "resident_mb": usage.ru_maxrss / 1024.0,
               "returncode": os.waitstatus_to_exitcode(status)}, fh)
"""


def run_measured(argv: list[str], **popen: object) -> dict[str, float]:
    """Run ``argv`` (an executable path first); its wall and CPU seconds (user + system, all
    threads), resident high-water mark (MB), return code, and standard error."""
    with tempfile.TemporaryDirectory(prefix="bench-rss-") as tmp:
        result = Path(tmp) / "usage.json"
        proc = subprocess.run(
            [sys.executable, "-c", _LAUNCHER, str(result), *argv],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            check=False,
            **popen,  # type: ignore[arg-type]
        )
        usage = json.loads(result.read_text())
    usage["stderr"] = proc.stderr.decode(errors="replace")
    return usage

"""The daemon's start-up: process start → READY, and its resident memory then.

    python bench/performance/startup.py [--kernels reference,numba,aot] [--corners FL,FR,RL,RR]
                                        [--repeat 3] [--observer FILE] [--baseline TREE]

Starts ``python -m gateway run`` on python-can's virtual bus as systemd would start the
unit (``Type=notify``: ``NOTIFY_SOCKET`` names an AF_UNIX datagram socket the bench
listens on), and times from the process's start (just before ``Popen``) to the
``READY=1`` datagram, which the daemon sends once the bus is open and the observers are
initialised. At READY it reads the process's resident memory (``VmRSS``, its anonymous
part ``RssAnon``: what the process allocated, the rest being mapped files such as shared
libraries, and the high-water mark ``VmHWM``) from ``/proc/<pid>/status`` and the CPU time
it has used (``/proc/<pid>/stat``: what the start costs whatever the machine's load, which
the wall time to READY is not), then stops it with SIGTERM.

For each kernel (``DAMPER_GATEWAY_KERNEL``: ``reference``, the numpy reference; ``numba``,
the compiled kernel by numba's JIT, where numba is installed; ``aot``, the same compiled
ahead of time, which the unit runs, where numba and a C compiler can build it):

*first start*: every cache the daemon can use is empty: the compiled bytecode
(``PYTHONPYCACHEPREFIX`` pointed at a new directory, written there even where the
environment says ``PYTHONDONTWRITEBYTECODE``, as an installed package has its bytecode
compiled at install) and a compiled kernel's cache (``NUMBA_CACHE_DIR``, where the unit's
``CacheDirectory=`` puts it); with numba this start compiles the kernel and the loop's
compiled path. *first start after compile* (numba): the same empty caches, then
``damper-gateway compile`` (what an install does; its own time is shown beside it), then
the daemon's first start; for ``aot`` the same after ``damper-gateway compile --aot`` into
``DAMPER_GATEWAY_AOT_DIR`` (it has no start without its module). *later starts*: the first
start's directories again, now filled (the median of ``--repeat`` starts).

``--baseline TREE``: the same starts, interleaved, of another source tree's daemon
(``PYTHONPATH=TREE``, e.g. an unpacked previous release), and the ratios of CPU time
to READY (this tree / the baseline): on a loaded machine the ratios are what count.
Goals: ≤ 2 s to READY and ≤ 120 MB resident.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

GOAL_S = 2.0
GOAL_MB = 120.0
KERNELS = ("reference", "numba", "aot")


class Start(NamedTuple):
    ready_s: float  #: wall time to READY
    cpu_s: float  #: CPU time to READY
    rss_mb: float  #: VmRSS at READY
    anon_mb: float  #: RssAnon at READY
    hwm_mb: float  #: VmHWM at READY


def _status_kb(pid: int, key: str) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1])
    return float("nan")


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _env(cache: Path, kernel: str, tree: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.update(
        DAMPER_GATEWAY_KERNEL=kernel,
        PYTHONPYCACHEPREFIX=str(cache / "pycache"),
        NUMBA_CACHE_DIR=str(cache / "numba"),
        DAMPER_GATEWAY_AOT_DIR=str(cache / "aot"),
    )
    if tree:
        env["PYTHONPATH"] = os.pathsep.join([tree, *filter(None, [env.get("PYTHONPATH")])])
    return env


def compile_once(cache: Path, kernel: str, tree: str | None) -> tuple[float, float] | None:
    """``damper-gateway compile`` into ``cache`` (``--aot`` for that kernel): (wall s, CPU s
    of the child); None where the tree has no such command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    extra = ["--aot", "--out", str(cache / "aot")] if kernel == "aot" else []
    done = subprocess.run(
        [sys.executable, "-m", "gateway", "compile", *extra],
        env=_env(cache, kernel, tree),
        cwd=cache,  # not this tree's directory, which ``-m`` would put first on the path
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    if done.returncode != 0:
        return None
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return time.perf_counter() - t0, cpu


def start_once(
    cache: Path,
    corners: str,
    observer: str | None,
    kernel: str = "reference",
    tree: str | None = None,
    timeout_s: float = 120.0,
) -> Start:
    """One start of the daemon with its caches in ``cache``, measured at READY."""
    sock_path = cache / f"notify-{time.monotonic_ns()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.1)
    env = {**_env(cache, kernel, tree), "NOTIFY_SOCKET": str(sock_path)}
    cmd = [sys.executable, "-m", "gateway", "run", "--corners", corners]
    cmd += ["--interface", "virtual", "--channel", f"bench-startup-{os.getpid()}"]
    if observer:
        cmd += ["--observer", observer]
    ready = cpu = math.nan
    mb = [math.nan] * 3
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, env=env, cwd=cache, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        while True:
            try:
                data = sock.recv(4096).decode()
            except TimeoutError:
                if proc.poll() is not None:
                    break  # it exited before READY: its error below
                if time.perf_counter() - t0 > timeout_s:
                    raise SystemExit(f"error: no READY=1 within {timeout_s:g} s") from None
                continue
            if "READY=1" in data.split("\n"):
                ready = time.perf_counter() - t0
                break
        if proc.poll() is None:
            cpu = _cpu_s(proc.pid)
            mb = [_status_kb(proc.pid, key) / 1024 for key in ("VmRSS", "RssAnon", "VmHWM")]
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        sock.close()
        sock_path.unlink(missing_ok=True)
    if proc.returncode not in (0, -signal.SIGTERM) or math.isnan(ready):
        raise SystemExit(f"error: the daemon exited with {proc.returncode}: {err.decode()[-500:]}")
    return Start(ready, cpu, *mb)


def _median(starts: list[Start]) -> Start:
    return Start(*(statistics.median(s[i] for s in starts) for i in range(len(Start._fields))))


def measure(
    kernel: str, tree: str | None, args: argparse.Namespace
) -> dict[str, tuple[Start, str]]:
    """The kernel's cases: name → (the start, a note)."""
    out: dict[str, tuple[Start, str]] = {}
    if kernel == "aot":
        with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
            cache = Path(tmp)
            took = compile_once(cache, kernel, tree)
            if took is None:
                return out
            out["first start after compile"] = (
                start_once(cache, args.corners, args.observer, kernel, tree),
                f"`damper-gateway compile --aot` before it: {took[0]:.1f} s, {took[1]:.1f} s CPU",
            )
            warm = [
                start_once(cache, args.corners, args.observer, kernel, tree)
                for _ in range(args.repeat)
            ]
        out[f"later starts (median of {args.repeat})"] = (_median(warm), "")
        return out
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        cache = Path(tmp)
        out["first start (no caches)"] = (
            start_once(cache, args.corners, args.observer, kernel, tree),
            "compiles the kernel" if kernel == "numba" else "",
        )
        warm = [
            start_once(cache, args.corners, args.observer, kernel, tree) for _ in range(args.repeat)
        ]
    if kernel == "numba":
        with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
            cache = Path(tmp)
            took = compile_once(cache, kernel, tree)
            if took is not None:
                out["first start after compile"] = (
                    start_once(cache, args.corners, args.observer, kernel, tree),
                    f"`damper-gateway compile` before it: {took[0]:.1f} s, {took[1]:.1f} s CPU",
                )
    out[f"later starts (median of {args.repeat})"] = (_median(warm), "")
    return out


def _numba_installed(tree: str | None) -> bool:
    env = _env(Path(tempfile.gettempdir()), "numba", tree)
    probe = "import importlib.util, sys; sys.exit(importlib.util.find_spec('numba') is None)"
    return subprocess.run([sys.executable, "-c", probe], env=env, cwd="/").returncode == 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--kernels", default=",".join(KERNELS), help="which, comma-separated (default: all)"
    )
    ap.add_argument("--corners", default="FL,FR,RL,RR")
    ap.add_argument("--repeat", type=int, default=3, help="later starts (median)")
    ap.add_argument("--observer", help="observer file (default: the shipped one)")
    ap.add_argument("--baseline", metavar="TREE", help="another source tree to compare with")
    args = ap.parse_args()
    if args.observer:  # the daemon runs in a directory of its own
        args.observer = os.path.abspath(args.observer)
    kernels = [k.strip() for k in args.kernels.split(",") if k.strip()]
    if bad := [k for k in kernels if k not in KERNELS]:
        ap.error(f"--kernels: {', '.join(bad)}: expected some of {', '.join(KERNELS)}")
    if not _numba_installed(None):
        for k in ("numba", "aot"):
            if k in kernels:
                print(f"numba is not installed (the 'fast' extra): the {k} kernel is left out")
                kernels.remove(k)
    trees: list[tuple[str, str | None]] = [("this tree", None)]
    if args.baseline:
        trees.append(("baseline", os.path.abspath(args.baseline)))
    results: dict[tuple[str, str], dict[str, tuple[Start, str]]] = {}
    for kernel in kernels:  # the trees interleaved, kernel by kernel
        for label, tree in trees:
            results[kernel, label] = measure(kernel, tree, args)
    print(f"python -m gateway run --corners {args.corners}, virtual bus, Type=notify")
    head = f"{'':20s} {'':26s} {'to READY s':>10s} {'CPU s':>6s} {'VmRSS MB':>9s}"
    print(f"{head} {'anon MB':>8s} {'VmHWM MB':>9s}")
    for kernel in kernels:
        for label, _ in trees:
            name = kernel if label == "this tree" else f"{kernel} ({label})"
            for case, (r, note) in results[kernel, label].items():
                print(
                    f"{name:20s} {case:26s} {r.ready_s:10.2f} {r.cpu_s:6.2f} "
                    f"{r.rss_mb:9.1f} {r.anon_mb:8.1f} {r.hwm_mb:9.1f}"
                    + (f"  {note}" if note else "")
                )
                name = ""
    print(f"goals: ≤ {GOAL_S:g} s to READY, ≤ {GOAL_MB:g} MB resident (VmHWM)")
    for kernel in kernels:
        for case, (r, _) in results[kernel, "this tree"].items():
            s_ok, mb_ok = r.ready_s <= GOAL_S, r.hwm_mb <= GOAL_MB
            print(
                f"  {kernel:10s} {case:26s} {r.ready_s:5.2f} s {'met' if s_ok else 'NOT met':7s}"
                f" {r.hwm_mb:6.1f} MB {'met' if mb_ok else 'NOT met'}"
            )
        if args.baseline:
            ours, base = results[kernel, "this tree"], results[kernel, "baseline"]
            ratios = ", ".join(
                f"{case.split(' (')[0]} {ours[case][0].cpu_s / base[case][0].cpu_s:.2f}"
                for case in ours
                if case in base
            )
            if ratios:
                print(f"  {kernel:10s} CPU to READY, this tree / baseline: {ratios}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

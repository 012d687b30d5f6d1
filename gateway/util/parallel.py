"""The parallel map: :meth:`Engine.map` runs a function over items in tasks of a batch of
consecutive items each, on a ``dask.distributed`` cluster (a local one or a scheduler's) or
in this process, results in the order of the items; :func:`engine` says where, for the time
of a ``with`` block. The fleet review and ``analyze``'s random plants run on it.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import pickle
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from gateway.errors import DamperGatewayError
from gateway.util.deps import install_hint

#: how to scale out, in the help (the same on every machine; the errors say it for this one)
SCALE_OUT = "install the 'fleet' extra (dask.distributed)"


class EngineError(DamperGatewayError, ValueError):
    """The parallel map cannot start: bad workers or batch, no scheduler, no dask."""


def have_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


T = TypeVar("T")
R = TypeVar("R")


#: items a task: one number for every task, or each task's in turn
Batch = int | Sequence[int]
#: what a task of :func:`size_batches` reads at least, when it can (the fleet review's
#: ``batch=None``): a 2 s
#: recording (750 kB) takes ≈ 150 ms to review, the scheduler and client ≈ 5 ms a task
BATCH_BYTES = 1_000_000


def _spans(n: int, batch: Batch) -> list[tuple[int, int]]:
    """The ``(start, stop)`` of each task's items."""
    if isinstance(batch, int):
        if batch < 1:
            raise EngineError(f"batch = {batch}: expected ≥ 1")
        return [(i, min(i + batch, n)) for i in range(0, n, batch)]
    if any(b < 1 for b in batch) or sum(batch) != n:
        raise EngineError(f"batch sizes {list(batch)}: expected ≥ 1 each, {n} in all")
    ends = list(itertools.accumulate(batch))
    return list(zip([0, *ends[:-1]], ends, strict=True))


def size_batches(sizes: Sequence[int], workers: int, target_bytes: int = BATCH_BYTES) -> list[int]:
    """Consecutive recordings to a task until it reads ``target_bytes``, at most as many as
    leave every worker four tasks (so that a slow one does not hold the end)."""
    most = max(1, len(sizes) // (4 * max(1, workers)))
    out: list[int] = []
    count = got = 0
    for size in sizes:
        count, got = count + 1, got + size
        if got >= target_bytes or count >= most:
            out.append(count)
            count = got = 0
    if count:
        out.append(count)
    return out


def _run_batch(fn: Callable[..., R], items: Sequence[Any], common: tuple[Any, ...]) -> list[R]:
    """One task: ``fn(item, *common)`` for each item of a batch, in order."""
    return [fn(item, *common) for item in items]


def task_bytes(fn: Callable[..., Any], items: Sequence[Any], *common: Any, batch: Batch = 1) -> int:
    """The serialized size of the tasks :meth:`Engine.map` submits for these arguments."""
    return sum(
        len(pickle.dumps((_run_batch, fn, items[a:b], common)))
        for a, b in _spans(len(items), batch)
    )


@dataclass
class Engine:
    """Where tasks run: a ``distributed.Client`` (a local cluster or a scheduler's), or this
    process (``client`` None)."""

    client: Any
    name: str  #: "in-process", "LocalCluster(N)" or the scheduler address
    notes: list[str] = field(default_factory=list)

    @property
    def workers(self) -> int:
        if self.client is None:
            return 1
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def map(
        self,
        fn: Callable[..., R],
        items: Sequence[T],
        *common: Any,
        batch: Batch = 1,
        failed: Callable[[T, BaseException], R] | None = None,
        desc: str = "",
        unit: str = "it",
    ) -> list[R]:
        """``[fn(item, *common) for item in items]``, in the order of ``items``.

        On a cluster each task runs ``fn`` over ``batch`` consecutive items (or over
        ``batch[k]`` items, task ``k``); ``common`` goes to
        every worker once (scattered, broadcast). A task that fails as a task (its worker
        lost, ``fn`` raising) gives ``failed(item, error)`` for each of its items, or raises
        when ``failed`` is None. The progress bar counts items.
        """
        from gateway.util.progress import progress

        spans = _spans(len(items), batch)
        out: list[Any] = [None] * len(items)
        with progress(total=len(items), desc=desc, unit=unit) as bar:
            if self.client is None:
                for i, item in enumerate(items):
                    out[i] = fn(item, *common)
                    bar.update(1)
                return out
            from distributed import as_completed

            shared = tuple(self.client.scatter(c, broadcast=True, hash=False) for c in common)
            futures = [
                self.client.submit(_run_batch, fn, items[a:b], shared, pure=False) for a, b in spans
            ]
            span = {f.key: ab for f, ab in zip(futures, spans, strict=True)}
            for fut in as_completed(futures):
                a, b = span[fut.key]
                try:
                    out[a:b] = fut.result()
                except Exception as err:
                    if failed is None:
                        raise
                    out[a:b] = [failed(item, err) for item in items[a:b]]
                fut.release()
                bar.update(b - a)
        return out


@contextlib.contextmanager
def engine(
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 10.0,
) -> Iterator[Engine]:
    """Where :meth:`Engine.map` runs, for the time of the ``with`` block.

    ``scheduler``: the address of a running dask scheduler (``tcp://HOST:PORT``), waiting up
    to ``connect_timeout_s`` for it and for one of its workers; else a ``LocalCluster`` of
    ``workers`` processes (default: the machine's cores), one thread each; ``workers=0``,
    or dask missing, this process (with a note saying how to scale out).
    """
    if workers is not None and workers < 0:
        raise EngineError(f"workers = {workers}: expected ≥ 0")
    if scheduler is None and workers == 0:
        yield Engine(None, "in-process")
        return
    if not have_dask():
        if scheduler is not None:
            raise EngineError(f"--scheduler needs dask.distributed: {install_hint('fleet')}")
        yield Engine(
            None,
            "in-process",
            [f"dask is not installed: ran in one process; to scale out: {install_hint('fleet')}"],
        )
        return
    from distributed import Client

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as err:
            raise EngineError(f"cannot reach the dask scheduler at {scheduler}: {err}") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=connect_timeout_s)
            except TimeoutError:
                raise EngineError(
                    f"the dask scheduler at {scheduler} has no worker "
                    f"(waited {connect_timeout_s:g} s)"
                ) from None
            yield Engine(client, scheduler)
        return
    n = workers or os.cpu_count() or 1
    with local_client(n) as client:
        yield Engine(client, f"LocalCluster({n})")


#: dask settings of the local cluster: its scheduler, nannies and workers wake less often
#: when idle (event-loop tick, system and memory monitors; no statistical profiler), which
#: measured on 2 workers takes their idle CPU from 3 to 7 % of a core to 1.4 %
LOCAL_CLUSTER_CONFIG = {
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.enabled": False,
}


@contextlib.contextmanager
def local_client(workers: int) -> Iterator[Any]:
    """A ``distributed.Client`` on a ``LocalCluster`` of ``workers`` single-threaded worker
    processes (no dashboard, dask's own log quiet, :data:`LOCAL_CLUSTER_CONFIG`), shut down
    on exit."""
    import dask
    from distributed import Client, LocalCluster

    with (
        dask.config.set(LOCAL_CLUSTER_CONFIG),
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client

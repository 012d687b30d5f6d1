"""Progress of long work: a tqdm bar on a terminal, nothing in pipes, logs or under systemd.

>>> for chunk in progress(chunks, total=n, desc="estimate", unit="rows"):   # doctest: +SKIP
...     ...
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any, NoReturn, TypeVar, overload

from tqdm import tqdm

T = TypeVar("T")


def enabled() -> bool:
    """A bar only when stderr is a terminal and not under journald or CI."""
    if os.environ.get("JOURNAL_STREAM") or os.environ.get("CI"):
        return False
    return sys.stderr.isatty()


@overload
def progress(
    iterable: Iterable[T],
    *,
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    **kwargs: Any,
) -> tqdm[T]: ...


@overload
def progress(
    iterable: None = None,
    *,
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    **kwargs: Any,
) -> tqdm[NoReturn]: ...


def progress(
    iterable: Iterable[T] | None = None,
    *,
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    **kwargs: Any,
) -> tqdm[T] | tqdm[NoReturn]:
    """A :class:`tqdm.tqdm` that draws on stderr only on a terminal (``disable`` otherwise).

    Use it as an iterable wrapper or, without ``iterable``, as a bar to ``update(n)``;
    it is closed on exit from a ``with`` block or at the end of the iteration.
    """
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        disable=not enabled(),
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
        **kwargs,
    )


def iterate(iterable: Iterable[T], **kwargs: Any) -> Iterator[T]:
    """``progress`` as a plain iterator, closing the bar at the end."""
    with progress(iterable, **kwargs) as bar:
        yield from bar

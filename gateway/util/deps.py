"""Optional libraries: checked before a command starts work, with an install command that
works from where damper-gateway was installed (a checkout, a wheel file, a package index).

:func:`require` imports the modules a command needs and raises :class:`DependencyError`
(one ``error:`` line, exit 2) naming the missing package and :func:`install_hint`'s command.
"""

from __future__ import annotations

import functools
import importlib
import json
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

from gateway.errors import DependencyError

DISTRIBUTION = "damper-gateway"

#: the package ``pip`` installs for a module, where the names differ
PACKAGE = {"foxglove": "foxglove-sdk", "distributed": "dask[distributed]"}


@dataclass(frozen=True)
class Origin:
    """Where this damper-gateway came from: a source tree (``editable`` or not), a local
    wheel or sdist file, or (neither) a package index."""

    tree: Path | None = None
    editable: bool = False
    archive: Path | None = None


def _pyproject_tree(root: Path) -> Path | None:
    """``root`` when it holds this project's ``pyproject.toml`` (a checkout)."""
    try:
        text = (root / "pyproject.toml").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    return root if f'name = "{DISTRIBUTION}"' in text else None


@functools.cache
def origin() -> Origin:
    """Where the running package comes from (:func:`origin_of` its directory and pip's
    ``direct_url.json``)."""
    try:
        from importlib.metadata import PackageNotFoundError, distribution

        direct = distribution(DISTRIBUTION).read_text("direct_url.json")
        info = json.loads(direct) if direct else {}
    except (PackageNotFoundError, ValueError, OSError):
        info = {}
    return origin_of(Path(__file__).resolve().parents[1], info)


def origin_of(package: Path, direct_url: dict[str, Any]) -> Origin:
    """The checkout ``package`` (the ``gateway/`` directory) is imported from, beside its
    ``pyproject.toml``; else what pip recorded in ``direct_url.json`` (PEP 610: a local
    directory, editable or not, or a local archive); else a package index."""
    here = _pyproject_tree(package.parent)
    url = urlparse(str(direct_url.get("url", "")))
    local = Path(unquote(url.path)) if url.scheme == "file" else None
    dir_info = direct_url.get("dir_info")
    if here is not None:  # run from the tree itself (editable, or on PYTHONPATH)
        editable = isinstance(dir_info, dict) and bool(dir_info.get("editable"))
        return Origin(tree=here, editable=editable or local is None)
    if isinstance(dir_info, dict) and local is not None and local.is_dir():
        return Origin(tree=local, editable=bool(dir_info.get("editable")))
    if "archive_info" in direct_url and local is not None and local.is_file():
        return Origin(archive=local)
    return Origin()


def install_hint(extra: str, where: Origin | None = None) -> str:
    """The command that adds ``extra`` to this installation (``where``: :func:`origin`): in
    a checkout ``cd TREE && pip install '.[extra]'`` (``-e`` when it is installed editable),
    from a local wheel ``pip install 'WHEEL[extra]'``, else
    ``pip install 'damper-gateway[extra]'``."""
    where = where or origin()
    if where.tree is not None:
        flag = "-e " if where.editable else ""
        return f"cd {shlex.quote(str(where.tree))} && pip install {flag}'.[{extra}]'"
    if where.archive is not None:
        return f"pip install {shlex.quote(f'{where.archive}[{extra}]')}"
    return f"pip install '{DISTRIBUTION}[{extra}]'"


def missing(*modules: str) -> str | None:
    """The first of ``modules`` that cannot be imported (its pip package's name), or None."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            return PACKAGE.get(name.split(".")[0], name.split(".")[0])
    return None


def require(what: str, extra: str, *modules: str) -> None:
    """Before any work: :class:`DependencyError` unless every one of ``modules`` imports;
    ``what`` (e.g. ``"demo"``, ``"--plot"``) is what needs them, ``extra`` the extra that
    installs them."""
    package = missing(*modules)
    if package is not None:
        raise DependencyError(
            f"{what} needs the {package} package (the '{extra}' extra): {install_hint(extra)}"
        )

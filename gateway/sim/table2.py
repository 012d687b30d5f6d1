"""The Table 2 box of plant parameters around a nominal plant: its vertices, uniform
draws, and the [plant] table of a scenario file that picks the true plant in it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from gateway.errors import ConfigError
from gateway.model import UNCERTAINTY, Parameters
from gateway.sim.values import check_keys, read_number

#: Table 2's parameters in the order of a vertex's signs and index bits.
TABLE2_ORDER = tuple(UNCERTAINTY)
TABLE2_VERTICES = 2 ** len(TABLE2_ORDER)


def table2_box(nominal: Parameters) -> dict[str, tuple[float, float]]:
    """The Table 2 box around ``nominal``: each parameter's (lower, upper) bound."""
    return {
        n: (getattr(nominal, n) * (1 - r), getattr(nominal, n) * (1 + r))
        for n, r in UNCERTAINTY.items()
    }


def vertex_signs(index: int) -> tuple[int, ...]:
    """Signs (−1/+1) of vertex ``index``: the order of ``itertools.product((-1, 1), repeat=10)``,
    so bit ``9 − i`` of the index set puts parameter ``TABLE2_ORDER[i]`` at its upper bound."""
    if not 0 <= index < TABLE2_VERTICES:
        raise ValueError(f"vertex index {index}: expected 0 … {TABLE2_VERTICES - 1}")
    nb = len(TABLE2_ORDER)
    return tuple(1 if index >> (nb - 1 - i) & 1 else -1 for i in range(nb))


def table2_vertex(nominal: Parameters, vertex: int | str) -> Parameters:
    """The plant at a vertex of the Table 2 box: an index 0 … 1023 or a string of ten
    signs ``+``/``-`` in the order of :data:`TABLE2_ORDER`."""
    if isinstance(vertex, str):
        if len(vertex) != len(TABLE2_ORDER) or set(vertex) - {"+", "-"}:
            raise ValueError(
                f"vertex {vertex!r}: expected {len(TABLE2_ORDER)} signs + or - "
                f"({' '.join(TABLE2_ORDER)})"
            )
        signs = tuple(1 if c == "+" else -1 for c in vertex)
    else:
        signs = vertex_signs(vertex)
    return nominal.replace(
        **{
            n: getattr(nominal, n) * (1 + s * UNCERTAINTY[n])
            for n, s in zip(TABLE2_ORDER, signs, strict=True)
        }
    )


def table2_draw(nominal: Parameters, rng: np.random.Generator | int) -> Parameters:
    """A plant drawn uniformly in the Table 2 box around ``nominal`` (seed or generator)."""
    rng = np.random.default_rng(rng) if isinstance(rng, int) else rng
    return nominal.replace(
        **{n: getattr(nominal, n) * (1 + rng.uniform(-r, r)) for n, r in UNCERTAINTY.items()}
    )


def plant_from_table(source: str, t: Mapping[str, Any], base: Parameters) -> tuple[Parameters, str]:
    """Resolve [plant] (vertex, draw or relative) into the true parameters."""
    check_keys(source, "plant.", t, {"vertex", "draw", "relative"})
    if len(t) > 1:
        raise ConfigError(
            f"{source}: [plant] takes one of vertex, draw, relative (found {', '.join(sorted(t))})"
        )
    if "vertex" in t:
        v = t["vertex"]
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            raise ConfigError(
                f"{source}: plant.vertex = {v!r}: expected an index 0 … "
                f"{TABLE2_VERTICES - 1} or {len(TABLE2_ORDER)} signs + or -"
            )
        try:
            p = table2_vertex(base, v)
        except ValueError as err:
            raise ConfigError(f"{source}: plant.{err}") from None
        signs = v if isinstance(v, str) else "".join("+" if s > 0 else "-" for s in vertex_signs(v))
        return p, f"vertex {signs}"
    if "draw" in t:
        d = t["draw"]
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ConfigError(f"{source}: plant.draw = {d!r}: expected a seed (an integer >= 0)")
        return table2_draw(base, d), f"draw {d}"
    if "relative" in t:
        r = t["relative"]
        if not isinstance(r, dict) or not r:
            raise ConfigError(f"{source}: plant.relative must be a table of parameter = change")
        unknown = sorted(set(r) - set(TABLE2_ORDER))
        if unknown:
            raise ConfigError(
                f"{source}: unknown parameter plant.relative.{unknown[0]} "
                f"(expected one of {', '.join(TABLE2_ORDER)})"
            )
        ch = {
            n: getattr(base, n)
            * (1 + read_number(source, f"plant.relative.{n}", v, lo=-1, strict_lo=True))
            for n, v in r.items()
        }
        note = "relative " + " ".join(f"{n} {100 * v:+g} %" for n, v in r.items())
        return base.replace(**ch), note
    return base, ""

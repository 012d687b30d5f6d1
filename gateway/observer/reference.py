"""The numpy reference: the kernel's arithmetic on :class:`~gateway.observer.layout.Stacked`
matrices, dense and readable; the compiled paths (``gateway.observer.loops``) agree with it
to rounding."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from gateway.observer.layout import Stacked, nstates


def _ref_predicted(P: Stacked, S: np.ndarray) -> None:
    """ŷ = C x̂⁻ of every member and max |x̂⁻| (∞ when not finite), from x̂⁻."""
    n = nstates(S)
    xp = S[:, :n]
    S[:, 2 * n + 3 : 2 * n + 5] = np.matmul(P.C, xp[:, :, None])[:, :, 0]
    with np.errstate(invalid="ignore"):
        m = float(np.abs(xp).max())
    S[0, 2 * n + 5] = m if m == m else math.inf


def ref_step(
    P: Stacked, S: np.ndarray, gain: np.ndarray, a: float, b: float, u: float, sel: int
) -> float:
    """One corrected step of every member (``gain`` (0, n, 2): the designed M; (1 | K, n, 2):
    that gain); returns F̂ of member ``sel``."""
    n = nstates(S)
    xp = S[:, :n]
    y = np.array((a, b))
    nu = y - S[:, 2 * n + 3 : 2 * n + 5]
    g = P.M if gain.shape[0] == 0 else gain
    x = xp + np.matmul(g, nu[:, :, None])[:, :, 0]
    phi = u * np.tanh(np.einsum("kj,kj->k", P.Gam, x))
    S[:, :n] = np.matmul(P.F, x[:, :, None])[:, :, 0] + P.G @ y + P.B * phi[:, None]
    S[:, n : 2 * n] = x
    S[:, 2 * n : 2 * n + 2] = nu
    w = P.w
    q = nu[:, 0] * (w[:, 0] * nu[:, 0] + w[:, 1] * nu[:, 1]) + w[:, 2] * nu[:, 1] ** 2
    S[:, 2 * n + 2] += P.alpha_nis * (q - S[:, 2 * n + 2])
    S[0, 2 * n + 6] += P.alpha_exc * (a * a + b * b - S[0, 2 * n + 6])
    _ref_predicted(P, S)
    return float(P.H[sel] @ x[sel])


def ref_skip(P: Stacked, S: np.ndarray, u: float) -> None:
    """A sample without measurement: x̂ = x̂⁻, x̂⁻ ← F x̂ + G C x̂ + B_Φ u tanh(Γ x̂)."""
    n = nstates(S)
    x = S[:, :n].copy()
    y_hat = S[:, 2 * n + 3 : 2 * n + 5, None].copy()
    phi = u * np.tanh(np.einsum("kj,kj->k", P.Gam, x))
    S[:, :n] = (
        np.matmul(P.F, x[:, :, None])[:, :, 0] + np.matmul(P.G, y_hat)[:, :, 0] + P.B * phi[:, None]
    )
    S[:, n : 2 * n] = x
    _ref_predicted(P, S)


def ref_refresh(P: Stacked, S: np.ndarray) -> None:
    """ŷ and the bound from x̂⁻ as it is (after a reset or a restore)."""
    _ref_predicted(P, S)


def ref_output(P: Stacked, S: np.ndarray, sel: int) -> float:
    n = nstates(S)
    return float(P.H[sel] @ S[sel, n : 2 * n])


def ref_run(
    P: Stacked,
    S: np.ndarray,
    gain: np.ndarray,
    accel: np.ndarray,
    duty: np.ndarray,
    sel: int,
    force: np.ndarray,
    states: np.ndarray,
) -> None:
    """:func:`ref_step` over rows; row t of ``force``/``states``: member ``sel`` after it."""
    n = nstates(S)
    for t in range(len(duty)):
        force[t] = ref_step(P, S, gain, accel[t, 0], accel[t, 1], duty[t], sel)
        states[t] = S[sel, n : 2 * n]


REFERENCE = SimpleNamespace(
    name="reference",
    pack=lambda stacked: stacked,
    step=ref_step,
    skip=ref_skip,
    output=ref_output,
    refresh=ref_refresh,
    run=ref_run,
)

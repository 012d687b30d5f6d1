"""The observer's arithmetic on one state layout: a compiled kernel and a numpy reference.

Every observer runs as a bank of K gains (a single gain is a bank of one), each member k
stepping the predict–correct form of ``gateway.observer.core``::

    νₖ = y − C x̂⁻        x̂ = x̂⁻ + M νₖ        F̂ = H x̂
    x̂⁻ ← F x̂ + G y + B_Φ u tanh(Γ x̂)         NIS ← NIS + α (νᵀ S⁻¹ ν − NIS)

State: one float64 array ``S`` of shape (K, 2n + 7), a row per member::

    columns 0 … n−1      x̂⁻ (the prediction for the next sample)
    columns n … 2n−1     x̂  (the estimate after the last sample)
    columns 2n, 2n+1     ν  (the innovation of the last step)
    column  2n+2         NIS, exponentially averaged
    columns 2n+3, 2n+4   ŷ = C x̂⁻, the measurement predicted for the next sample
    column  2n+5         row 0: max |x̂⁻| over every member (∞ if one is not finite)
    column  2n+6         row 0: the measured acceleration power, exponentially averaged

Every function that moves x̂⁻ (``step``, ``skip``, ``refresh``) leaves ŷ and the bound with
it, so the plausibility check before a step (ν it would take) and the divergence check after
it are reads, not calls; the next step takes ν = y − ŷ from there, bit for bit the same.

Parameters: each path's ``pack`` takes the members' matrices stacked once (:func:`stack`):
:class:`Stacked` views (K, …) for the numpy reference (dense, the readable one); for the
compiled path (:func:`compiled`, numba) :func:`pack`, each member's nonzero columns of F
by blocks of the rows it drives and the nonzeros of the rest, in one flat float64 array
(the pattern found from the matrices; the bank's members are padded to one state vector
and mostly zeros). Every path exposes the same functions on the same
``S``: ``step``, ``skip``, ``refresh``, ``output``, ``run``; every path is deterministic
(the same inputs give the same bits, run after run), and the paths agree to rounding. The
compiled loops over the dense matrices (:func:`compiled_dense`, ``select("numba-dense")``)
stay as the yardstick: for finite values the packed path gives their bits exactly. Both
compiled paths take tanh from exp/expm1 (:func:`_jit_tanh`, within 1e-15 of it).

numba is optional (the ``fast`` extra). Its cache goes to ``NUMBA_CACHE_DIR``; when that is
unset and systemd gave the unit a ``CacheDirectory=`` (``CACHE_DIRECTORY``), there. A
process that may not map executable memory (systemd's ``MemoryDenyWriteExecute=yes``)
cannot JIT: :func:`compiled` then raises :class:`KernelUnavailableError`. The same functions
compiled ahead of time (:func:`aot`, ``gateway.observer.aot``: ``damper-gateway compile --aot``) are
a plain extension module that needs neither numba nor executable memory of its own.
``"auto"`` takes that module when it was built from these sources on this machine, else
numba's JIT where it can run, else the reference.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from gateway.errors import DamperGatewayError

log = logging.getLogger("gateway.kernel")  # the name it has always logged under

#: Kernel names :func:`select` takes (also from the environment variable ``KERNEL_ENV``).
KERNELS = ("auto", "aot", "numba", "reference")
KERNEL_ENV = "DAMPER_GATEWAY_KERNEL"
#: The compiled loops over the dense matrices, which :func:`select` also takes: the
#: benchmark's and the tests' yardstick for the packed path (not a choice to run on).
DENSE = "numba-dense"
#: Rows of ``S`` after the 2n state rows.
EXTRA_ROWS = 7


class KernelUnavailableError(DamperGatewayError, RuntimeError):
    """The compiled kernel cannot run here (numba missing, or no executable memory)."""


def rows(n: int) -> int:
    """Values per member in the state array of an observer with n states."""
    return 2 * n + EXTRA_ROWS


def nstates(S: np.ndarray) -> int:
    return (S.shape[1] - EXTRA_ROWS) // 2


class Stacked(NamedTuple):
    """The members' matrices stacked (K, …): the reference path's parameters."""

    F: np.ndarray  #: (K, n, n)
    G: np.ndarray  #: (K, n, 2)
    M: np.ndarray  #: (K, n, 2)
    C: np.ndarray  #: (K, 2, n)
    B: np.ndarray  #: (K, n)
    Gam: np.ndarray  #: (K, n)
    H: np.ndarray  #: (K, n)
    w: np.ndarray  #: (K, 3): S⁻¹₀₀, 2 S⁻¹₀₁, S⁻¹₁₁
    alpha_nis: float
    alpha_exc: float


def stack(
    members: Sequence[dict[str, np.ndarray]],
    S_inv: Sequence[np.ndarray],
    alpha_nis: float,
    alpha_exc: float,
) -> Stacked:
    """Stack the members' runtime matrices (``F G B_phi M C Gamma H``) and NIS weights."""

    def st(key: str) -> np.ndarray:
        return np.ascontiguousarray(np.stack([np.asarray(m[key], dtype=float) for m in members]))

    Si = np.stack([np.asarray(s, dtype=float) for s in S_inv])
    w = np.ascontiguousarray(np.stack([Si[:, 0, 0], 2.0 * Si[:, 0, 1], Si[:, 1, 1]], axis=1))
    return Stacked(
        st("F"),
        st("G"),
        st("M"),
        st("C"),
        np.ascontiguousarray(st("B_phi")[:, :, 0]),
        np.ascontiguousarray(st("Gamma")[:, 0, :]),
        np.ascontiguousarray(st("H")[:, 0, :]),
        w,
        float(alpha_nis),
        float(alpha_exc),
    )


def flatten(p: Stacked) -> np.ndarray:
    """The dense compiled loops' parameters in one flat array, member by member:
    ``[α_NIS, α_exc]`` then for each member ``F (n×n), G (n×2), M (n×2), C (2×n), B (n),
    Γ (n), H (n), w (3)`` (row-major), ``stride(n)`` values each."""
    K = p.F.shape[0]
    per = np.concatenate([a.reshape(K, -1) for a in (p.F, p.G, p.M, p.C, p.B, p.Gam, p.H, p.w)], 1)
    return np.ascontiguousarray(np.concatenate([[p.alpha_nis, p.alpha_exc], per.ravel()]))


def stride(n: int) -> int:
    """Parameters per member in :func:`flatten`'s array."""
    return n * n + 9 * n + 3


def yhat_column(n: int) -> int:
    """The first of the two columns of ŷ = C x̂⁻."""
    return 2 * n + 3


def bound_column(n: int) -> int:
    """The column of row 0 that holds max |x̂⁻| over every member."""
    return 2 * n + 5


def power_column(n: int) -> int:
    """The column of row 0 that holds the averaged acceleration power."""
    return 2 * n + 6


def new_state(K: int, x0: np.ndarray) -> np.ndarray:
    S = np.zeros((K, rows(len(x0))))
    reset_state(S, x0)
    return S


def reset_state(S: np.ndarray, x0: np.ndarray) -> None:
    """x̂⁻ = x̂ = x0 for every member, ν = 0, NIS = 2 (its expectation), power 0."""
    n = len(x0)
    S[...] = 0.0
    S[:, :n] = x0
    S[:, n : 2 * n] = x0
    S[:, 2 * n + 2] = 2.0


# -- the numpy reference ------------------------------------------------------------------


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


# -- the compiled path ---------------------------------------------------------------------
# Plain Python loops, member by member, compiled by numba (never run uncompiled: that is
# what the reference is for).
#
# The members' matrices are sparse (a bank pads every member to the largest state vector,
# and F, C, B_Φ, Γ, H of the quarter car are mostly zeros), so :func:`pack` keeps of F only
# its columns that are not zero (the ideal sensor's members use 8 of 16, the first-order
# ones 10, the second-order ones 12) and only the rows something drives (F, G or B_Φ),
# in blocks of 16 or 8 rows, filled up with rows nothing drives (they come out +0.0, as
# they should) and the rows left over one at a time; of Γ, C, H only their nonzeros; M
# whole, by columns. A block sums its rows over F's columns in registers (x̂⁻ᵢ += Fᵢⱼ x̂ⱼ,
# j rising), vectors of its rows where LLVM's SLP vectorizer packs them (:func:`jit`'s
# ``slp``). One flat float64 array P; a slot marked (u) holds a uint64 (the same 8 bytes,
# read through ``P.view(np.uint64)``): a position in P or a column of S. Unsigned, because
# numba checks every signed index for a negative value (which counts from the end), and
# those checks cost more than the arithmetic they guard::
#
#     P[0], P[1]          α_NIS, α_exc
#     P[2 + k]      (u)   o: where member k's block starts
#     o + 0 … 2           w: S⁻¹₀₀, 2 S⁻¹₀₁, S⁻¹₁₁
#     o + 3         (u)   the number of F's blocks of 16 rows
#     o + 4         (u)   1 when G is not zero (else G₀, G₁ are left out below)
#     o + 5 … 9     (u)   where its sections start: Γ, C row 0, C row 1, H, F
#     o + 10 …            M₀, M₁ (M's columns, n each)
#     Γ, C, H       (u)   count; then ((u) the column of S, vⱼ) for each nonzero
#                         (Γ and H: x̂ⱼ, n + j; C: x̂⁻ⱼ, j)
#     F section     (u)   c: F's columns that are not zero, the number of blocks of 8
#                         rows, the number of rows left over; (u) n + j for each column
#                   then  each block of r = 16, then 8 rows: (u) its r rows, F there (c
#                         columns of r), B_Φ (r), G₀ (r), G₁ (r); each row left over:
#                         (u) i, Fᵢ (c), B_Φᵢ, G₀ᵢ, G₁ᵢ
#
# Every sum takes its terms in the order of the dense loops; those it adds beyond them
# and those it leaves out are ±0.0·x, which, for finite values, change nothing (a sum
# that starts at +0.0 is never −0.0, and adding ±0.0 to it leaves its bits): the same
# bits as the dense loops (x̂⁻ᵢ = Σⱼ Fᵢⱼ x̂ⱼ + (G y)ᵢ + B_Φᵢ φ, each row's sum over j rising).
# Padded states stay in S: x̂ over every state (the gain may move any), x̂⁻ = +0.0 for a
# row nothing drives (as on the dense path), and the bound over every state of every
# member (the largest |x̂⁻| by its bits: a NaN's lie above ∞'s).

#: Values before a member's M in its block (w, the two counts, the five section positions).
MEMBER_HEAD = 10
#: Rows of x̂⁻ a member's F section computes together (in registers: two AVX2 vectors).
ROWS = 8
_SECTIONS = ("Gamma", "C0", "C1", "H", "F")
_ABS_BITS = np.uint64(0x7FFF_FFFF_FFFF_FFFF)  #: |x| of a double, on its bits
_INF_BITS = np.uint64(0x7FF0_0000_0000_0000)  #: the bits of +∞


def _row_blocks(F: np.ndarray, G: np.ndarray, B: np.ndarray) -> tuple[list[list[int]], list[int]]:
    """The rows of x̂⁻ a member computes in blocks of 16 or 8 (the rows something drives,
    rising, filled up with rows nothing drives, which come out +0.0 as they should), and
    the rows left over, computed one at a time."""
    driven = np.any(F != 0.0, axis=1) | np.any(G != 0.0, axis=1) | (B != 0.0)
    rows, idle = np.flatnonzero(driven).tolist(), np.flatnonzero(~driven).tolist()
    fill = -len(rows) % ROWS
    if fill <= len(idle):
        rows, tail = rows + idle[:fill], []
    else:
        whole = len(rows) - len(rows) % ROWS
        rows, tail = rows[:whole], rows[whole:]
    blocks = [rows[r : r + 2 * ROWS] for r in range(0, len(rows) - 2 * ROWS + 1, 2 * ROWS)]
    done = 2 * ROWS * len(blocks)
    blocks += [rows[r : r + ROWS] for r in range(done, len(rows), ROWS)]
    return blocks, tail


def pack(p: Stacked) -> np.ndarray:
    """The compiled path's parameters (layout above)."""
    K, n = p.F.shape[:2]
    vals: list[float] = [p.alpha_nis, p.alpha_exc, *([0.0] * K)]
    ints: dict[int, int] = {}  # the (u) slots: position → value

    def u(value: int) -> None:
        ints[len(vals)] = int(value)
        vals.append(0.0)

    def pairs(col: np.ndarray, v: np.ndarray) -> None:
        for c, x in zip(col.tolist(), v.tolist(), strict=True):
            u(c)
            vals.append(x)

    for k in range(K):
        F, G, B = p.F[k], p.G[k], p.B[k]
        o = len(vals)
        ints[2 + k] = o
        cols = np.flatnonzero(np.any(F != 0.0, axis=0))
        has_g = bool(np.any(G != 0.0))
        blocks, tail = _row_blocks(F, G, B)
        wide = sum(len(b) == 2 * ROWS for b in blocks)
        vals += p.w[k].tolist() + [0.0] * 7
        ints[o + 3], ints[o + 4] = wide, int(has_g)
        vals += p.M[k, :, 0].tolist() + p.M[k, :, 1].tolist()
        if has_g:  # B_Φ and G whole, added after F x̂ (the blocks' B_Φ are 0)
            vals += B.tolist() + G[:, 0].tolist() + G[:, 1].tolist()
        Bb = np.zeros_like(B) if has_g else B
        sec = dict.fromkeys(_SECTIONS, 0)
        for name, v, off in (
            ("Gamma", p.Gam[k], n),
            ("C0", p.C[k, 0], 0),
            ("C1", p.C[k, 1], 0),
            ("H", p.H[k], n),
        ):
            sec[name] = len(vals)
            j = np.flatnonzero(v != 0.0)
            u(len(j))
            pairs(off + j, v[j])
        sec["F"] = len(vals)
        u(len(cols))
        u(len(blocks) - wide)
        u(len(tail))
        for c in cols.tolist():
            u(n + c)
        for rows in blocks:
            block = np.asarray(rows)
            for row in rows:
                u(row)
            vals += F[np.ix_(block, cols)].T.ravel().tolist() + Bb[block].tolist()
        for row in tail:
            u(row)
            vals += [*F[row, cols].tolist(), Bb[row]]
        for s, name in enumerate(_SECTIONS):
            ints[o + 5 + s] = sec[name]
    P = np.asarray(vals, dtype=float)
    U = P.view(np.uint64)
    for pos, value in ints.items():
        U[pos] = value
    return P


def nonzeros(P: np.ndarray, K: int, n: int) -> dict[str, tuple[int, int]]:
    """What :func:`pack` kept of each matrix over the K members of n states: (its nonzeros,
    the values stored)."""
    U = P.view(np.uint64)
    out = dict.fromkeys(("F", "G", "B_phi", "Gamma", "C", "H", "M"), (0, 0))

    def add(name: str, v: np.ndarray) -> None:
        nz, stored = out[name]
        out[name] = (nz + int(np.count_nonzero(v)), stored + v.size)

    for k in range(K):
        o = int(U[2 + k])
        add("M", P[o + MEMBER_HEAD : o + MEMBER_HEAD + 2 * n])
        if U[o + 4]:
            add("B_phi", P[o + MEMBER_HEAD + 2 * n : o + MEMBER_HEAD + 3 * n])
            add("G", P[o + MEMBER_HEAD + 3 * n : o + MEMBER_HEAD + 5 * n])
        q = int(U[o + 9])
        c, narrow, t = int(U[q]), int(U[q + 1]), int(U[q + 2])
        q += 3 + c
        for size in [2 * ROWS] * int(U[o + 3]) + [ROWS] * narrow:
            add("F", P[q + size : q + size + c * size])
            if not U[o + 4]:
                add("B_phi", P[q + size + c * size : q + size + (c + 1) * size])
            q += size + (c + 1) * size
        for _ in range(t):
            add("F", P[q + 1 : q + 1 + c])
            if not U[o + 4]:
                add("B_phi", P[q + 1 + c : q + 2 + c])
            q += 2 + c
        for name, s in (("Gamma", 5), ("C", 6), ("C", 7), ("H", 8)):
            q = int(U[o + s])
            add(name, P[q + 2 : q + 2 + 2 * int(U[q]) : 2])
    return out


_U0, _U1, _U2, _U3, _U4 = (np.uint64(i) for i in range(5))
_U5, _U6, _U7, _U8 = (np.uint64(i) for i in range(5, 9))
_U9, _U10, _U11, _U12 = (np.uint64(i) for i in range(9, 13))
_U13, _U14, _U15, _U16 = (np.uint64(i) for i in range(13, 17))
_U_M = np.uint64(MEMBER_HEAD)


def _jit_tanh(z):
    """tanh z with z's sign: expm1(2|z|) / (expm1(2|z|) + 2) below |z| = 0.5 (no
    cancellation there), 1 − 2 / (exp(2|z|) + 1) up to 20, 1 from there (tanh rounds to 1
    from |z| ≈ 19.06); NaN gives NaN. Within a few ulp of tanh, and cheaper than libm's."""
    a = abs(z)
    if a < 0.5:
        e = math.expm1(2.0 * a)
        t = e / (e + 2.0)
    elif a < 20.0:
        t = 1.0 - 2.0 / (math.exp(2.0 * a) + 1.0)
    elif a == a:
        t = 1.0
    else:
        return z
    return math.copysign(t, z)


def _jit_dot(P, U, p, S, k):
    """Σ vⱼ S[k, cⱼ] over the sparse vector at P[p] (in the order of its entries)."""
    s = 0.0
    q = p + _U1
    for _ in range(U[p]):
        s += P[q + _U1] * S[k, U[q]]
        q += _U2
    return s


def _jit_measure(P, U, o, S, SU, k, n):
    """ŷ = C x̂⁻ of member k (its block at o); returns the bits of max |x̂⁻| over its n
    states (above ∞'s when one is NaN)."""
    S[k, 2 * n + 3] = _DOT(P, U, U[o + _U3 + _U3], S, k)
    S[k, 2 * n + 4] = _DOT(P, U, U[o + _U3 + _U3 + _U1], S, k)
    m = _U0
    for i in range(np.uint64(n)):
        v = SU[k, i] & _ABS_BITS
        m = v if v > m else m
    return m


def _jit_rows8(P, U, S, k, r, b, phi, a0, a1, a2, a3, a4, a5, a6, a7):
    """Eight rows of x̂⁻ from their sums over F's columns, x̂⁻ᵢ = Σ + B_Φᵢ φ, into the rows
    U[r …] of member k (B_Φ at P[b …])."""
    S[k, U[r]] = a0 + P[b] * phi
    S[k, U[r + _U1]] = a1 + P[b + _U1] * phi
    S[k, U[r + _U2]] = a2 + P[b + _U2] * phi
    S[k, U[r + _U3]] = a3 + P[b + _U3] * phi
    S[k, U[r + _U4]] = a4 + P[b + _U4] * phi
    S[k, U[r + _U5]] = a5 + P[b + _U5] * phi
    S[k, U[r + _U6]] = a6 + P[b + _U6] * phi
    S[k, U[r + _U7]] = a7 + P[b + _U7] * phi


def _jit_predict(P, U, o, S, SU, k, n, y0, y1, phi):
    """x̂⁻ = F x̂ + G y + B_Φ φ of member k (x̂ in S[k, n:2n]), then ŷ; returns its bound's
    bits. Sixteen or eight rows at a time, each summed over F's columns in registers
    (x̂⁻ᵢ ← x̂⁻ᵢ + Fᵢⱼ x̂ⱼ, j rising: the dense loops' row sums), B_Φ φ added there; a member
    with G ≠ 0 adds (x̂⁻ + G y) + B_Φ φ over its n rows after (its blocks' B_Φ are 0)."""
    for i in range(np.uint64(n)):
        S[k, i] = 0.0
    g = U[o + _U3 + _U1]
    q = U[o + _U3 + _U3 + _U3]
    c = U[q]
    b8 = U[q + _U1]
    t = U[q + _U2]
    cols = q + _U3
    q = cols + c
    for _ in range(U[o + _U3]):
        r = q
        q += _U16
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
        a8 = a9 = a10 = a11 = a12 = a13 = a14 = a15 = 0.0
        for j in range(c):
            xj = S[k, U[cols + j]]
            a0 += P[q] * xj
            a1 += P[q + _U1] * xj
            a2 += P[q + _U2] * xj
            a3 += P[q + _U3] * xj
            a4 += P[q + _U4] * xj
            a5 += P[q + _U5] * xj
            a6 += P[q + _U6] * xj
            a7 += P[q + _U7] * xj
            a8 += P[q + _U8] * xj
            a9 += P[q + _U9] * xj
            a10 += P[q + _U10] * xj
            a11 += P[q + _U11] * xj
            a12 += P[q + _U12] * xj
            a13 += P[q + _U13] * xj
            a14 += P[q + _U14] * xj
            a15 += P[q + _U15] * xj
            q += _U16
        _ROWS8(P, U, S, k, r, q, phi, a0, a1, a2, a3, a4, a5, a6, a7)
        _ROWS8(P, U, S, k, r + _U8, q + _U8, phi, a8, a9, a10, a11, a12, a13, a14, a15)
        q += _U16
    for _ in range(b8):
        r = q
        q += _U8
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
        for j in range(c):
            xj = S[k, U[cols + j]]
            a0 += P[q] * xj
            a1 += P[q + _U1] * xj
            a2 += P[q + _U2] * xj
            a3 += P[q + _U3] * xj
            a4 += P[q + _U4] * xj
            a5 += P[q + _U5] * xj
            a6 += P[q + _U6] * xj
            a7 += P[q + _U7] * xj
            q += _U8
        _ROWS8(P, U, S, k, r, q, phi, a0, a1, a2, a3, a4, a5, a6, a7)
        q += _U8
    for _ in range(t):
        i = U[q]
        q += _U1
        acc = 0.0
        for j in range(c):
            acc += P[q + j] * S[k, U[cols + j]]
        q += c
        S[k, i] = acc + P[q] * phi
        q += _U1
    if g:
        un = np.uint64(n)
        b = o + _U_M + un + un
        g0 = b + un
        g1 = g0 + un
        for i in range(un):
            S[k, i] = S[k, i] + (P[g0 + i] * y0 + P[g1 + i] * y1) + P[b + i] * phi
    return _MEASURE(P, U, o, S, SU, k, n)


def _jit_advance(P, S, gain, a, b, u, sel, measured, W, w):
    """One sample of every member: with a measurement (a, b) the corrected step, without
    one (``measured`` False) the skip, x̂ = x̂⁻ and y = ŷ; returns F̂ of member ``sel``. One
    body for both, so that the helpers are compiled into one function. In three passes
    over the members, each member's work independent of the next one's (so the processor
    overlaps them): x̂ and Γ x̂; φ = u tanh(Γ x̂) (in W[:, w]: S's column of ŷ₀ for a step,
    which has read it into ν and writes it after; a skip, which reads ŷ after, gives its
    own); x̂⁻, ŷ, the NIS."""
    U = P.view(np.uint64)
    SU = S.view(np.uint64)
    K = S.shape[0]
    n = (S.shape[1] - 7) // 2
    un = np.uint64(n)
    Kg = gain.shape[0]
    for k in range(K):
        o = U[2 + k]
        if not measured:
            for i in range(un):
                S[k, un + i] = S[k, i]
        else:
            n0 = a - S[k, 2 * n + 3]
            n1 = b - S[k, 2 * n + 4]
            S[k, 2 * n] = n0
            S[k, 2 * n + 1] = n1
            if Kg == 0:
                m0 = o + _U_M
                m1 = m0 + un
                for i in range(un):
                    S[k, un + i] = S[k, i] + P[m0 + i] * n0 + P[m1 + i] * n1
            else:
                g = k if Kg > 1 else 0
                for i in range(n):
                    S[k, n + i] = S[k, i] + gain[g, i, 0] * n0 + gain[g, i, 1] * n1
        W[k, w] = _DOT(P, U, U[o + _U3 + _U2], S, k)
    for k in range(K):
        W[k, w] = u * _TANH(W[k, w])
    al = P[0]
    m = _U0
    for k in range(K):
        o = U[2 + k]
        if measured:
            y0 = a
            y1 = b
        else:
            y0 = S[k, 2 * n + 3]
            y1 = S[k, 2 * n + 4]
        v = _PREDICT(P, U, o, S, SU, k, n, y0, y1, W[k, w])
        m = v if v > m else m
        if measured:
            n0 = S[k, 2 * n]
            n1 = S[k, 2 * n + 1]
            qn = n0 * (P[o] * n0 + P[o + _U1] * n1) + P[o + _U2] * n1 * n1
            S[k, 2 * n + 2] += al * (qn - S[k, 2 * n + 2])
    if measured:
        S[0, 2 * n + 6] += P[1] * (a * a + b * b - S[0, 2 * n + 6])
    SU[0, 2 * n + 5] = m if m <= _INF_BITS else _INF_BITS
    return _DOT(P, U, U[U[2 + sel] + _U_M - _U2], S, sel)


def _jit_step(P, S, gain, a, b, u, sel):
    return _ADVANCE(P, S, gain, a, b, u, sel, True, S, S.shape[1] - 4)  # φ where ŷ₀ is


def _jit_skip(P, S, u):
    _ADVANCE(P, S, np.empty((0, 1, 2)), 0.0, 0.0, u, 0, False, np.empty((S.shape[0], 1)), 0)


def _jit_refresh(P, S):
    """ŷ = C x̂⁻ of every member, and max |x̂⁻| (∞ when one is not finite)."""
    U = P.view(np.uint64)
    SU = S.view(np.uint64)
    n = (S.shape[1] - 7) // 2
    m = _U0
    for k in range(S.shape[0]):
        v = _MEASURE(P, U, U[2 + k], S, SU, k, n)
        m = v if v > m else m
    SU[0, 2 * n + 5] = m if m <= _INF_BITS else _INF_BITS


def _jit_output(P, S, sel):
    U = P.view(np.uint64)
    return _DOT(P, U, U[U[2 + sel] + _U_M - _U2], S, sel)


def _jit_run(P, S, gain, accel, duty, sel, force, states):
    n = (S.shape[1] - 7) // 2
    w = S.shape[1] - 4  # φ where ŷ₀ is, as in the step
    for t in range(duty.shape[0]):
        force[t] = _ADVANCE(P, S, gain, accel[t, 0], accel[t, 1], duty[t], sel, True, S, w)
        for j in range(n):
            states[t, j] = S[sel, n + j]


# -- the dense compiled path: the same loops over every matrix entry -----------------------
# Kept for the benchmark and the tests (the packed path against it, bit for bit), not
# selected by any observer. :func:`flatten` packs it: member k's parameters start at
# 2 + k·stride(n): F 0, G n², M n² + 2n, C n² + 4n, B n² + 6n, Γ n² + 7n, H n² + 8n,
# w n² + 9n.


def _dense_step(P, S, gain, a, b, u, sel):
    K = S.shape[0]
    n = (S.shape[1] - 7) // 2
    st = n * n + 9 * n + 3
    Kg = gain.shape[0]
    al, al_exc = P[0], P[1]
    for k in range(K):
        Sk = S[k]
        Pk = P[2 + k * st : 2 + (k + 1) * st]
        oG = n * n
        oM = oG + 2 * n
        oC = oM + 2 * n
        oB = oC + 2 * n
        oGam = oB + n
        oW = oGam + 2 * n
        n0 = a - Sk[2 * n + 3]
        n1 = b - Sk[2 * n + 4]
        Sk[2 * n] = n0
        Sk[2 * n + 1] = n1
        z = 0.0
        if Kg == 0:
            for i in range(n):
                xi = Sk[i] + Pk[oM + 2 * i] * n0 + Pk[oM + 2 * i + 1] * n1
                Sk[n + i] = xi
                z += Pk[oGam + i] * xi
        else:
            g = k if Kg > 1 else 0
            for i in range(n):
                xi = Sk[i] + gain[g, i, 0] * n0 + gain[g, i, 1] * n1
                Sk[n + i] = xi
                z += Pk[oGam + i] * xi
        phi = u * _TANH(z)
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += Pk[i * n + j] * Sk[n + j]
            Sk[i] = acc + (Pk[oG + 2 * i] * a + Pk[oG + 2 * i + 1] * b) + Pk[oB + i] * phi
        q = n0 * (Pk[oW] * n0 + Pk[oW + 1] * n1) + Pk[oW + 2] * n1 * n1
        Sk[2 * n + 2] += al * (q - Sk[2 * n + 2])
    S[0, 2 * n + 6] += al_exc * (a * a + b * b - S[0, 2 * n + 6])
    _DENSE_PREDICTED(P, S)
    oH = 2 + sel * st + n * n + 8 * n
    f = 0.0
    for j in range(n):
        f += P[oH + j] * S[sel, n + j]
    return f


def _dense_skip(P, S, u):
    K = S.shape[0]
    n = (S.shape[1] - 7) // 2
    st = n * n + 9 * n + 3
    for k in range(K):
        Sk = S[k]
        Pk = P[2 + k * st : 2 + (k + 1) * st]
        oG = n * n
        oC = oG + 4 * n
        oGam = oC + 3 * n
        z = 0.0
        for j in range(n):
            xj = Sk[j]
            Sk[n + j] = xj
            z += Pk[oGam + j] * xj
        y0 = Sk[2 * n + 3]
        y1 = Sk[2 * n + 4]
        phi = u * _TANH(z)
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += Pk[i * n + j] * Sk[n + j]
            Sk[i] = acc + (Pk[oG + 2 * i] * y0 + Pk[oG + 2 * i + 1] * y1) + Pk[oC + 2 * n + i] * phi
    _DENSE_PREDICTED(P, S)


def _dense_predicted(P, S):
    K = S.shape[0]
    n = (S.shape[1] - 7) // 2
    st = n * n + 9 * n + 3
    m = 0.0
    for k in range(K):
        Sk = S[k]
        oC = 2 + k * st + n * n + 4 * n
        y0 = 0.0
        y1 = 0.0
        for j in range(n):
            xj = Sk[j]
            y0 += P[oC + j] * xj
            y1 += P[oC + n + j] * xj
            v = abs(xj)
            if not v <= m:
                m = v if v == v else math.inf
        Sk[2 * n + 3] = y0
        Sk[2 * n + 4] = y1
    S[0, 2 * n + 5] = m


def _dense_output(P, S, sel):
    n = (S.shape[1] - 7) // 2
    oH = 2 + sel * (n * n + 9 * n + 3) + n * n + 8 * n
    f = 0.0
    for j in range(n):
        f += P[oH + j] * S[sel, n + j]
    return f


def _dense_run(P, S, gain, accel, duty, sel, force, states):
    n = (S.shape[1] - 7) // 2
    for t in range(duty.shape[0]):
        force[t] = _DENSE_STEP(P, S, gain, accel[t, 0], accel[t, 1], duty[t], sel)
        for j in range(n):
            states[t, j] = S[sel, n + j]


# The compiled functions the others call (numba binds them when it compiles a caller).
_TANH: Any = None
_DOT: Any = None
_MEASURE: Any = None
_PREDICT: Any = None
_ROWS8: Any = None
_STEP: Any = None
_ADVANCE: Any = None
_DENSE_PREDICTED: Any = None
_DENSE_STEP: Any = None


REFERENCE = SimpleNamespace(
    name="reference",
    pack=lambda stacked: stacked,
    step=ref_step,
    skip=ref_skip,
    output=ref_output,
    refresh=ref_refresh,
    run=ref_run,
)

_compiled: SimpleNamespace | None = None
_unavailable: str | None = None


def _cache_dir() -> None:
    """numba's cache in the unit's ``CacheDirectory=`` when nothing else says where (numba
    reads ``NUMBA_CACHE_DIR`` when it is imported)."""
    if "NUMBA_CACHE_DIR" not in os.environ and os.environ.get("CACHE_DIRECTORY"):
        first = os.environ["CACHE_DIRECTORY"].split(":")[0]
        os.environ["NUMBA_CACHE_DIR"] = os.path.join(first, "numba")


def cache_dir() -> str | None:
    """Where numba's cache goes: ``NUMBA_CACHE_DIR`` (or the unit's ``CacheDirectory=``,
    :func:`numba_module`), None: numba's default (``__pycache__`` beside the sources, or the
    user's cache directory where those are read-only)."""
    _cache_dir()
    return os.environ.get("NUMBA_CACHE_DIR") or None


def cache_counts(dispatchers: Sequence[Any]) -> tuple[int, int]:
    """(loaded, compiled): how many of the compiled functions ``dispatchers`` numba loaded
    from its cache and how many it compiled in this process (its dispatchers' counts)."""
    loaded = compiled_here = 0
    for d in dispatchers:
        stats = getattr(d, "stats", None)
        if stats is not None:
            loaded += sum(stats.cache_hits.values())
            compiled_here += sum(stats.cache_misses.values())
    return loaded, compiled_here


def dispatchers() -> list[Any]:
    """The compiled kernel's functions built so far in this process (:func:`compiled`; the
    array API's ``run`` once used), for :func:`cache_counts`."""
    if _compiled is None:
        return []
    found = [v for v in vars(_compiled).values() if hasattr(v, "stats")]
    return [*found, *(d for d in (_ADVANCE,) if d is not None)]


def numba_module() -> Any:
    """numba, imported with its cache where the unit may write; :class:`KernelUnavailableError`
    when it is not installed or cannot run in this process."""
    global _unavailable
    if _unavailable is not None:
        raise KernelUnavailableError(_unavailable)
    _cache_dir()
    try:
        import numba
    except ImportError:
        _unavailable = "numba is not installed (pip install 'damper-gateway[fast]')"
        raise KernelUnavailableError(_unavailable) from None
    except OSError as err:  # llvmlite checks at import that it may map executable memory
        _unavailable = f"numba cannot run in this process: {err}"
        raise KernelUnavailableError(_unavailable) from None
    return numba


def jit(sig: Any, fn: Callable[..., Any], *, slp: bool = False) -> Any:
    """``fn`` compiled for the one signature ``sig`` (cached on disk); a call with other
    argument types is a TypeError, never a compilation in the middle of a run. ``slp``:
    with LLVM's SLP vectorizer (which numba leaves off unless ``NUMBA_SLP_VECTORIZE=1``),
    for the kernel's blocks of eight rows; it packs the same operations into vectors, the
    same bits (the tests hold the packed path to the dense loops, compiled without it)."""
    numba = numba_module()
    from numba.core import config

    before = config.SLP_VECTORIZE  # type: ignore[attr-defined]
    config.SLP_VECTORIZE = 1 if slp else before  # type: ignore[attr-defined]
    try:
        d = numba.njit(sig, cache=True, nogil=True, error_model="numpy")(fn)
    finally:
        config.SLP_VECTORIZE = before  # type: ignore[attr-defined]
    d.disable_compile()
    return d


def _signatures(numba: Any) -> dict[str, Any]:
    f8, i8 = numba.float64, numba.int64
    P, S, G3 = f8[::1], f8[:, ::1], f8[:, :, ::1]
    return {
        "step": f8(P, S, G3, f8, f8, f8, i8),
        "skip": numba.void(P, S, f8),
        "output": f8(P, S, i8),
        "refresh": numba.void(P, S),
        "run": numba.void(P, S, G3, S, P, i8, P, S),
    }


def _helpers(numba: Any) -> None:
    """The helpers the kernels call, bound as globals: numba takes their code into each
    caller's (``inline="always"``), so they are never compiled on their own (unless
    called from Python, as a test does) and cost no start-up."""
    global _TANH, _DOT, _MEASURE, _PREDICT, _ROWS8
    if _PREDICT is not None:
        return

    def inline(fn: Callable[..., Any]) -> Any:
        return numba.njit(inline="always", nogil=True, error_model="numpy")(fn)

    _TANH, _DOT = inline(_jit_tanh), inline(_jit_dot)
    _MEASURE, _PREDICT = inline(_jit_measure), inline(_jit_predict)
    _ROWS8 = inline(_jit_rows8)


class _Compiled(SimpleNamespace):
    """The compiled kernel's functions; ``run`` (the array API's, which the daemon never
    calls) is compiled on first use, so that a daemon's first start does not wait for it."""

    _run: Any = None

    @property
    def run(self) -> Any:
        if self._run is None:
            numba = numba_module()
            self._run = jit(_signatures(numba)["run"], _jit_run, slp=True)
        return self._run


def compiled() -> SimpleNamespace:
    """The compiled kernel (numba, compiled once per machine and cached; loaded from the
    cache in a later process); :class:`KernelUnavailableError` when it cannot run here."""
    global _compiled, _STEP, _ADVANCE
    if _compiled is not None:
        return _compiled
    numba = numba_module()
    sig = _signatures(numba)
    _helpers(numba)
    _ADVANCE = jit(
        numba.float64(*sig["step"].args, numba.boolean, numba.float64[:, ::1], numba.int64),
        _jit_advance,
        slp=True,
    )
    step = _STEP = jit(sig["step"], _jit_step, slp=True)
    _compiled = _Compiled(
        name="numba",
        pack=pack,
        step=step,
        skip=jit(sig["skip"], _jit_skip, slp=True),
        output=jit(sig["output"], _jit_output, slp=True),
        refresh=jit(sig["refresh"], _jit_refresh, slp=True),
    )
    return _compiled


_compiled_dense: SimpleNamespace | None = None


def compiled_dense() -> SimpleNamespace:
    """The compiled loops over every entry of the dense matrices (:func:`flatten`), the
    same functions as :func:`compiled`: what the packed path is measured and tested
    against (the same bits for finite values). No observer selects it."""
    global _compiled_dense, _DENSE_PREDICTED, _DENSE_STEP
    if _compiled_dense is not None:
        return _compiled_dense
    numba = numba_module()
    sig = _signatures(numba)
    _helpers(numba)
    refresh = _DENSE_PREDICTED = jit(sig["refresh"], _dense_predicted)
    step = _DENSE_STEP = jit(sig["step"], _dense_step)
    _compiled_dense = SimpleNamespace(
        name="numba-dense",
        pack=flatten,
        step=step,
        skip=jit(sig["skip"], _dense_skip),
        output=jit(sig["output"], _dense_output),
        refresh=refresh,
        run=jit(sig["run"], _dense_run),
    )
    return _compiled_dense


_aot: SimpleNamespace | None = None


def aot() -> SimpleNamespace:
    """The compiled kernel built ahead of time (``gateway.observer.aot``: the same functions as
    :func:`compiled`, the same bits, loaded without numba); :class:`KernelUnavailableError`
    saying why when there is none for these sources on this machine."""
    global _aot
    if _aot is not None:
        return _aot
    from gateway.observer import aot as _ahead

    try:
        module = _ahead.load()
    except _ahead.AotUnavailableError as err:
        raise KernelUnavailableError(str(err)) from None
    _aot = SimpleNamespace(
        name="aot",
        pack=pack,
        module=module,
        **{f: getattr(module, f) for f in _ahead.KERNEL_FUNCTIONS},
    )
    return _aot


@dataclass(frozen=True)
class Choice:
    kernel: SimpleNamespace
    why: str  #: why this one (for a log line)


def select(name: str | None = None) -> Choice:
    """The kernel to run: ``name`` (else ``$DAMPER_GATEWAY_KERNEL``, else ``"auto"``):
    ``"aot"`` (compiled ahead of time) or ``"numba"`` (its JIT), an error if it cannot run;
    ``"reference"``; or ``"auto"``: the first of them that can run here. The first choice
    in a process is logged (``observer kernel: …``)."""
    name = name or os.environ.get(KERNEL_ENV) or "auto"
    if name == DENSE:
        return Choice(compiled_dense(), "asked for")
    if name not in KERNELS:
        raise KernelUnavailableError(f"kernel {name!r}: expected one of {', '.join(KERNELS)}")
    if name == "reference":
        return Choice(REFERENCE, "asked for")
    if name == "aot":
        return _told_once(Choice(aot(), "asked for"))
    why_not = []
    if name == "auto":
        try:
            return _told_once(Choice(aot(), "compiled ahead of time"))
        except KernelUnavailableError as err:
            why_not.append(str(err))
    try:
        return Choice(compiled(), "compiled")
    except KernelUnavailableError as err:
        if name == "numba":
            raise
        why_not.append(str(err))
        return _told_once(Choice(REFERENCE, "; ".join(why_not)))


def _told_once(choice: Choice) -> Choice:
    """The log line that says which arithmetic runs (once a process; numba's JIT says it
    when it has loaded, ``damper-gateway run``)."""
    if not _told:
        if choice.kernel.name == "aot":
            log.info("observer kernel: compiled ahead of time, %s", choice.kernel.module.__file__)
        elif choice.kernel.name == "reference" and choice.why != "asked for":
            log.info("observer kernel: the numpy reference (%s)", choice.why)
        _told.append(True)
    return choice


_told: list[bool] = []

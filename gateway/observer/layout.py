"""The kernel's arrays: the state array every path steps in, and the members' parameters as
each path takes them.

State: one float64 array ``S`` of shape (K, 2n + 7), a row per member::

    columns 0 … n−1      x̂⁻ (the prediction for the next sample)
    columns n … 2n−1     x̂  (the estimate after the last sample)
    columns 2n, 2n+1     ν  (the innovation of the last step)
    column  2n+2         NIS, exponentially averaged
    columns 2n+3, 2n+4   ŷ = C x̂⁻, the measurement predicted for the next sample
    column  2n+5         row 0: max |x̂⁻| over every member (∞ if one is not finite)
    column  2n+6         row 0: the measured acceleration power, exponentially averaged

Parameters: the members' matrices stacked once (:func:`stack`), :class:`Stacked` views
(K, …), which the numpy reference takes as they are; :func:`pack` for the compiled path
(``gateway.observer.loops``), :func:`flatten` for its dense yardstick. The compiled code
reads these layouts with their offsets written into it: a change here is a change of the
code compiled (``gateway.observer.aot.SOURCES``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, cast

import numpy as np

#: Rows of ``S`` after the 2n state rows.
EXTRA_ROWS = 7


def rows(n: int) -> int:
    """Values per member in the state array of an observer with n states."""
    return 2 * n + EXTRA_ROWS


def nstates(S: np.ndarray) -> int:
    return cast(int, (S.shape[1] - EXTRA_ROWS) // 2)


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


# -- the compiled path's parameters ---------------------------------------------------------
# Read by the loops of ``gateway.observer.loops``, member by member.
#
# The members' matrices are sparse (a bank pads every member to the largest state vector,
# and F, C, B_Φ, Γ, H of the quarter car are mostly zeros), so :func:`pack` keeps of F only
# its columns that are not zero (the ideal sensor's members use 8 of 16, the first-order
# ones 10, the second-order ones 12) and only the rows something drives (F, G or B_Φ),
# in blocks of 16 or 8 rows, filled up with rows nothing drives (they come out +0.0, as
# they should) and the rows left over one at a time; of Γ, C, H only their nonzeros; M
# whole, by columns. A block sums its rows over F's columns in registers (x̂⁻ᵢ += Fᵢⱼ x̂ⱼ,
# j rising), vectors of its rows where LLVM's SLP vectorizer packs them (``jit.jit``'s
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

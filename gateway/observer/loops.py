"""The compiled kernel: the observer's arithmetic as plain Python loops, member by member,
compiled by numba (never run uncompiled: that is what the reference,
``gateway.observer.reference``, is for), on the state array and the packed parameters of
``gateway.observer.layout``. Both compiled paths (the packed one, and the dense yardstick)
take tanh from exp/expm1 (:func:`_jit_tanh`, within 1e-15 of it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from gateway.observer.jit import jit, numba_module
from gateway.observer.layout import MEMBER_HEAD, flatten, pack

_ABS_BITS = np.uint64(0x7FFF_FFFF_FFFF_FFFF)  #: |x| of a double, on its bits
_INF_BITS = np.uint64(0x7FF0_0000_0000_0000)  #: the bits of +∞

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
# selected by any observer. ``layout.flatten`` packs it: member k's parameters start at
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


_compiled: SimpleNamespace | None = None


def dispatchers() -> list[Any]:
    """The compiled kernel's functions built so far in this process (:func:`compiled`; the
    array API's ``run`` once used), for ``jit.cache_counts``."""
    if _compiled is None:
        return []
    found = [v for v in vars(_compiled).values() if hasattr(v, "stats")]
    return [*found, *(d for d in (_ADVANCE,) if d is not None)]


def signatures(numba: Any) -> dict[str, Any]:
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
            self._run = jit(signatures(numba)["run"], _jit_run, slp=True)
        return self._run


def compiled() -> SimpleNamespace:
    """The compiled kernel (numba, compiled once per machine and cached; loaded from the
    cache in a later process); :class:`KernelUnavailableError` when it cannot run here."""
    global _compiled, _STEP, _ADVANCE
    if _compiled is not None:
        return _compiled
    numba = numba_module()
    sig = signatures(numba)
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
    """The compiled loops over every entry of the dense matrices (``layout.flatten``), the
    same functions as :func:`compiled`: what the packed path is measured and tested
    against (the same bits for finite values). No observer selects it."""
    global _compiled_dense, _DENSE_PREDICTED, _DENSE_STEP
    if _compiled_dense is not None:
        return _compiled_dense
    numba = numba_module()
    sig = signatures(numba)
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

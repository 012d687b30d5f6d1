"""The numbers of the CSV output: whole blocks of rows, 9 significant digits, compiled with
numba where it can run, else with numpy's lookup tables: the same bytes."""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

_DIGITS = 9  #: significant digits written, as ``%.9g``
_POW10 = 10.0 ** np.arange(-300, 301)  #: 10**k at [k + 300]


def _formattable(data: np.ndarray) -> bool:
    a = np.abs(data)
    a = a[a != 0]
    return not a.size or (float(a.min()) >= 1e-290 and float(a.max()) < 1e290)


def _tables() -> tuple[np.ndarray, ...]:
    """Lookup tables of :func:`format_block`, as machine words of the bytes they write."""
    four = np.array([f"{k:04d}".encode() for k in range(10_000)], dtype="S4").view(np.uint32)
    trailing = np.array(
        [4 if k == 0 else 4 - len(f"{k:04d}".rstrip("0")) for k in range(10_000)], dtype=np.int64
    )
    # sign, leading digit, '.', a byte left out
    head = np.frombuffer(
        b"".join(
            (b"-" if s else b"\0") + str(d).encode() + b".\0" for s in (0, 1) for d in range(10)
        ),
        dtype=np.uint32,
    )

    def exponents(sep: bytes) -> list[bytes]:  # 'e', sign, 2-3 digits, separator, in 8 bytes
        rows = [f"e{k:+03d}".encode().ljust(5, b"\0") + sep + b"\0\0" for k in range(-300, 301)]
        return [*rows, b"\0" * 5 + sep + b"\0\0"]  # zero: no exponent

    # rows 0..601 end in ',', rows 602..1203 in a newline; as two words each
    exps = np.frombuffer(b"".join(exponents(b",") + exponents(b"\n")), dtype=np.uint32).reshape(
        -1, 2
    )

    # masks of words 0..2 when the 8 fraction digits end in t zeros: '.' and those zeros go
    masks = np.array(
        [
            np.frombuffer(
                b"\xff\xff"
                + (b"\xff" if t < 8 else b"\0")
                + b"\0"
                + bytes(0xFF if j < 8 - t else 0 for j in range(8)),
                dtype=np.uint32,
            )
            for t in range(9)
        ]
    )
    return (
        four,
        trailing,
        head,
        exps[:, 0].copy(),
        exps[:, 1].copy(),
        masks[:, 0].copy(),
        masks[:, 1].copy(),
        masks[:, 2].copy(),
    )


_FOUR, _TRAILING, _HEAD, _EXP0, _EXP1, _MASK0, _MASK1, _MASK2 = _tables()
#: the ASCII digits of 0000 … 9999, a row each (the compiled formatter's table)
_DIGITS4 = _FOUR.view(np.uint8).reshape(-1, 4).copy()
_ZERO_EXPONENT = 601  #: the row of the exponent table for 0 (no exponent)
_NEWLINE_ROWS = 602  #: offset of the rows that end the line


#: Rows formatted at a time: the temporaries stay in cache (about 1 MB)
FORMAT_ROWS = 2048


def format_block(data: np.ndarray) -> bytes:
    """Rows of floats as CSV lines, 9 significant digits, vectorised with lookup tables.

    Each value is written as ``d.dddddddde±XX`` with trailing zeros dropped (``1.5e-03``,
    ``-2e+00``, ``0``): parsed back, a value read from 9-digit text is recovered exactly.
    Non-finite or extreme values (beyond 1e±290) fall back to ``%.9g``.
    """
    data = np.asarray(data, dtype=float)
    if data.ndim != 2:
        raise ValueError("format_block needs a 2-d array")
    n = len(data)
    if n == 0:
        return b""
    if n > FORMAT_ROWS:
        return b"".join(_format(data[k : k + FORMAT_ROWS]) for k in range(0, n, FORMAT_ROWS))
    return _format(data)


def _format(data: np.ndarray) -> bytes:
    n, m = data.shape
    if not np.isfinite(data).all() or not _formattable(data):
        fmt = ",".join(["%.9g"] * m) + "\n"
        return cast(bytes, ((fmt * n) % tuple(data.ravel().tolist())).encode())
    x = data.ravel()
    a = np.abs(x)
    zero = a == 0.0
    with np.errstate(divide="ignore"):
        e = np.floor(np.log10(np.where(zero, 1.0, a))).astype(np.int64)

    def mantissa(e: np.ndarray) -> NDArray[np.int64]:
        return cast(
            NDArray[np.int64], np.rint(a * _POW10[(_DIGITS - 1 - e) + 300]).astype(np.int64)
        )

    mant = mantissa(e)
    for _ in range(2):  # log10 may be off by one at a power of ten
        hi, lo = mant >= 10**_DIGITS, (mant < 10 ** (_DIGITS - 1)) & ~zero
        if not (hi.any() or lo.any()):
            break
        e = e + hi - lo
        mant = mantissa(e)
    lead, frac = np.divmod(mant, 10 ** (_DIGITS - 1))
    g1, g2 = np.divmod(frac, 10_000)
    tz = np.where(g2 == 0, 4 + _TRAILING[g1], _TRAILING[g2])
    tz[zero] = 8
    ends = np.where(zero, _ZERO_EXPONENT, e + 300).reshape(n, m)
    ends[:, -1] += _NEWLINE_ROWS
    eidx = ends.ravel()
    # each value in 20 bytes (five words): head, 4 digits, 4 digits, exponent + separator
    out = np.empty((n * m, 5), dtype=np.uint32)
    out[:, 0] = _HEAD[(x < 0) * 10 + lead] & _MASK0[tz]
    out[:, 1] = _FOUR[g1] & _MASK1[tz]
    out[:, 2] = _FOUR[g2] & _MASK2[tz]
    out[:, 3] = _EXP0[eidx]
    out[:, 4] = _EXP1[eidx]
    flat = out.view(np.uint8).ravel()
    return cast(bytes, flat[flat != 0].tobytes())


# numba compiles it for the signature of its jit() call: the argument types are there
def _jit_format(data, bits, pow10, four, trailing, out):  # type: ignore[no-untyped-def]
    """:func:`_format` compiled, byte for byte: the block's bytes into ``out`` (20 per value
    at most), their number; -1 when the block holds a value it leaves to ``%.9g``.

    ``bits``: ``data`` viewed as uint64 (the binary exponent without a call); ``four``
    (10000, 4) the ASCII digits of 0000 … 9999, ``trailing`` their trailing zeros."""
    n, m = data.shape
    for r in range(n):
        for c in range(m):
            a = abs(data[r, c])
            if not (a < 1e290) or (a != 0.0 and a < 1e-290):  # NaN, infinite, extreme
                return -1
    k = 0
    for r in range(n):
        for c in range(m):
            v = data[r, c]
            a = abs(v)
            out[k] = 45  # '-', kept only when negative
            k += v < 0.0
            if a == 0.0:
                out[k] = 48  # '0'
                k += 1
            else:
                # the decimal exponent from the binary one (e or one below it), then the one
                # e with rint(a·10^(8−e)) in [10⁸, 10⁹): unique, so :func:`_format`'s too
                b = np.int64((bits[r, c] >> np.uint64(52)) & np.uint64(0x7FF)) - 1023
                e = math.floor(b * _LOG10_2)
                mant = int(np.rint(a * pow10[8 - e + 300]))
                for _ in range(4):
                    if mant >= 1_000_000_000:
                        e += 1
                    elif mant < 100_000_000:
                        e -= 1
                    else:
                        break
                    mant = int(np.rint(a * pow10[8 - e + 300]))
                lead = mant // 100_000_000
                frac = mant - lead * 100_000_000
                hi = frac // 10_000
                lo = frac - hi * 10_000
                # 'd.dddddddd', then back over the trailing zeros (and the '.' if all are)
                out[k] = 48 + lead
                out[k + 1] = 46  # '.'
                for j in range(4):
                    out[k + 2 + j] = four[hi, j]
                    out[k + 6 + j] = four[lo, j]
                tz = 4 + trailing[hi] if lo == 0 else trailing[lo]
                k += 10 - tz - (tz == 8)
                out[k] = 101  # 'e'
                out[k + 1] = 45 if e < 0 else 43
                k += 2
                ae = -e if e < 0 else e
                if ae >= 100:
                    out[k] = 48 + ae // 100
                    ae -= 100 * (ae // 100)
                    k += 1
                q = ae // 10
                out[k] = 48 + q
                out[k + 1] = 48 + ae - 10 * q
                k += 2
            out[k] = 10 if c == m - 1 else 44  # newline, ','
            k += 1
    return k


_LOG10_2 = 0.30102999566398120  #: log₁₀ 2
_compiled_format: list[Any] = []  #: the compiled formatter, or None where it cannot run


def _formatter() -> Any:
    if not _compiled_format:
        from gateway.observer import jit

        try:
            numba = jit.numba_module()
            f8, u8 = numba.float64, numba.uint8
            sig = numba.int64(
                f8[:, ::1], numba.uint64[:, ::1], f8[::1], u8[:, ::1], numba.int64[::1], u8[::1]
            )
            _compiled_format.append(jit.jit(sig, _jit_format))
        except jit.KernelUnavailableError:
            _compiled_format.append(None)
    return _compiled_format[0]


def format_fast(data: np.ndarray, out: np.ndarray) -> bytes | memoryview:
    """One block as :func:`_format` writes it, compiled when numba can run here (then a view
    on ``out``, valid until ``out`` is written again)."""
    fmt = _formatter()
    if fmt is None:
        return _format(data)
    data = np.ascontiguousarray(data, dtype=float)
    k = fmt(data, data.view(np.uint64), _POW10, _DIGITS4, _TRAILING, out)
    return _format(data) if k < 0 else out.data[:k]

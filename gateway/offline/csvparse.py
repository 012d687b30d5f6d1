"""The compiled parser of the CSV input's blocks (numba): plain decimal numbers, exact (the
bits ``float`` reads); a block it leaves, or no numba here, is the general parser's."""

from __future__ import annotations

from typing import Any

import numpy as np


# numba compiles it for the signature of _parser(): the argument types are there
def _jit_parse(buf, slots, out, pow10, sep):  # type: ignore[no-untyped-def]
    """The rows of ``buf`` (whole lines of ``len(slots)`` fields separated by the byte
    ``sep``: a comma, semicolon or tab) into
    ``out`` (field ``c`` into column ``slots[c]``, not read when −1); their number, or −1
    when a line is anything but plain decimal numbers where they are read.

    A value ``[±]digits[.digits][e[±]digits]`` is m·10^q with the integer m of its digits;
    with m ≤ 2⁵³ and |q| ≤ 22 both m and 10^|q| are doubles exactly, so the one product or
    quotient is the correctly rounded value (Clinger's fast path), the bits ``float`` gives.
    Anything else (more digits, a larger exponent, spaces, ``nan``, a byte ≥ 0x80, a missing
    or extra field) is −1: the caller parses that block the general way."""
    n = buf.shape[0]
    ncols = slots.shape[0]
    i = 0
    row = 0
    while i < n:
        if row >= out.shape[0]:
            return -1
        for c in range(ncols):
            s = slots[c]
            if s < 0:  # a field not read: up to the next separator
                while i < n and buf[i] != sep and buf[i] != 10:
                    if buf[i] >= 128 or (buf[i] == 13 and (i + 1 >= n or buf[i + 1] != 10)):
                        return -1  # not ASCII, or a carriage return inside a line
                    i += 1
            else:
                neg = False
                if i < n and (buf[i] == 45 or buf[i] == 43):  # '-', '+'
                    neg = buf[i] == 45
                    i += 1
                m = 0
                digits = 0  # significant digits in m
                q = 0
                seen = False
                while i < n and 48 <= buf[i] <= 57:
                    d = buf[i] - 48
                    if m or d:
                        digits += 1
                        m = m * 10 + d
                    seen = True
                    i += 1
                if i < n and buf[i] == 46:  # '.'
                    i += 1
                    while i < n and 48 <= buf[i] <= 57:
                        d = buf[i] - 48
                        if m or d:
                            digits += 1
                            m = m * 10 + d
                        q -= 1
                        seen = True
                        i += 1
                if not seen or digits > 18:
                    return -1
                if i < n and (buf[i] == 101 or buf[i] == 69):  # 'e', 'E'
                    i += 1
                    eneg = False
                    if i < n and (buf[i] == 45 or buf[i] == 43):
                        eneg = buf[i] == 45
                        i += 1
                    e = 0
                    edigits = 0
                    while i < n and 48 <= buf[i] <= 57:
                        if e < 100_000:
                            e = e * 10 + (buf[i] - 48)
                        edigits += 1
                        i += 1
                    if edigits == 0:
                        return -1
                    q += -e if eneg else e
                if m > 9007199254740992:  # 2**53
                    return -1
                if m == 0:
                    v = 0.0
                elif q >= 0:
                    if q > 22:
                        return -1
                    v = m * pow10[q]
                else:
                    if q < -22:
                        return -1
                    v = m / pow10[-q]
                out[row, s] = -v if neg else v
            if c < ncols - 1:
                if i >= n or buf[i] != sep:
                    return -1
                i += 1
            else:
                if i < n and buf[i] == 13:  # '\r' before the newline
                    i += 1
                if i < n:
                    if buf[i] != 10:
                        return -1
                    i += 1
        row += 1
    return row


#: 10⁰ … 10²², each a double exactly (int → float rounds correctly, and these need none)
_EXACT_POW10 = np.array([float(10**k) for k in range(23)])
_compiled_parse: list[Any] = []  #: the compiled parser, or None where it cannot run


def _parser() -> Any:
    if not _compiled_parse:
        from gateway.observer import jit

        try:
            numba = jit.numba_module()
            raw = numba.types.Array(numba.uint8, 1, "C", readonly=True)
            sig = numba.int64(
                raw, numba.int64[::1], numba.float64[:, ::1], numba.float64[::1], numba.uint8
            )
            _compiled_parse.append(jit.jit(sig, _jit_parse))
        except jit.KernelUnavailableError:
            _compiled_parse.append(None)
    return _compiled_parse[0]


def parse_fast(block: bytes, slots: np.ndarray, nlines: int, sep: str = ",") -> np.ndarray | None:
    """The block's rows (nlines, read columns; fields split by ``sep``) by
    :func:`_jit_parse`, or None: numba cannot run here, or a line is not plain decimal
    numbers (then numpy's parser decides)."""
    parse = _parser()
    if parse is None:
        return None
    out = np.empty((nlines, int(slots.max()) + 1))
    rows = parse(np.frombuffer(block, dtype=np.uint8), slots, out, _EXACT_POW10, ord(sep))
    return out if rows == nlines else None

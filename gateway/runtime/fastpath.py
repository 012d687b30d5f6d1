"""The loop's compiled path for the common accelerometer frame: two calls instead of the
Python glue around the observer's kernel.

For a frame that is *plain* — length, CRC and counter valid, the next counter in sequence
(and in time, where arrival times count), every value within the rails and the physical
limits and moving or held without a snapshot due, the innovation inside the gate, no
bridging active, no fault, the status unchanged — ``Corner.on_accel`` runs

1. :func:`check_step` (compiled): the E2E check and the decoding (the DBC's masks and
   scales, :meth:`~gateway.bus.codec.FrameCodec.decode_table`), the sequence check
   (``gateway.bus.sequence``'s rules 2 – 6 for the next counter), the value checks and the
   innovation gate (``gateway.runtime.plausibility``, float operation for float operation), the
   observer kernel's step (``gateway.observer.loops``' compiled ``step``, called from here),
   the innovation scale's update; returns the kernel's F̂ₖ;
2. ``Observer.after_step`` (Python: the sample counted, the bank's choice when due, the
   asymmetry and any other hook on the new estimate);
3. :func:`finish` (compiled): the divergence check, the force clamped to the plausible
   range, the force frame packed with its counter and CRC
   (:meth:`~gateway.bus.codec.FrameCodec.encode_table`) into the state array.

Anything else falls back to the Python path *before* any state changed (``check_step``
returns NaN and says why in ``WHY``), or, for what only the step can show (a non-finite
estimate, a diverged state), goes on in Python from where the compiled call stopped: the
two paths compute the same thing, bit for bit (``tests/test_fastpath.py``).

The state both paths read and write is one float64 array per corner (:func:`new_state`):
the accelerometer's ``SequenceMonitor`` slots, the ``SensorCheck`` slots, then the
corner's own (``Y_S`` … ``STATUS_RAW``), constants and the codec tables. The Python
objects keep theirs as views on it (:class:`gateway.bus.slots.Slot` attributes), so there is
one truth.

The functions below are plain Python over numpy arrays: :func:`reference` runs them as
they are (the tests hold the compiled ones against it), :func:`compiled` compiles them
with numba as the kernel's loops are (``gateway.observer.jit.jit``: one signature, cached
on disk), and :func:`ahead_of_time` takes them from the module ``damper-gateway compile
--aot`` built (``gateway.observer.aot``: the same compiled functions, without numba at run
time). The kernel's step is compiled *into* them, and the constants of ``sequence``,
``plausibility`` and ``codec``, so their cache is keyed on those files' content too (numba
itself only watches this file).
"""

from __future__ import annotations

import hashlib
import logging
import math
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from gateway.bus import sequence as _seq
from gateway.bus.codec import _CRC_TABLE, COUNTER_MODULO, FrameCodec
from gateway.observer import KernelUnavailableError
from gateway.observer import jit as _jit
from gateway.observer import kernel as _kernel
from gateway.observer import layout as _layout
from gateway.observer import loops as _loops
from gateway.runtime import plausibility as _pl

log = logging.getLogger("gateway.fastpath")  # the name it has always logged under

#: the state array: the sequence monitor's slots, the sensor check's, then the corner's
SEQ = 0
SENSOR = SEQ + _seq.SLOTS
_C = SENSOR + _pl.SLOTS
(
    Y_S,  # the last measurement stepped on (HAS_Y: there is one)
    Y_US,
    HAS_Y,
    SNAPSHOT_DUE,  # the observer's state is the stuck run's snapshot, not yet copied
    SINCE_RESET,  # samples since a reset (−1: none)
    SAMPLES,
    FORCE_N,  # the force sent with the last sample (clamped)
    FORCE_COUNTER,  # the next force frame's E2E counter
    STATUS_RAW,  # the Status signal's value
    LAST_DUTY,  # the time of the last duty-cycle frame (NaN: none yet)
    INIT_SAMPLES,  # constants from here on
    DUTY_TIMEOUT_S,
    FORCE_LIMIT_N,
    STATE_BOUND,
    NSTATES,  # the observer's n: x̂ in columns n … 2n − 1 of the kernel's state
    YHAT_COLUMN,  # ŷ = C x̂⁻ in the kernel's state (layout.yhat_column)
    BOUND_COLUMN,  # max |x̂⁻| in its row 0 (layout.bound_column)
    WHY,  # why check_step returned NaN (the WHY_* codes)
    KERNEL_F,  # the kernel's F̂ when check_step hands a stepped frame back (WHY_STEPPED)
    FRAME,  # the force frame's payload, 8 bytes in one slot
    ACCEL_LENGTH,
    ACCEL_ID_CRC,
    FORCE_LENGTH,
    FORCE_ID_CRC,
    FORCE_SIGNALS,  # rows of the force message's encode table
) = range(_C, _C + 25)
ACCEL_TABLE = FORCE_SIGNALS + 1  #: 2 rows of 5: (start, bits, sign, scale, offset)
FORCE_TABLE = ACCEL_TABLE + 10  #: rows of 8, FrameCodec.encode_table
_DECODE_ROW, _ENCODE_ROW = 5, 8

#: why check_step handed the frame back (``WHY``)
WHY_PYTHON = 1.0  #: not plain: the Python path, nothing changed yet
WHY_SNAPSHOT = 2.0  #: a held value while a snapshot is due: copy it, then call again
WHY_STEPPED = 3.0  #: stepped, its F̂ not finite: go on in Python after the step

#: the status values check_step compares with (``gateway.bus.codec.Status``)
_OK, _DEGRADED, _INIT, _RESET = 1.0, 3.0, 0.0, 5.0

_CRC = np.asarray(_CRC_TABLE, dtype=np.uint8)
_KSTEP: Any = None  # the kernel's compiled step (bound before compiling, or for reference)
_STUCK_AT = float(_pl.STUCK_FRAMES - 1)

#: a codec table of the compiled path: one row of floats per signal (FrameCodec.decode_table,
#: FrameCodec.encode_table)
_Table = tuple[tuple[float, ...], ...]


def tables(
    accel: FrameCodec,
    force: FrameCodec,
    accel_signals: tuple[str, ...],
    force_signals: tuple[str, ...],
) -> tuple[_Table, _Table] | None:
    """The codec tables the compiled path runs on; None when it cannot run these messages
    (cantools' kind of message, more than 8 bytes, not two accelerometer signals)."""
    dec = accel.decode_table(accel_signals)
    enc = force.encode_table(force_signals)
    if (
        dec is None
        or enc is None
        or len(dec) != 2
        or not 2 <= accel.length <= 8
        or not 2 <= force.length <= 8
        or sys.byteorder != "little"
    ):
        return None
    return dec, enc


def new_state(
    accel: FrameCodec, force: FrameCodec, tabs: tuple[_Table, _Table] | None, nstates: int
) -> np.ndarray:
    """A corner's state array with its constants (``nstates``: the observer's n); the
    changing slots are set by the objects that own them (``SequenceMonitor.reset``,
    ``SensorCheck.reset``, the corner)."""
    enc = tabs[1] if tabs is not None else ()
    C = np.zeros(FORCE_TABLE + _ENCODE_ROW * len(enc))
    C[NSTATES] = nstates
    C[YHAT_COLUMN] = _layout.yhat_column(nstates)
    C[BOUND_COLUMN] = _layout.bound_column(nstates)
    if tabs is not None:
        dec, enc = tabs
        C[ACCEL_LENGTH], C[ACCEL_ID_CRC] = accel.length, accel.id_crc
        C[FORCE_LENGTH], C[FORCE_ID_CRC] = force.length, force.id_crc
        C[FORCE_SIGNALS] = len(enc)
        C[ACCEL_TABLE : ACCEL_TABLE + 10] = np.asarray(dec, dtype=float).ravel()
        C[FORCE_TABLE:] = np.asarray(enc, dtype=float).ravel()
    return C


def frame_view(C: np.ndarray, length: int) -> memoryview:
    """The force frame's payload as :func:`finish` leaves it (``bytearray(view)`` copies it)."""
    return C.view(np.uint8)[8 * FRAME : 8 * FRAME + length].data


# numba compiles it for signatures()['check_step']: the argument types are there
def check_step(P, S, C, payload, t, u, sel, now):  # type: ignore[no-untyped-def]
    """A plain frame's check, decoding and step (module docstring): F̂ₖ of member ``sel``
    before the hooks, or NaN with the reason in ``C[WHY]`` (``payload``: the frame's bytes
    as a little-endian signed integer, ``t`` its receive timestamp, ``now`` the loop's
    clock, ``u`` the duty cycle held)."""
    # E2E profile 1: CRC over the data ID and bytes 1 … n−1, counter 0 … 14
    L = int(C[ACCEL_LENGTH])
    crc = int(C[ACCEL_ID_CRC])
    for i in range(1, L):
        crc = int(_CRC[crc ^ ((payload >> (8 * i)) & 255)])
    counter = (payload >> 8) & 15
    if crc != (payload & 255) or counter >= COUNTER_MODULO:
        C[WHY] = WHY_PYTHON
        return math.nan
    zs = 0.0
    zus = 0.0
    for j in range(2):  # raw·scale + offset, as FrameCodec.unpacker
        o = ACCEL_TABLE + _DECODE_ROW * j
        bits = int(C[o + 1])
        raw = (payload >> int(C[o])) & ((1 << bits) - 1)
        if raw & int(C[o + 2]):
            raw -= 1 << bits
        v = raw * C[o + 3] + C[o + 4]
        if j == 0:
            zs = v
        else:
            zus = v
    # the sequence: the next counter, in time (SequenceMonitor.order, d = 1)
    last = C[SEQ + _seq.LAST]
    if last < 0.0 or C[SEQ + _seq.REJECTED] >= 0.0 or C[SENSOR + _pl.FAULTED] != 0.0:
        C[WHY] = WHY_PYTHON
        return math.nan
    if (counter - int(last)) % COUNTER_MODULO != 1:
        C[WHY] = WHY_PYTHON
        return math.nan
    period = C[SEQ + _seq.PERIOD]
    jitter = C[SEQ + _seq.JITTER]
    n_t = (t - C[SEQ + _seq.LAST_T]) / period if period > 0.0 else 0.0
    if (period > 0.0 and jitter < _seq.REGULAR_JITTER and n_t >= _seq.LONG_GAP_PERIODS) or (
        jitter < _seq.TIGHT_JITTER and n_t < 0.5
    ):
        C[WHY] = WHY_PYTHON
        return math.nan
    # the values (SensorCheck.check_values, no flag)
    k = SENSOR
    same_s = C[k + _pl.SAME_S] + 1.0 if zs == C[k + _pl.LAST_S] else 0.0
    same_us = C[k + _pl.SAME_US] + 1.0 if zus == C[k + _pl.LAST_US] else 0.0
    stuck = same_s if same_s > same_us else same_us
    if not (
        C[k + _pl.LO_S] < zs < C[k + _pl.HI_S]
        and C[k + _pl.LO_US] < zus < C[k + _pl.HI_US]
        and abs(zs) <= C[k + _pl.LIMIT_S]
        and abs(zus) <= C[k + _pl.LIMIT_US]
        and stuck < _STUCK_AT
    ):
        C[WHY] = WHY_PYTHON
        return math.nan
    moved = stuck == 0.0
    if not moved and C[SNAPSHOT_DUE] != 0.0:
        C[WHY] = WHY_SNAPSHOT
        return math.nan
    # the innovation gate (SensorCheck.check_innovation, scale 1)
    n = int(C[NSTATES])
    yc = int(C[YHAT_COLUMN])
    nu_s = zs - S[sel, yc]
    nu_us = zus - S[sel, yc + 1]
    finite = math.isfinite(nu_s) and math.isfinite(nu_us)
    gate = C[k + _pl.SEEN] >= 256.0 and finite
    burst = C[k + _pl.BURST]
    if gate:
        floor = C[k + _pl.FLOOR]
        var = C[k + _pl.VAR_S]
        r_s = nu_s * nu_s / ((floor if floor > var else var) * 1.0)
        var = C[k + _pl.VAR_US]
        r_us = nu_us * nu_us / ((floor if floor > var else var) * 1.0)
        lim = _pl.NIS_LIMIT
        q = 0.0 + (lim if r_s > lim else r_s) + (lim if r_us > lim else r_us)
        burst = burst + (0.5 * q - burst) / _pl.BURST_FRAMES
        if r_s > lim or r_us > lim or burst > _pl.BURST_LIMIT:
            C[WHY] = WHY_PYTHON
            return math.nan
    # the status this sample will have, unless the state diverges (Corner.on_accel)
    since = C[SINCE_RESET]
    init = C[INIT_SAMPLES]
    last_duty = C[LAST_DUTY]
    if since >= 0.0 and since + 1.0 < init:
        status = _RESET
    elif last_duty != last_duty or now - last_duty > C[DUTY_TIMEOUT_S]:
        status = _DEGRADED
    elif C[SAMPLES] + 1.0 < init:
        status = _INIT
    else:
        status = _OK
    if status != C[STATUS_RAW]:
        C[WHY] = WHY_PYTHON
        return math.nan
    # plain: from here on the state moves
    C[SEQ + _seq.LAST] = counter
    C[SEQ + _seq.LAST_T] = t
    if period > 0.0:
        C[SEQ + _seq.JITTER] = jitter + (abs(n_t - 1.0) - jitter) / 32.0
    C[k + _pl.LAST_S] = zs
    C[k + _pl.LAST_US] = zus
    C[k + _pl.SAME_S] = same_s
    C[k + _pl.SAME_US] = same_us
    C[k + _pl.STUCK] = stuck
    if gate:
        C[k + _pl.BURST] = burst
    force = _KSTEP(P, S, np.empty((0, n, 2)), zs, zus, u, sel)
    if finite:  # SensorCheck.learn
        floor = C[k + _pl.FLOOR]
        var_s = C[k + _pl.VAR_S]
        var_us = C[k + _pl.VAR_US]
        top_s = floor if floor > var_s else var_s
        top_us = floor if floor > var_us else var_us
        q_s = nu_s * nu_s
        q_us = nu_us * nu_us
        seen = C[k + _pl.SEEN]
        if seen >= 256.0:
            nis = C[k + _pl.NIS]
            C[k + _pl.NIS] = nis + (0.5 * (q_s / top_s + q_us / top_us) - nis) / 256.0
            clip = _pl.LEARN_CLIP * top_s
            if clip < q_s:
                q_s = clip
            clip = _pl.LEARN_CLIP * top_us
            if clip < q_us:
                q_us = clip
            w = 1.0 / 256
        else:
            w = 1.0 / (seen + 1.0)
        C[k + _pl.SEEN] = seen + 1.0
        C[k + _pl.VAR_S] = var_s + (q_s - var_s) * w
        C[k + _pl.VAR_US] = var_us + (q_us - var_us) * w
    C[Y_S] = zs
    C[Y_US] = zus
    C[HAS_Y] = 1.0
    if moved:
        C[SNAPSHOT_DUE] = 1.0
    if not math.isfinite(force):
        C[WHY] = WHY_STEPPED
        C[KERNEL_F] = force
        return math.nan
    return force


# numba compiles it for signatures()['finish']
def finish(S, C, force, sel):  # type: ignore[no-untyped-def]
    """After ``Observer.after_step``: 1 (nothing changed) if the state diverged, else 0
    with the sample counted, F̂ₖ clamped into ``FORCE_N`` and the force frame's payload in
    ``FRAME`` (F̂ₖ, x₁, x₂ − x₄ of member ``sel``, the status, counter and CRC)."""
    n = int(C[NSTATES])
    if not S[0, int(C[BOUND_COLUMN])] < C[STATE_BOUND]:
        return 1
    since = C[SINCE_RESET]
    if since >= 0.0:
        C[SINCE_RESET] = since + 1.0
    limit = C[FORCE_LIMIT_N]
    force = -limit if force < -limit else limit if force > limit else force
    C[FORCE_N] = force
    C[SAMPLES] += 1.0
    deflection = S[sel, n]
    velocity = S[sel, n + 1] - S[sel, n + 3]
    if not (math.isfinite(deflection) and math.isfinite(velocity) and math.isfinite(force)):
        deflection = velocity = force = 0.0
    counter = int(C[FORCE_COUNTER])
    C[FORCE_COUNTER] = (counter + 1) % COUNTER_MODULO
    p = 0
    for j in range(int(C[FORCE_SIGNALS])):  # FrameCodec.packer, signal by signal
        o = FORCE_TABLE + _ENCODE_ROW * j
        source = C[o]
        if source == -1.0:
            v = float(counter % COUNTER_MODULO)
        elif source == -2.0:
            v = C[o + 1]
        elif source == 0.0:
            v = force
        elif source == 1.0:
            v = deflection
        elif source == 2.0:
            v = velocity
        else:
            v = C[STATUS_RAW]
        if v < C[o + 4]:
            v = C[o + 4]
        elif v > C[o + 5]:
            v = C[o + 5]
        raw = round((v - C[o + 7]) / C[o + 6])
        p |= (raw & ((1 << int(C[o + 3])) - 1)) << int(C[o + 2])
    B = C.view(np.uint8)
    at = 8 * FRAME
    crc = int(C[FORCE_ID_CRC])
    for i in range(1, int(C[FORCE_LENGTH])):
        b = (p >> (8 * i)) & 255
        B[at + i] = b
        crc = int(_CRC[crc ^ b])
    B[at] = crc
    return 0


def _kernel_digest() -> tuple[str, ...]:
    """What the compiled functions' cache depends on besides this file: the kernel's sources
    (its loops, the layout they read, the flags they are compiled with), then the sources
    of the constants compiled into them (numba freezes a module's globals
    into the code: the sequence's and the sensor check's limits, the CRC table)."""
    here = Path(__file__).resolve().parent.parent  # the gateway package
    return tuple(
        hashlib.sha256((here / name).read_bytes()).hexdigest()
        for name in (
            "observer/loops.py",
            "observer/layout.py",
            "observer/jit.py",
            "bus/sequence.py",
            "runtime/plausibility.py",
            "bus/codec.py",
        )
    )


_compiled: SimpleNamespace | None = None
_failed: str | None = None


def signatures(numba: Any) -> dict[str, Any]:
    """The numba signatures of the compiled functions (the JIT's and the module's built
    ahead of time, ``gateway.observer.aot``)."""
    f8, i8 = numba.float64, numba.int64
    P, S, A = f8[::1], f8[:, ::1], f8[::1]
    return {"check_step": f8(P, S, A, i8, f8, f8, i8, f8), "finish": i8(S, A, f8, i8)}


def compiled() -> SimpleNamespace:
    """:func:`check_step` and :func:`finish` compiled (cached on disk like the kernel's,
    keyed on the kernel's source too); :class:`KernelUnavailableError` when the compiled
    kernel cannot run here."""
    global _compiled, _KSTEP, _failed
    if _compiled is not None:
        return _compiled
    if _failed is not None:
        raise KernelUnavailableError(_failed)
    kern = _loops.compiled()
    numba = _jit.numba_module()
    sigs = signatures(numba)
    _KSTEP = kern.step
    try:
        fns = {}
        for name, fn in (("check_step", check_step), ("finish", finish)):
            sig = sigs[name]
            d = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
            _key_cache_on_kernel(d)
            d.compile(sig)
            d.disable_compile()
            fns[name] = d
    except Exception as err:  # a kernel whose step no longer fits: run the Python path
        _failed = f"the loop's compiled path cannot be built: {type(err).__name__}: {err}"
        log.warning("%s", _failed)
        raise KernelUnavailableError(_failed) from err
    _compiled = SimpleNamespace(name="numba", **fns)
    return _compiled


def _key_cache_on_kernel(dispatcher: Any) -> None:
    """numba keys a cached function on its own file's time stamp and size only, not on the
    functions it calls: add the kernel's content to the stamp, so that a changed kernel
    recompiles this path instead of loading the old step compiled into it."""
    try:
        cache_file = dispatcher._cache._cache_file
        cache_file._source_stamp = (cache_file._source_stamp, *_kernel_digest())
    except AttributeError:  # another numba's internals: no compiled path, never a stale one
        raise KernelUnavailableError(
            "numba's cache layout is not the one known here: the compiled path is off"
        ) from None


def reference() -> SimpleNamespace:
    """The same functions run by the interpreter, on the compiled kernel's step (the
    tests hold :func:`compiled` against it)."""
    global _KSTEP
    if _KSTEP is None:
        _KSTEP = _loops.compiled().step
    return SimpleNamespace(name="reference", check_step=check_step, finish=finish)


def ahead_of_time() -> SimpleNamespace:
    """:func:`check_step` and :func:`finish` as compiled ahead of time with the kernel
    (``gateway.observer.aot``: one module, the kernel's step in them);
    :class:`KernelUnavailableError` when there is none for these sources on this machine."""
    return SimpleNamespace(
        name="aot", **{f: getattr(_kernel.aot().module, f) for f in ("check_step", "finish")}
    )


def select(observer_kernel: str) -> SimpleNamespace | None:
    """The compiled path for an observer on ``observer_kernel`` (``Observer.kernel``): the
    JIT's for ``"numba"``, the ahead-of-time module's for ``"aot"`` (the step of the
    observer's own kernel either way); or None: the Python path (the numpy reference
    kernel, the dense yardstick, or a path that cannot be built here)."""
    try:
        if observer_kernel == "numba":
            return compiled()
        if observer_kernel == "aot":
            return ahead_of_time()
    except KernelUnavailableError:
        return None
    return None

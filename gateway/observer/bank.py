"""The adaptation bank: certified gains over a parameter grid, all running, and the rule
that chooses the one whose innovations fit best, in Python and compiled (numba, or ahead of
time: ``gateway.observer.aot``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gateway.errors import ObserverFileError
from gateway.observer import kernel as _kernel
from gateway.observer.file import (
    BANK_DEFAULTS,
    BANK_SWITCH_DEFAULTS,
    ObserverFile,
    check_floors_held,
    frozen_nis,
)
from gateway.observer.jit import KernelUnavailableError, jit, numba_module
from gateway.observer.layout import nstates, power_column

#: A bank with sensor hypotheses changes hypothesis only when the new one's noise floor is
#: nearer (in log) to the probe's than the current one's by this much.
SENSOR_HYSTERESIS = math.log(1.25)
#: … and not before this many samples after a reset (the probe's average is that young).
PROBE_MIN_SAMPLES = 250
#: … nor while the probe's average is above this many times the highest level (after lost
#: samples, which it bridges by extrapolating the measurement: a spike, not a noise floor).
PROBE_MAX_RATIO = 20.0
#: The probe restarts (zero state, NIS 2) when a state exceeds this many times its scale
#: (|y| in m/s²): an extrapolation over lost samples, not a measurement.
PROBE_RESTART = 1e3


class _Bank:
    """Certified gains over a parameter grid, all running; the estimate is the member whose
    averaged NIS is lowest (switching only when it is below ``switch_ratio`` of the current
    one's in the first ``switch_window_s`` of excited road, below ``switch_ratio_settled``
    after it to leave the nominal parameters: a wrong ms, c0 shows from the first
    excitation, a damper-model error the members absorb drifts there over seconds; below
    ``switch_ratio_off_nominal`` after it between two members off the nominal parameters: a
    first move off nominal, taken on the first seconds of road, is refined as the averages
    settle; decided
    every ``decide_every`` samples, and never while the measured acceleration power is below
    ``excitation_min_mps2``², "frozen"). Each member's error dynamics are
    certified on its own for every duty cycle; the choice only selects an output, so no
    sequence of choices can destabilise an estimate. The parameters stay on the grid, so
    inside the box it was designed over.

    The members' states live in the observer's kernel state (:meth:`attach`): ``nis`` (K,)
    and ``xp``, ``x``, ``nu`` (K, ·) are views on it, ``excitation`` a value in it. The
    choice (:meth:`decide`) is :meth:`_decide` in Python with the numpy reference kernel,
    the same rule compiled (:func:`_decide_rule`, one numba call) with a compiled one: the
    same choices and state, bit for bit."""

    def __init__(self, observer_file: ObserverFile) -> None:
        cfg = {**BANK_DEFAULTS, **BANK_SWITCH_DEFAULTS, **observer_file.adaptation}
        self.parameters = [p for p, _ in observer_file.members]
        # the nominal member runs the file's main matrices (the same gain, unless edited)
        #: sensor hypotheses (``design.hypotheses``): each member's sensor, −1 the probe
        self.member_sensor = np.asarray(
            cfg.get("member_sensor", [0] * len(self.parameters)), dtype=int
        )
        self.noise_floor = np.log(np.asarray(cfg.get("noise_floor", [1.0]), dtype=float))
        # the decision's plain-float forms: the log noise floors, and each sensor
        # hypothesis's members in rising order (the probe's −1 among them)
        self._floors: list[float] = self.noise_floor.tolist()
        #: above this probe average the probe reads lost samples, not a sensor's noise
        self._floor_max = PROBE_MAX_RATIO * math.exp(max(self._floors))
        self._group: dict[int, list[int]] = {}
        for k, h in enumerate(self.member_sensor.tolist()):
            self._group.setdefault(h, []).append(k)
        self._sensor: list[int] = self.member_sensor.tolist()
        self.probe = int(cfg.get("probe", -1))
        self._probe_start = 0  # the sample the probe last (re)started at
        #: a restart of the probe keeps its average and age (see :meth:`restart_probe`)
        self.keep_probe_average = False
        #: the probe's state scale: |C| of its states is 1 / scale
        self._probe_scale = (
            1.0 / float(np.abs(observer_file.members[self.probe][1]["C"]).max())
            if self.probe >= 0
            else 1.0
        )
        mats = [
            {**m, **observer_file.matrices}
            if p == observer_file.parameters and self.member_sensor[i] == 0
            else m
            for i, (p, m) in enumerate(observer_file.members)
        ]
        self.matrices = mats
        self.alpha = min(1.0, observer_file.sample_time_s / float(cfg["nis_time_s"]))
        self.ratio = float(cfg["switch_ratio"])
        self.every = int(cfg["decide_every"])
        #: after this many excited decisions the threshold is ``switch_ratio_settled``
        self.window = round(
            float(cfg["switch_window_s"]) * observer_file.sample_rate_hz / self.every
        )
        self.ratio_settled = min(self.ratio, float(cfg["switch_ratio_settled"]))
        #: after the window, between two members off the nominal parameters (never
        #: stricter than ``switch_ratio``)
        self.ratio_off_nominal = max(self.ratio, float(cfg["switch_ratio_off_nominal"]))
        self.settle = round(float(cfg["settle_s"]) * observer_file.sample_rate_hz)
        self.exc_min = float(cfg["excitation_min_mps2"]) ** 2
        nominal = [i for i, p in enumerate(self.parameters) if p == observer_file.parameters]
        self.start = nominal[0] if nominal else 0
        #: the members of the nominal parameters (each sensor's): only a move away from
        #: them needs ``switch_ratio_settled`` after the window
        self.at_nominal = [p == observer_file.parameters for p in self.parameters]
        self._pack_rule(observer_file.nstates)
        if self.probe >= 0:
            check_floors_held("the observer", self._sensor, len(self._floors))
            if 1.0 - self.alpha == 1.0:
                raise ObserverFileError(frozen_nis("the observer", cfg["nis_time_s"]))
        #: the compiled form of :meth:`_decide` (:meth:`attach` with ``kernel``), or None
        self._rule: Any = None
        self.reset()

    def _pack_rule(self, n: int) -> None:
        """The compiled decision's constants and layout (:func:`_decide_rule`), for a bank
        of observers with n states."""
        H, K = len(self._floors), len(self.parameters)
        counts = np.bincount(self.member_sensor + 1, minlength=H + 1)
        self._consts = np.array(
            [
                self.exc_min,
                PROBE_RESTART * self._probe_scale,
                self.alpha,
                self._floor_max,
                self.ratio,
                self.ratio_settled,
                self.ratio_off_nominal,
                *self._floors,
            ]
        )
        self._layout = np.concatenate(
            [
                [2 * n + 2, power_column(n), self.probe, self.window, H, K],
                self.member_sensor,
                self.at_nominal,
                np.concatenate([[0], np.cumsum(counts)]),  # where each hypothesis's start
                np.argsort(self.member_sensor + 1, kind="stable"),  # its members, rising
            ]
        ).astype(np.int64)

    def attach(self, S: np.ndarray, *, kernel: str | None = None) -> None:
        """Views on the kernel's state array (a row per member); ``kernel``: a compiled
        kernel's name, to decide through :func:`_decide_rule` compiled the same way (when it
        can run here), else through :meth:`_decide`."""
        n = nstates(S)
        self._S = S
        self.xp, self.x, self.nu = S[:, :n], S[:, n : 2 * n], S[:, 2 * n : 2 * n + 2]
        self.nis = S[:, 2 * n + 2]
        self._power = (0, power_column(n))
        self._rule = compiled_decision(kernel) if kernel is not None else None

    @property
    def excitation(self) -> float:
        """Measured acceleration power, exponentially averaged (the kernel updates it)."""
        return float(self._S[self._power])

    @excitation.setter
    def excitation(self, value: float) -> None:
        self._S[self._power] = value

    def reset(self) -> None:
        self._probe_start = 0
        self.restarted = False  # the probe restarted by _decide: the kernel refreshes it
        self.sel = self.start
        self.samples = 0
        self.last_switch = 0
        self.frozen = False
        self.excited = 0  # decisions taken on an excited road (not frozen)

    def restart_probe(self, on_gap: bool = True) -> bool:
        """Restart the noise probe (zero state, NIS 2) if lost samples made it grow (it
        extrapolates y over them): True if it did (the observer then refreshes the
        kernel's ŷ and bound). With ``keep_probe_average`` (set by the loss bridging,
        ``gateway.observer.bridging``, which leaves the samples refilling the probe's history out
        of its average) its state restarts on every lost sample (``on_gap``: a zero
        history, which cannot grow) and its average and age are kept."""
        pr = self.probe
        if pr < 0:
            return False
        if self.keep_probe_average:
            if not on_gap or not np.any(self.xp[pr]):
                return False
            self.xp[pr], self.x[pr] = 0.0, 0.0
            return True
        if np.abs(self.xp[pr]).max() < PROBE_RESTART * self._probe_scale:
            return False
        self.xp[pr], self.x[pr], self.nis[pr] = 0.0, 0.0, 2.0
        self._probe_start = self.samples
        return True

    def decide(self) -> None:
        """The choice (:meth:`_decide`), compiled when :meth:`attach` said so: the same
        choice and the same state (``sel``, ``last_switch``, ``excited``, ``frozen``,
        ``restarted``, the probe's start and row), in one call."""
        rule = self._rule
        if rule is None:
            self._decide()
            return
        (
            self.sel,
            self.last_switch,
            self.excited,
            self._probe_start,
            self.frozen,
            self.restarted,
        ) = rule(
            self._S,
            self._consts,
            self._layout,
            self.samples,
            self._probe_start,
            self.sel,
            self.excited,
            self.last_switch,
            self.restarted,
            self.keep_probe_average,
        )

    def _decide(self) -> None:
        """The choice, on plain floats (a list of K NIS values: a few µs, where numpy calls
        on (K,) arrays cost ten times that; the same comparisons, so the same choice)."""
        nis = self.nis.tolist()
        self.frozen = self.excitation < self.exc_min or not all(map(math.isfinite, nis))
        if self.frozen:
            return
        self.excited += 1
        pr = self.probe
        self.restarted = self.restart_probe(on_gap=False)
        if self.restarted:
            nis = self.nis.tolist()
        sensor, group = self._sensor, self._group
        start = min(self._probe_start, self.samples)
        if pr >= 0 and self.samples - start >= PROBE_MIN_SAMPLES:
            # the sensor hypothesis of nearest noise floor, then its best member; the probe's
            # average without its start value 2: (NIS − 2 β)/(1 − β), β = (1 − α)^samples
            beta = (1.0 - self.alpha) ** (self.samples - start)
            floor = (nis[pr] - 2.0 * beta) / (1.0 - beta)
            level, floors = math.log(max(floor, 1e-12)), self._floors
            dist = [abs(level - f) for f in floors]
            current = sensor[self.sel]
            hyp = min(range(len(dist)), key=dist.__getitem__)  # the first of the nearest
            # far above every level: the probe's prediction across lost samples, not noise
            known = floor < self._floor_max
            if known and hyp != current and dist[hyp] < dist[current] - SENSOR_HYSTERESIS:
                self.sel = min(group[hyp], key=nis.__getitem__)
                self.last_switch = self.samples
                return
        if pr >= 0:
            mine = sensor[self.sel]
            best = min(group[mine], key=nis.__getitem__)
        else:
            best = min(range(len(nis)), key=nis.__getitem__)
        ratio = self.ratio
        if self.excited > self.window:  # after the window: leave nominal only on a clear
            if self.at_nominal[self.sel]:  # advantage, refine an off-nominal choice sooner
                ratio = self.ratio_settled
            elif not self.at_nominal[best]:
                ratio = self.ratio_off_nominal
        if best != self.sel and nis[best] < ratio * nis[self.sel]:
            self.sel = best
            self.last_switch = self.samples

    def state(self) -> str:
        if self.frozen:
            return "frozen"
        return "adapting" if self.samples - self.last_switch < self.settle else "converged"


#: :func:`_decide_rule`'s constants (``_Bank._consts``): the floats, then the H log noise
#: floors; and the layout (``_Bank._layout``): these, then each member's sensor hypothesis
#: (K), whether it is at the nominal parameters (K), where the members of each hypothesis
#: h = −1 (the probe) … H − 1 start among the members rising by hypothesis (H + 2), those (K)
(
    _C_EXC_MIN,
    _C_RESTART,
    _C_ALPHA,
    _C_FLOOR_MAX,
    _C_RATIO,
    _C_RATIO_SETTLED,
    _C_RATIO_OFF_NOMINAL,
    _C_FLOORS,
) = range(8)
_L_NIS, _L_POWER, _L_PROBE, _L_WINDOW, _L_H, _L_K, _L_SENSOR = range(7)


def _first_smallest(S: Any, nis: int, L: Any, h: int) -> int:
    """``min(group[h], key=nis.__getitem__)``: the first member of hypothesis h (rising) of
    the smallest NIS (a later one only if smaller)."""
    starts = _L_SENSOR + 2 * L[_L_K]  # hypothesis h's members: L[starts + h + 1] onwards
    members = starts + L[_L_H] + 2
    first, stop = L[starts + h + 1], L[starts + h + 2]
    best: int = L[members + first]
    for i in range(first + 1, stop):
        k = L[members + i]
        if S[k, nis] < S[best, nis]:
            best = k
    return best


def _decide_rule(
    S: Any,
    C: Any,
    L: Any,
    samples: int,
    probe_start: int,
    sel: int,
    excited: int,
    last_switch: int,
    restarted: bool,
    keep: bool,
) -> tuple[int, int, int, int, bool, bool]:
    """:meth:`_Bank._decide` with its ``restart_probe(on_gap=False)``, comparison for
    comparison, for numba (:func:`compiled_decision`), on the kernel's state ``S`` (the
    probe's row restarted in place), the bank's constants ``C`` and layout ``L``, its state
    (``keep``: ``keep_probe_average``); returns ``(sel, last_switch, excited, probe_start,
    frozen, restarted)`` (``restarted`` as given when frozen, as there). Python's float
    ``** int`` is libm's pow (here ``** float``, not numba's multiplications); ``min(…,
    key=…)`` the first of the smallest (``<``); ``max(v, c)`` keeps v unless c > v."""
    K, H = L[_L_K], L[_L_H]
    nis, pr = L[_L_NIS], L[_L_PROBE]
    frozen = S[0, L[_L_POWER]] < C[_C_EXC_MIN]
    for k in range(K):
        if not math.isfinite(S[k, nis]):
            frozen = True
    if frozen:
        return sel, last_switch, excited, probe_start, True, restarted
    excited += 1
    restarted = False
    if pr >= 0 and not keep:
        n = (nis - 2) // 2
        for j in range(n):
            if not abs(S[pr, j]) < C[_C_RESTART]:  # max |x̂⁻| < bound fails (NaN too)
                restarted = True
        if restarted:
            for j in range(2 * n):
                S[pr, j] = 0.0
            S[pr, nis] = 2.0
            probe_start = samples
    start = probe_start if probe_start < samples else samples
    sensor = _L_SENSOR
    if pr >= 0 and samples - start >= PROBE_MIN_SAMPLES:
        beta = (1.0 - C[_C_ALPHA]) ** float(samples - start)
        floor = (S[pr, nis] - 2.0 * beta) / (1.0 - beta)
        v = floor
        if v < 1e-12:
            v = 1e-12
        level = math.log(v)
        hyp = 0
        d_hyp = abs(level - C[_C_FLOORS])
        for h in range(1, H):
            d = abs(level - C[_C_FLOORS + h])
            if d < d_hyp:
                hyp, d_hyp = h, d
        current = L[sensor + sel]
        d_current = abs(level - C[_C_FLOORS + (current if current >= 0 else current + H)])
        if floor < C[_C_FLOOR_MAX] and hyp != current and d_hyp < d_current - SENSOR_HYSTERESIS:
            return _FIRST_SMALLEST(S, nis, L, hyp), samples, excited, probe_start, False, restarted
    if pr >= 0:
        best = _FIRST_SMALLEST(S, nis, L, L[sensor + sel])
    else:
        best = 0
        for k in range(1, K):
            if S[k, nis] < S[best, nis]:
                best = k
    ratio = C[_C_RATIO]
    if excited > L[_L_WINDOW]:
        if L[sensor + K + sel] != 0:
            ratio = C[_C_RATIO_SETTLED]
        elif L[sensor + K + best] == 0:
            ratio = C[_C_RATIO_OFF_NOMINAL]
    if best != sel and S[best, nis] < ratio * S[sel, nis]:
        sel, last_switch = best, samples
    return sel, last_switch, excited, probe_start, False, restarted


_FIRST_SMALLEST: Any = _first_smallest  # numba's inlined form once compiled
_DECIDE: Any = None


def compiled_decision(kernel: str = "numba") -> Any:
    """:func:`_decide_rule` compiled: on the ``"aot"`` kernel the ahead-of-time module's
    (``gateway.observer.aot``, without numba; None if the module has none), else numba's JIT
    (``gateway.observer.jit.jit``: one signature, cached on disk), once per process on first use
    (the first bank observer on a compiled kernel); None when numba cannot run here. One
    of the functions a compiled daemon runs."""
    global _DECIDE, _FIRST_SMALLEST
    if kernel == "aot":
        try:
            return getattr(_kernel.aot().module, "decide", None)
        except KernelUnavailableError:
            return None
    if _DECIDE is None:
        try:
            numba = numba_module()
        except KernelUnavailableError:
            return None
        _FIRST_SMALLEST = numba.njit(inline="always", nogil=True, error_model="numpy")(
            _first_smallest
        )
        _DECIDE = jit(decision_signature(numba), _decide_rule)
    return _DECIDE


def decision_signature(numba: Any) -> Any:
    """The numba signature of :func:`_decide_rule`."""
    f8, i8, b1 = numba.float64, numba.int64, numba.boolean
    return numba.types.Tuple((i8, i8, i8, i8, b1, b1))(
        f8[:, ::1], f8[::1], i8[::1], i8, i8, i8, i8, i8, b1, b1
    )

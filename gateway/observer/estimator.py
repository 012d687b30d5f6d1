"""The runtime observer: an :class:`~gateway.observer.file.ObserverFile` run sample by
sample, its state, its health.

State (:meth:`Observer.snapshot`, :meth:`Observer.restore`): everything the observer carries
from one sample to the next, every member of an adaptation bank included, as one
:class:`ObserverState`; the loop undoes steps and re-steps late frames with it and never
touches the observer's arrays. A gain other than M for one sample (the gain switched on
loss, ``gateway.observer.bridging``): ``step(…, gain=K)``, ``K`` one per member.

Arithmetic (``gateway.observer.kernel``): every gain, one or a bank's
(``gateway.observer.bank``), steps in one state array, a row per member, through a compiled
kernel (numba) or the numpy reference; ``kernel=`` (or ``$DAMPER_GATEWAY_KERNEL``) chooses,
both are deterministic and agree to rounding.

Health (:meth:`Observer.health`): the normalized innovation squared
``NISₖ = νₖᵀ S⁻¹ νₖ`` (``νₖ = yₖ − C x̂ₖ⁻``, S the design's innovation covariance, so
E NIS = 2 when the data fit the design), exponentially averaged over ``NIS_TIME_S``; the
estimated accelerometer offsets; the model parameters in use and the adaptation's state.
"""

from __future__ import annotations

import hashlib
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.model import Parameters
from gateway.observer import asymmetry as _asymmetry
from gateway.observer import kernel as _kernel
from gateway.observer import layout as _layout
from gateway.observer.bank import _Bank
from gateway.observer.file import ObserverFile
from gateway.observer.reference import REFERENCE
from gateway.util.arrays import FloatArray

#: Time constant of the exponential average of the normalized innovation squared.
NIS_TIME_S = 0.5
#: Adaptation states reported by :meth:`Observer.health`.
ADAPTATION_STATES = ("off", "adapting", "converged", "frozen")


@dataclass(frozen=True)
class Health:
    """How far to trust the estimate now (:meth:`Observer.health`).

    ``nis``: normalized innovation squared ``νᵀ S⁻¹ ν``, exponentially averaged over
    ``NIS_TIME_S``; ≈ 2 when the measurements fit the design (two accelerometers), larger
    when they do not (a sensor fault, a plant or sensor the design did not expect).
    ``offsets_mps2``: estimated (sprung, unsprung) accelerometer offsets (0, 0 without
    offset states). ``parameters``: the model parameters in use (nominal, or adapted).
    ``adaptation``: one of ``ADAPTATION_STATES``.
    """

    nis: float
    offsets_mps2: tuple[float, float]
    parameters: dict[str, float]
    adaptation: str


class ObserverState:
    """Everything an :class:`Observer` carries between samples (:meth:`Observer.snapshot`).

    One copy of the kernel's state array (``gateway.observer.kernel``, a row per member) with views
    on it: with an adaptation bank of K members ``x_prior``, ``x`` (K, n), ``innovation``
    (K, 2), ``nis`` (K,) hold every member and ``bank`` the choice (selected member,
    excitation, samples, last switch, frozen, the sample the noise probe started at);
    without one K = 1 is dropped (``x`` (n,) …) and ``bank`` is None. It stays valid while
    the observer runs on (unless handed back to :meth:`Observer.snapshot` as ``into``);
    treat its arrays as read-only: :meth:`_replace` makes a changed copy (as a named
    tuple's).
    """

    __slots__ = ("asymmetry", "bank", "buffer", "samples")

    def __init__(
        self,
        buffer: np.ndarray,
        samples: int,
        bank: tuple[int, float, int, int, bool, int, int] | None = None,
        asymmetry: tuple[Any, ...] = (),
    ) -> None:
        self.buffer = buffer  #: the kernel's state array, copied
        self.samples = samples
        self.bank = bank
        self.asymmetry = asymmetry  #: the asymmetry estimator's (``gateway.observer.asymmetry``)

    def _cols(self, start: int, stop: int) -> np.ndarray:
        v = self.buffer[:, start:stop]
        return v if self.bank is not None else v[0]

    @property
    def _n(self) -> int:
        return _layout.nstates(self.buffer)

    @property
    def x_prior(self) -> np.ndarray:
        return self._cols(0, self._n)

    @property
    def x(self) -> np.ndarray:
        return self._cols(self._n, 2 * self._n)

    @property
    def innovation(self) -> np.ndarray:
        return self._cols(2 * self._n, 2 * self._n + 2)

    @property
    def nis(self) -> Any:
        nis = self.buffer[:, 2 * self._n + 2]
        return nis if self.bank is not None else float(nis[0])

    def _replace(self, **changes: Any) -> ObserverState:
        """A copy with some fields changed (``x_prior``, ``x``, ``innovation``, ``nis``,
        ``samples``, ``bank``)."""
        buf, n = self.buffer.copy(), self._n
        K = buf.shape[0]
        for name, (a, b) in {
            "x_prior": (0, n),
            "x": (n, 2 * n),
            "innovation": (2 * n, 2 * n + 2),
            "nis": (2 * n + 2, 2 * n + 3),
        }.items():
            if name in changes:
                buf[:, a:b] = np.asarray(changes.pop(name), dtype=float).reshape(K, b - a)
        bank = changes.pop("bank", self.bank)
        if bank is not None:
            buf[0, _layout.power_column(n)] = bank[1]  # the excitation lives in the array
        samples = changes.pop("samples", self.samples)
        if changes:
            raise TypeError(f"ObserverState has no field {next(iter(changes))!r}")
        return ObserverState(buf, samples, bank, self.asymmetry)


def _innovation_cov(observer_file: ObserverFile) -> np.ndarray:
    """The design's innovation covariance; for files without one, the sensor noise alone."""
    if "S" in observer_file.matrices:
        return observer_file.matrices["S"]
    noise = observer_file.design.get("noise_rms_mps2", (0.05, 0.05))
    return np.diag(np.asarray(noise, dtype=float) ** 2)


class Observer:
    """Runs an :class:`ObserverFile`: sample by sample with :meth:`step`, or over arrays.

    >>> obs = Observer(ObserverFile.load())
    >>> force = obs.step(sprung_accel, unsprung_accel, duty_cycle)   # doctest: +SKIP

    ``kernel``: the arithmetic (``gateway.observer.kernel``): ``"aot"`` compiled ahead of time,
    ``"numba"`` its JIT, ``"reference"`` numpy, ``"auto"`` (default, or
    ``$DAMPER_GATEWAY_KERNEL``) the first of these that can run.
    Every gain, a bank's members or the file's one, steps in one state array; a single gain
    is a bank of one.
    """

    #: the public, read-only results of the last sample (the selected member's with a bank),
    #: views on the kernel's state: ``x`` x̂ₖ, ``x_prior`` x̂ₖ₊₁⁻, ``innovation`` νₖ; they
    #: follow the observer (copy one to keep it); change them only through :meth:`step`,
    #: :meth:`skip`, :meth:`reset` and :meth:`restore`.
    x: np.ndarray
    x_prior: np.ndarray
    innovation: np.ndarray

    def __init__(self, observer_file: ObserverFile, *, kernel: str | None = None) -> None:
        self.file = observer_file
        m = observer_file.matrices
        self.F, self.G, self.B_phi, self.M = m["F"], m["G"], m["B_phi"][:, 0], m["M"]
        self.C, self.Gamma, self.H = m["C"], m["Gamma"][0], m["H"][0]
        self._x0 = np.zeros(observer_file.nstates) if observer_file.x0 is None else observer_file.x0
        self.samples = 0
        self._offsets = observer_file.offset_states
        self._bank: _Bank | None = _Bank(observer_file) if observer_file.members else None
        if self._bank is not None:
            mats = self._bank.matrices
            S_inv = [np.linalg.inv(mm["S"]) for mm in mats]
            alpha = alpha_exc = self._bank.alpha
        else:
            mats = [m]
            S_inv = [np.linalg.inv(_innovation_cov(observer_file))]
            alpha = min(1.0, observer_file.sample_time_s / NIS_TIME_S)
            alpha_exc = alpha
        choice = _kernel.select(kernel)
        self.kernel: str = choice.kernel.name  #: the arithmetic in use
        self._k = choice.kernel
        self._stacked = _layout.stack(mats, S_inv, alpha, alpha_exc)
        self._P = _shared(self.kernel, choice.kernel.pack(self._stacked))
        self._K = len(mats)
        n = observer_file.nstates
        self._S = _layout.new_state(self._K, np.asarray(self._x0, dtype=float))
        choice.kernel.refresh(self._P, self._S)
        # max |x̂⁻|, kept by the kernel
        self._bound: FloatArray = self._S[0, _layout.bound_column(n) :][:1]
        self._nogain = np.zeros((0, n, 2))
        self._step_k, self._skip_k = choice.kernel.step, choice.kernel.skip
        if self._bank is not None:
            compiled = self.kernel != REFERENCE.name
            self._bank.attach(self._S, kernel=self.kernel if compiled else None)
        self._sel = self._bank.sel if self._bank is not None else 0
        #: the damper asymmetry identified online and added to F̂ (``gateway.observer.asymmetry``)
        self.asymmetry = _asymmetry.for_file(
            observer_file.parameters, observer_file.sample_time_s, observer_file.adaptation, "file"
        )
        self._select()

    @property
    def sample_time_s(self) -> float:
        return self.file.sample_time_s

    @property
    def members(self) -> list[tuple[Parameters, dict[str, np.ndarray]]]:
        """The (parameters, matrices) of every gain that runs, in the order of the gains
        :meth:`step` takes: the bank's members, or the file's own matrices alone."""
        if self._bank is not None:
            return list(zip(self._bank.parameters, self._bank.matrices, strict=True))
        return [(self.file.parameters, self.file.matrices)]

    @property
    def nis(self) -> float:
        """The selected member's exponentially averaged νᵀ S⁻¹ ν."""
        return float(self._S[self._sel, 2 * self.file.nstates + 2])

    @property
    def force_n(self) -> float:
        """The force estimate F̂ₖ = H x̂ₖ after the last sample (the selected member's H)."""
        return float(self._k.output(self._P, self._S, self._sel)) + self.asymmetry.correction()

    def innovation_for(self, sprung_accel: float, unsprung_accel: float) -> tuple[float, float]:
        """The innovation ``y − C x̂⁻`` this measurement would have (the selected member's),
        without taking it: a plausibility check before :meth:`step` (which takes exactly
        this ν; ``C x̂⁻`` is kept by the kernel, so this is a read)."""
        y0, y1 = self._yhat.tolist()
        return (sprung_accel - y0, unsprung_accel - y1)

    def bounded(self, limit: float) -> bool:
        """Every predicted state of every member finite and below ``limit`` in magnitude
        (NaN and infinity compare False): the divergence check. The prediction is computed
        from the estimate (x̂ₖ₊₁⁻ = F x̂ₖ + …), so a non-finite estimate shows in it too.
        (The kernel keeps max |x̂⁻|: a read.)"""
        return self._bound.item() < limit

    def snapshot(self, into: ObserverState | None = None) -> ObserverState:
        """The state after the last sample, for :meth:`restore`: one copy of the kernel's
        state array (into the buffer of ``into``, an earlier snapshot of this observer that
        is no longer needed, when given: no allocation)."""
        b = self._bank
        bank = (
            None
            if b is None
            else (
                b.sel,
                b.excitation,
                b.samples,
                b.last_switch,
                b.frozen,
                b._probe_start,
                b.excited,
            )
        )
        asym = self.asymmetry.state()
        if into is not None and into.buffer.shape == self._S.shape:
            np.copyto(into.buffer, self._S)
            into.samples, into.bank, into.asymmetry = self.samples, bank, asym
            return into
        return ObserverState(self._S.copy(), self.samples, bank, asym)

    def restore(self, state: ObserverState) -> None:
        """Go back to a :meth:`snapshot`: the next step continues from exactly there."""
        b = self._bank
        if (b is None) != (state.bank is None):
            raise ValueError(
                "restore: a bank observer's state given to a single-gain one"
                if b is None
                else "restore: the state is not of this observer's bank"
            )
        if state.buffer.shape != self._S.shape:
            raise ValueError("restore: the state is not of this observer's bank")
        np.copyto(self._S, state.buffer)
        self._k.refresh(self._P, self._S)  # ŷ and the bound, whatever _replace changed
        self.samples = state.samples
        self.asymmetry.set_state(state.asymmetry)
        if b is not None:
            (b.sel, _, b.samples, b.last_switch, b.frozen, b._probe_start, b.excited) = state.bank  # type: ignore[misc]
            if b.sel != self._sel:
                self._sel = b.sel
                self._select()

    def _select(self) -> None:
        """Bind the public views to the selected member's column."""
        n, k = self.file.nstates, self._sel
        S = self._S
        self.x_prior, self.x, self.innovation = S[k, :n], S[k, n : 2 * n], S[k, 2 * n : 2 * n + 2]
        self.asymmetry.bind(self.x)
        c = _layout.yhat_column(n)
        self._yhat = S[k, c : c + 2]

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Restart from ``x0`` (the file's initial state when None)."""
        x0 = self._x0 if x0 is None else np.asarray(x0, dtype=float).reshape(self.file.nstates)
        _layout.reset_state(self._S, np.asarray(x0, dtype=float))
        self._k.refresh(self._P, self._S)
        self.samples = 0
        self.asymmetry.reset()
        if self._bank is not None:
            self._bank.reset()
            self._sel = self._bank.sel
        self._select()

    def health(self) -> Health:
        """The trust indicators of the estimate after the last sample (see :class:`Health`)."""
        off = self._offsets
        offsets = (float(self.x[off[0]]), float(self.x[off[1]])) if len(off) == 2 else (0.0, 0.0)
        bank = self._bank
        if bank is None:
            return Health(
                nis=self.nis,
                offsets_mps2=offsets,
                parameters=self.file.parameters.as_dict(),
                adaptation="off",
            )
        return Health(
            nis=self.nis,
            offsets_mps2=offsets,
            parameters=bank.parameters[bank.sel].as_dict(),
            adaptation=bank.state(),
        )

    def _gain(self, gain: np.ndarray) -> np.ndarray:
        """A gain argument as the kernel takes it: (1 | K, n, 2), contiguous float64."""
        n = self.file.nstates
        g = np.ascontiguousarray(gain, dtype=float)
        if g.ndim == 2:
            g = g.reshape(1, n, 2)
        if g.ndim != 3 or g.shape[1:] != (n, 2) or g.shape[0] not in (1, self._K):
            raise ValueError(
                f"step: gain of shape {np.shape(gain)}: expected ({self._K}, {n}, 2) or ({n}, 2)"
            )
        return g

    def step(
        self,
        sprung_accel: float,
        unsprung_accel: float,
        duty_cycle: float,
        *,
        gain: np.ndarray | None = None,
    ) -> float:
        """Take one sample (m/s², m/s², 0..1); return the force estimate F̂ₖ (N) at that sample.

        ``gain``: correct this sample with ``K`` instead of the designed M (``x̂ₖ = x̂ₖ⁻ + K νₖ``),
        one (n, 2) gain per member of :attr:`members` stacked (K, n, 2), or one for all
        ((1, n, 2) or (n, 2)) — the gain switched on loss; the next sample is back on M.
        With a bank every member steps; the one whose innovations fit best (lowest
        averaged NIS) gives the estimate.
        """
        force: float = self._step_k(
            self._P,
            self._S,
            self._nogain if gain is None else self._gain(gain),
            sprung_accel,
            unsprung_accel,
            duty_cycle,
            self._sel,
        )
        return self.after_step(force, duty_cycle)

    def after_step(self, force: float, duty_cycle: float) -> float:
        """What follows the kernel's step in :meth:`step` (the loop's compiled path calls
        the kernel itself, then this): the sample counted, the bank's choice when due, the
        hooks on the new estimate (the asymmetry); returns F̂ₖ."""
        self.samples += 1
        b = self._bank
        if b is not None:
            b.samples += 1
            if b.samples % b.every == 0 and self._decide():
                force = self._k.output(self._P, self._S, self._sel)
        return self.asymmetry.step(force, duty_cycle)

    def _decide(self) -> bool:
        """The bank's choice, every ``decide_every`` samples; True if it changed."""
        b = self._bank
        assert b is not None
        b.decide()
        if b.restarted:
            b.restarted = False
            self._k.refresh(self._P, self._S)
        if b.sel == self._sel:
            return False
        self._sel = b.sel
        self._select()
        return True

    def skip(self, duty_cycle: float) -> None:
        """Bridge one missing sample: propagate the model with no measurement update."""
        self._skip_k(self._P, self._S, duty_cycle)
        b = self._bank
        if b is not None and b.probe >= 0 and b.restart_probe():
            self._k.refresh(self._P, self._S)
        self.asymmetry.skip(duty_cycle)

    def run(self, accel: np.ndarray, duty_cycle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimate over arrays: ``accel`` (n, 2), ``duty_cycle`` (n,) → force (n,) and states
        (n, nstates).

        Row k uses samples 0..k only, exactly as :meth:`step` called n times (bit for bit).
        """
        accel = np.ascontiguousarray(accel, dtype=float).reshape(-1, 2)
        duty_cycle = np.ascontiguousarray(duty_cycle, dtype=float).reshape(-1)
        if len(duty_cycle) != len(accel):
            raise ValueError(f"run: {len(accel)} accelerations but {len(duty_cycle)} duty cycles")
        N = len(accel)
        force = np.empty(N)
        states = np.empty((N, self.file.nstates))
        run, P, S, g = self._k.run, self._P, self._S, self._nogain
        b = self._bank
        if b is None:
            run(P, S, g, accel, duty_cycle, 0, force, states)
            self.samples += N
            return self.asymmetry.run(force, states, duty_cycle), states
        t = 0
        while t < N:  # up to the next decision, the selection fixed
            stop = min(N, t + b.every - b.samples % b.every)
            run(
                P, S, g, accel[t:stop], duty_cycle[t:stop], self._sel, force[t:stop], states[t:stop]
            )
            b.samples += stop - t
            self.samples += stop - t
            if b.samples % b.every == 0 and self._decide():
                force[stop - 1] = self._k.output(P, S, self._sel)
                states[stop - 1] = self.x
            t = stop
        return self.asymmetry.run(force, states, duty_cycle), states


#: The packed parameters of the observers alive, by kernel and content: the corners of one
#: observer file step on one copy (the kernels only read it), so that four corners pull one
#: bank's parameters (about 100 kB for 60 members) through the caches each sample, not four.
_PACKED: weakref.WeakValueDictionary[tuple[Any, ...], np.ndarray] = weakref.WeakValueDictionary()


def _shared(kernel: str, P: Any) -> Any:
    """``P``, or the equal array (same bits) an observer alive already steps on."""
    if not isinstance(P, np.ndarray):
        return P  # the reference's stacked matrices
    raw = P.tobytes()
    key = (kernel, P.dtype.str, P.shape, hashlib.blake2b(raw, digest_size=16).digest())
    have = _PACKED.get(key)
    if have is not None and have.tobytes() == raw:
        return have
    _PACKED[key] = P
    return P

"""A gain switched on loss: the observer's correction after missing samples, from the
error covariance the gap leaves.

The designed gain M is right for a filter that sees every sample; after a gap its error
covariance has grown, and M corrects that error only at the pace of the slow error poles
(≈ 0.994 a sample: velocities integrated from accelerations lose the gap's increment for
good). With the design's own noise model (the observer file's ``design``: road-velocity
and ER-force-rate PSDs, body-force rms and bandwidth, sensor noise; ``W``, ``V`` by the
exact Van Loan discretization), the gap is propagated and the samples after it are
corrected with the Kalman gain of the propagated covariance, until the covariance is
within ``RETURN_FACTOR`` r of the designed filter's steady state ``P̄`` *in every
direction* (``P ⪯ r P̄``, i.e. ``λ_max(P̄⁻¹ P) ≤ r``); the designed M from then on (the
Kalman gain is optimal for the design's noise model only; the designed gain is the one
certified and verified on the plant, so it takes over as soon as that is safe)::

    gap (n samples)   P ← F P Fᵀ + W                       (the observer predicts: skip)
    each sample       P⁻ = F P Fᵀ + W,  S = C P⁻ Cᵀ + V,  K = P⁻ Cᵀ S⁻¹,
                      x̂ = x̂⁻ + K (y − C x̂⁻),   P = (I − K C) P⁻ (I − K C)ᵀ + K V Kᵀ
                      until P ⪯ r P̄, then M (P is no longer computed)
    P̄ = (I − M C)(F P̄ Fᵀ + W)(I − M C)ᵀ + M V Mᵀ

Why the ordering and not a scalar size: the states are in different units (m, m/s, N,
m/s²), and a trace is the force states' variance alone; it is back near P̄ long before
the velocity error a gap leaves is, which M would then correct at 0.994 a sample. Why the
return is safe: the covariance map of the designed gain, Φ(P) = A P Aᵀ + Q with
A = (I − M C) F, is monotone and Φ(r P̄) = r P̄ − (r − 1) Q ⪯ r P̄, so from P ⪯ r P̄
the designed filter's covariance stays below r P̄ and decays to P̄. The Kalman gain is
the least covariance of any gain (P_KF ⪯ P̄), so the recursion gets there.

With an adaptation bank every member keeps its own covariance (its own F, C, M, W from
its parameters) and gets its own Kalman gain (``PER_MEMBER``): the switched step applies
to every member (``Observer.step(…, gain=K)`` with K stacked (members, n, 2)), so the
choice between members stays a choice between equally bridged estimates, whichever
member is selected. The return to M is decided for all members at once (every member
within r P̄).

The corners of a vehicle run one observer file: what depends on the file alone (each
member's W, every P̄ and its factor) is computed once per process and shared read-only
(keyed on the values it is computed from), each corner keeping its own covariance.

``W`` is the design's per-sample process noise (white inputs of one-sided PSD q held over
the sample, rms √(q/2T), as ``design.lmi`` discretizes them; the estimation model of the
file's states: body force, sensor model, accelerometer offsets), ``V`` the sensor noise.
Observer files without that noise model, or with another state layout, get interpolation
and prediction only (:func:`loss_gain` returns None).
"""

from __future__ import annotations

import functools
import hashlib
from typing import Any, cast

import numpy as np
import scipy.linalg

from gateway.model import QuarterCar, SensorDynamics, estimation_model
from gateway.observer.file import BANK_DEFAULTS
from gateway.util.arrays import FloatArray

#: back to the designed gain once P ⪯ RETURN_FACTOR · P̄ (every member): the bound on the
#: error covariance the designed filter is left with, which it then brings back to P̄
RETURN_FACTOR = 1.5
#: with an adaptation bank, keep a covariance per member (else the nominal member's only,
#: its gain applied to every member)
PER_MEMBER = True
_DESIGN_KEYS = (
    "road_velocity_psd",
    "er_force_psd",
    "body_force_rms",
    "body_force_bandwidth",
    "noise_rms_mps2",
)


def _digest(*arrays: np.ndarray) -> bytes:
    """A key for the values of ``arrays`` (shapes, types and bytes)."""
    h = hashlib.blake2b(digest_size=20)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.shape}{a.dtype.str};".encode())
        h.update(a.data)
    return h.digest()


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.flags.writeable = False
    return arrays


#: P̄ and L⁻¹ of a stack of designed filters, by :func:`_digest` of (F, C, M, W, V): the
#: corners of one observer file compute them once (the same bits)
_STEADY_STATE: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
_SHARED_MAX = 16


def _steady_state(
    F: np.ndarray, C: np.ndarray, M: np.ndarray, W: np.ndarray, V: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """P̄ of every member (the designed filter's steady state, symmetrised) and L⁻¹ with
    P̄ = L Lᵀ; ``numpy.linalg.LinAlgError`` if a P̄ is not positive definite."""
    key = _digest(F, C, M, W, V)
    have = _STEADY_STATE.get(key)
    if have is None:
        n = F.shape[-1]
        Ae = np.eye(n) - _mm(M, C)
        P_bar = np.stack(
            [
                scipy.linalg.solve_discrete_lyapunov(
                    Ae[i] @ F[i], Ae[i] @ W[i] @ Ae[i].T + M[i] @ V @ M[i].T
                )
                for i in range(len(F))
            ]
        )
        P_bar = 0.5 * (P_bar + _t(P_bar))
        L_inv = np.linalg.inv(np.linalg.cholesky(P_bar))
        have = _frozen(P_bar, L_inv)  # type: ignore[assignment]
        _keep(_STEADY_STATE, key, have, _SHARED_MAX)
    return have  # type: ignore[return-value]


def _inv2(S: np.ndarray) -> FloatArray:
    """Inverses of a stack of 2 × 2 matrices (K, 2, 2), in closed form."""
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    return cast(FloatArray, _t(S[:, ::-1, ::-1]) * (_SIGN / det[:, None, None]))


_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def _mm(a: np.ndarray, b: np.ndarray) -> FloatArray:
    return cast(FloatArray, np.matmul(a, b))


def _t(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


class LossGain:
    """The covariance bookkeeping of one corner's observer across gaps, for each of its
    K gains (stacked: ``F`` (K, n, n), ``C`` (K, 2, n), ``M`` (K, n, 2), ``W`` (K, n, n),
    ``V`` (2, 2)). Raises ``numpy.linalg.LinAlgError`` if a designed filter's steady-state
    covariance P̄ is not positive definite (the file's M does not stabilise its model)."""

    def __init__(
        self,
        F: np.ndarray,
        C: np.ndarray,
        M: np.ndarray,
        W: np.ndarray,
        V: np.ndarray,
    ) -> None:
        n = F.shape[-1]
        self.F, self.C, self.M, self.W, self.V = F, C, M, W, V
        self._Ft, self._Ct = np.ascontiguousarray(_t(F)), np.ascontiguousarray(_t(C))
        #: P̄ (read-only: shared by the corners of one observer file) and L⁻¹ with
        #: P̄ = L Lᵀ: P ⪯ r P̄ ⇔ r I − L⁻¹ P L⁻ᵀ ⪰ 0 (a Cholesky factor exists)
        self.P_bar, self._L_inv = _steady_state(F, C, M, W, V)
        self._L_inv_t = np.ascontiguousarray(_t(self._L_inv))
        self._I = np.eye(n)
        self.P: np.ndarray | None = None  #: None: P ⪯ r P̄, the designed gains in use
        self._prior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        S_bar = self._prior_of(self.P_bar)[2]
        self._s_bar = np.diagonal(S_bar, axis1=1, axis2=2)
        #: the bank's NIS weights S̄⁻¹ (members' file S), set by loss_gain for a bank
        self._S_bar_inv: np.ndarray | None = None
        self._scale: tuple[float, float] | None = (1.0, 1.0)
        self.switched = 0  #: samples corrected with the Kalman gain so far
        #: the inverse innovation covariance S⁻¹ of the last switched sample
        self.S_inv_now = _inv2(S_bar)
        #: a bank's NIS average: its weight a sample (None: no bank, or not one P per member)
        self.nis_alpha: float | None = None
        #: the observer's members these gains are for (None: all, in order); the others
        #: (a bank's other sensor hypotheses, its noise probe) keep their own M, ``M_all``
        self.rows: np.ndarray | None = None
        self.M_all: np.ndarray | None = None
        #: the members' states these covariances are of, (K, n) indices into the
        #: observer's ``n_full`` (None: all, in order): each member's active states (a bank
        #: with sensor hypotheses pads its members with decoupled zeros), then some of its
        #: decoupled ones up to the common n, carried as P = I, K = 0 (F, C, M zero there)
        self.states: np.ndarray | None = None
        #: a bank's noise probe (its member index; None: none): after a gap its next
        #: ``probe_refill`` samples (its difference's order) are left out of its average
        self.probe: int | None = None
        self.probe_refill = 0
        self.probe_alpha = 0.0
        self._probe_C: np.ndarray | None = None  # its C and S⁻¹
        self._probe_S_inv: np.ndarray | None = None
        self._refill = 0
        #: a bank of sensor hypotheses: the bank and each covered member's sensor model
        #: (the plausibility gate widens by the selected model's members only)
        self.bank: Any = None
        self.member_kind: np.ndarray | None = None
        self._scale_kind: int | None = None
        #: how many of each member's ``states`` are active (the rest: P = I, K = 0)
        self.n_active = np.full(len(F), n)
        self.n_full = n

    def _prior_of(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The next sample's prior covariance P⁻ = F P Fᵀ + W, P⁻Cᵀ and the innovation
        covariance S = C P⁻ Cᵀ + V, every member."""
        Pp = _mm(_mm(self.F, P), self._Ft) + self.W
        PCt = _mm(Pp, self._Ct)
        return Pp, PCt, _mm(self.C, PCt) + self.V

    def _next_prior(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._prior is None:
            self._prior = self._prior_of(self.P_bar if self.P is None else self.P)
        return self._prior

    def ratios(self, P: np.ndarray) -> np.ndarray:
        """λ_max(P̄⁻¹ P) of every member: how many times the design's steady state the
        covariance is in its worst direction (1 for P̄)."""
        R = _mm(_mm(self._L_inv, P), self._L_inv_t)
        return np.linalg.eigvalsh(0.5 * (R + _t(R)))[:, -1]

    def within(self, P: np.ndarray, r: float) -> bool:
        """P ⪯ r P̄ for every member (a Cholesky factorization of r I − L⁻¹ P L⁻ᵀ, with
        a little slack: cheaper than the eigenvalues of :meth:`ratios`)."""
        R = _mm(_mm(self._L_inv, P), self._L_inv_t)
        limit = r * (1.0 + 1e-9)
        if np.diagonal(R, axis1=1, axis2=2).max() >= limit:  # a diagonal ≤ 0: no factor
            return False
        try:
            np.linalg.cholesky(limit * self._I - 0.5 * (R + _t(R)))
        except np.linalg.LinAlgError:
            return False
        return True

    def innovation_scale(self) -> tuple[float, float]:
        """How much larger the next innovation's variance is than in steady state, per
        channel (the largest over the members of the selected member's sensor model, with
        a bank of sensor hypotheses; 1 when P = P̄): the plausibility gate widens with the
        uncertainty a gap or a fault left, so a prediction that drifted while the
        measurements were refused is caught up with, not refused for good."""
        kind = None
        if self.bank is not None and self.member_kind is not None:
            kind = int(self.bank.member_sensor[self.bank.sel])
        if self._scale is None or kind != self._scale_kind:
            S = self._next_prior()[2]
            r = np.diagonal(S, axis1=1, axis2=2) / self._s_bar
            if kind is not None and np.any(self.member_kind == kind):
                r = r[self.member_kind == kind]
            top = r.max(axis=0)
            self._scale = (max(1.0, float(top[0])), max(1.0, float(top[1])))
            self._scale_kind = kind
        return self._scale

    @property
    def active(self) -> bool:
        """The samples now go through :meth:`step`: a gap's covariance not yet back, or the
        noise probe's history not yet refilled after one."""
        return self.P is not None or self._refill > 0

    def _hand_back(self) -> None:
        self.P = None
        self._scale, self._prior = (1.0, 1.0), None

    def reset(self) -> None:
        self._hand_back()
        self._refill = 0

    def save(self) -> tuple[np.ndarray | None, int]:
        """The bookkeeping now, for :meth:`restore` (re-stepping a late frame)."""
        return self.P, self._refill

    def restore(self, saved: tuple[np.ndarray | None, int]) -> None:
        self.P, self._refill = saved
        self._scale = None if self.P is not None else (1.0, 1.0)
        self._prior = None

    def gap(self, n: int) -> None:
        """``n`` samples missing (the observer predicted over them): ``P ← F P Fᵀ + W``;
        the noise probe's next ``probe_refill`` samples are left out of its average."""
        P = self.P_bar if self.P is None else self.P
        F, Ft, W = self.F, _t(self.F), self.W
        for _ in range(n):
            P = _mm(_mm(F, P), Ft) + W
        self.P = P
        self._scale, self._prior = None, None
        if n > 0 and self.probe is not None:
            self._refill = self.probe_refill

    def step(
        self,
        observer: Any,
        sprung_accel: float,
        unsprung_accel: float,
        u: float,
        *,
        noise_scale: float = 1.0,
    ) -> float:
        """``observer.step`` with this sample's switched gains, the bank's NIS kept fair.

        A bank selects the member of lowest averaged NIS, ``q = νᵀ S̄⁻¹ ν`` with S̄ its
        steady-state innovation covariance; after a gap the innovation's covariance is
        ``S = C P⁻ Cᵀ + V`` (larger, and by how much differs from member to member), so
        q would count the gap against the members most uncertain and not against the
        worst fit. The average takes ``q = νᵀ S⁻¹ ν`` instead (χ²₂ for the member that
        fits, gap or not): the stored average is offset before the step by
        α/(1 − α) (q_S − q_S̄), which the bank's own update nis ← nis + α (q_S̄ − nis)
        turns into nis + α (q_S − nis), on the same sample its choice is made.

        ``noise_scale``: the sensor noise this sample is taken with, × V (≥ 1: the recent
        innovations larger than the steady state's, a noise burst not yet over)."""
        K = self.gain(noise_scale)
        alpha = self.nis_alpha
        fair = K is not None and alpha is not None and alpha < 1.0 and self._S_bar_inv is not None
        if self._refill > 0 and self.probe is not None:
            self._refill -= 1
            self._hold_probe(observer, sprung_accel, unsprung_accel)
        if fair:
            assert alpha is not None and self._S_bar_inv is not None
            nis_now = observer._bank.nis  # views on the kernel's state: changed in place
            y = np.array((sprung_accel, unsprung_accel))
            rows = self.rows
            xp = observer._bank.xp if rows is None else observer._bank.xp[rows]
            if self.states is not None:
                ix = np.broadcast_to(self.states, (len(xp), self.states.shape[-1]))
                xp = xp[np.arange(len(xp))[:, None], ix]
            nu = y - _mm(self.C, xp[:, :, None])[:, :, 0]
            S_inv = self.S_inv_now
            q = np.einsum("ki,kij,kj->k", nu, S_inv - self._S_bar_inv, nu)
            if rows is not None:  # the other members' averages as they are
                full = np.zeros(len(nis_now))
                full[rows] = q
                q = full
            nis_now += alpha / (1.0 - alpha) * q
        return float(observer.step(sprung_accel, unsprung_accel, u, gain=K))

    def _hold_probe(self, observer: Any, sprung_accel: float, unsprung_accel: float) -> None:
        """Leave this sample out of the noise probe's average: after a gap its innovation
        is the difference over a history with the gap's samples extrapolated (or zeroed, if
        the probe restarted), thousands of times the noise floor it measures. The stored
        average is set to (nis − α q)/(1 − α), which the bank's update nis ← nis + α (q −
        nis) brings back to nis; the probe's age (the bank's de-biasing and its minimum
        age) counts only the samples it averaged."""
        bank = observer._bank  # its views on the kernel's state: changed in place
        p, a = self.probe, self.probe_alpha
        assert p is not None and self._probe_C is not None and self._probe_S_inv is not None
        nu = np.array((sprung_accel, unsprung_accel)) - self._probe_C @ bank.xp[p]
        q = float(nu @ self._probe_S_inv @ nu)
        bank.nis[p] = (bank.nis[p] - a * q) / (1.0 - a)
        bank._probe_start += 1

    def gain(self, noise_scale: float = 1.0) -> np.ndarray | None:
        """The observer's gains for this sample (one (n, 2) per member, stacked): the
        :meth:`kalman` gains on the members and states they cover, the designed M on the
        others; None: the designed M for all."""
        K = self.kalman(noise_scale)
        if K is None:
            return None
        if self.states is not None:  # back to the members' padded states (zero rows)
            full = np.zeros((len(K), self.n_full, 2))
            full[np.arange(len(K))[:, None], self.states] = K
            K = full
        if self.rows is None or self.M_all is None:
            return K
        out = self.M_all.copy()
        out[self.rows] = K
        return out

    def kalman(self, noise_scale: float = 1.0) -> np.ndarray | None:
        """The gains for this sample, (K, n, 2): every member's Kalman gain while a gap's
        covariance is not yet within ``RETURN_FACTOR`` · P̄ in every direction (any
        member), else None (the designed M). ``noise_scale`` b: the sample's sensor noise
        is b V (S = C P⁻ Cᵀ + b V)."""
        if self.P is None:
            return None
        Pp, PCt, S = self._next_prior()
        if noise_scale != 1.0:
            S = S + (noise_scale - 1.0) * self.V
        S_inv = self.S_inv_now = _inv2(S)
        K = _mm(PCt, S_inv)
        # P = (I − K C) P⁻, with the Kalman gain the same as P⁻ − K S Kᵀ and as Joseph's
        P = Pp - _mm(K, _t(PCt))
        P = 0.5 * (P + _t(P))
        if self.within(P, RETURN_FACTOR):
            self._hand_back()
        else:
            self.P = P
            self._scale, self._prior = None, None
        self.switched += 1
        return K


def _input_psd(d: dict[str, Any]) -> list[float]:
    """One-sided PSDs of the estimation model's inputs (the design's order, see
    ``design.spec``): road velocity, ER-force rate, body-force rate, offset drifts."""
    psd = [float(d["road_velocity_psd"]), float(d["er_force_psd"])]
    if float(d["body_force_rms"]) > 0:
        psd.append(4.0 * float(d["body_force_bandwidth"]) * float(d["body_force_rms"]) ** 2)
    if float(d.get("offset_drift", 0.0)) > 0:
        psd += [2.0 * float(d["offset_drift"]) ** 2] * 2
    return psd


def _embedding(names: tuple[str, ...], own: tuple[str, ...]) -> np.ndarray | None:
    """Where a member's design-model states ``own`` sit among the file's ``names``: by name,
    and the member's own others (its sensor's, ``sensor_*``) in order on the file's
    ``aux_*`` states (``design.hypotheses.reorder_pad``); None if they do not fit."""
    aux = iter(i for i, s in enumerate(names) if s.startswith("aux_") and s not in own)
    try:
        return np.array([names.index(s) if s in names else next(aux) for s in own])
    except StopIteration:
        return None


@functools.lru_cache(maxsize=256)
def _discrete_model(
    params: Any, sensor: Any, bandwidth: float | None, offsets: bool, T: float
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """The estimation model's state names, Ad and Ed at sample time T (the corners of a
    vehicle share one observer file: computed once)."""
    est = estimation_model(QuarterCar(params), bandwidth, offsets=offsets, sensor=sensor)
    Ad, _, Ed = est.discretize(T)
    Ad.flags.writeable = Ed.flags.writeable = False
    return est.state_names, Ad, Ed


#: :func:`_member_noise` by the values it is computed from: once for a vehicle's corners
_MEMBER_NOISE: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray] | None] = {}
_MISSING = object()


def _member_noise(
    observer_file: Any, params: Any, m: dict[str, np.ndarray], *, sensor: Any
) -> tuple[np.ndarray, np.ndarray] | None:
    """W of one gain on the file's n states and the member's active states (those of its
    design model: decoupled zeros elsewhere): its parameters' and sensor's estimation
    model, checked against its F (read-only arrays, shared by the corners of one file)."""
    d = observer_file.design
    bw = float(d["body_force_bandwidth"]) if float(d["body_force_rms"]) > 0 else None
    T = 1.0 / observer_file.sample_rate_hz
    offsets = float(d.get("offset_drift", 0.0)) > 0
    names = tuple(observer_file.state_names)
    psd = tuple(_input_psd(d))
    key = (params, sensor, bw, offsets, T, names, psd, _digest(m["F"], m["M"]))
    have = _MEMBER_NOISE.get(key, _MISSING)
    if have is not _MISSING:
        return have  # type: ignore[return-value]
    found = _member_noise_of(params, sensor, bw, offsets, T, names, np.asarray(psd), m)
    noise = None if found is None else _frozen(*found)
    _keep(_MEMBER_NOISE, key, noise, 64 * _SHARED_MAX)
    return noise  # type: ignore[return-value]


def _keep(cache: dict[Any, Any], key: Any, value: Any, most: int) -> None:
    """``cache[key] = value``, the oldest entry dropped first beyond ``most`` (safe with
    threads building observers at once: another thread's drop is not an error)."""
    while len(cache) >= most:
        try:
            cache.pop(next(iter(cache)), None)
        except (StopIteration, RuntimeError):  # emptied, or changed while read
            break
    cache[key] = value


def _member_noise_of(
    params: Any,
    sensor: Any,
    bw: float | None,
    offsets: bool,
    T: float,
    names: tuple[str, ...],
    psd: np.ndarray,
    m: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray] | None:
    own, Ad, Ed = _discrete_model(params, sensor, bw, offsets, T)
    where = _embedding(names, own)
    if where is None:
        return None
    P = np.zeros((len(names), len(own)))
    P[where, np.arange(len(own))] = 1.0
    Ad, Ed = P @ Ad @ P.T, P @ Ed
    if psd.size != Ed.shape[1] or not np.allclose(m["F"], Ad, rtol=1e-6, atol=1e-9):
        return None
    Ew = Ed * np.sqrt(psd / (2.0 * T))
    W = Ew @ Ew.T
    if not np.all(np.isfinite(W)) or np.any(m["M"][np.setdiff1d(np.arange(len(names)), where)]):
        return None
    return 0.5 * (W + W.T), np.sort(where)


def _member_sensors(observer: Any) -> list[Any]:
    """The sensor model of every member the observer runs (a bank with sensor hypotheses:
    its ``adaptation.sensors[member_sensor]``; None for the noise probe)."""
    f = observer.file
    bank = getattr(observer, "_bank", None)
    if bank is None or "sensors" not in f.adaptation:
        return [getattr(f, "sensor", None)] * len(observer.members)
    models = [SensorDynamics.from_mapping(s) for s in f.adaptation["sensors"]]
    return [None if i < 0 else models[i] for i in bank.member_sensor]


def _attach_probe(gain: LossGain, bank: Any, probe: dict[str, np.ndarray]) -> None:
    """The noise probe's refill after a gap: its difference's order (the probe's states
    hold the innovation and the last ``order`` ones, sprung and unsprung); the bank keeps the
    probe's average and age when it restarts the probe over a gap (``keep_probe_average``):
    the samples that refill its history are left out of the average here."""
    F = probe["F"]
    used = np.flatnonzero(np.any(F, axis=0) | np.any(F, axis=1) | np.any(probe["C"], axis=0))
    gain.probe = int(bank.probe)
    gain.probe_refill = max(1, int(used.max()) // 2)  # its last state: the sprung νₖ₋ₒᵣ
    gain.probe_alpha = float(bank.alpha)
    gain._probe_C = probe["C"]
    gain._probe_S_inv = np.linalg.inv(probe["S"])
    bank.keep_probe_average = True


def loss_gain(observer: Any, *, per_member: bool = PER_MEMBER) -> LossGain | None:
    """The :class:`LossGain` of an :class:`~gateway.observer.estimator.Observer`, or None if
    its design lacks the noise model or its states are not the design model's (then gaps
    are bridged by interpolation and prediction only).

    With an adaptation bank: one covariance per member (``per_member``, the default), every
    sensor hypothesis's members included, each on its own active states (its design
    model's: the ideal sensor's 8, a first-order low-pass's 10, a second-order one's 12;
    the padded ones are decoupled zeros, P̄ singular over them); the noise probe (no
    model) keeps its own M. Without ``per_member``: the nominal member's covariance
    alone, its gain applied to the members of the same sensor model."""
    observer_file = observer.file
    d = getattr(observer_file, "design", None) or {}
    if any(k not in d for k in _DESIGN_KEYS):
        return None
    try:
        everyone = observer.members
        sensors = _member_sensors(observer)
        bank = getattr(observer, "_bank", None)
        kind = None if bank is None else np.asarray(bank.member_sensor)
        if kind is None or not np.any(kind != 0):
            rows = None
        elif per_member:  # every member with a model (the probe has none)
            rows = np.flatnonzero(kind >= 0)
        else:
            rows = np.flatnonzero(kind == kind[0])
        covered = list(range(len(everyone))) if rows is None else [int(i) for i in rows]
        members = covered if per_member else covered[:1]
        if any(not np.any(everyone[i][1]["M"]) or np.any(everyone[i][1]["G"]) for i in members):
            return None
        found = [_member_noise(observer_file, *everyone[i], sensor=sensors[i]) for i in members]
        noise_of = [w for w in found if w is not None]
        if len(noise_of) != len(members):
            return None
        noise = np.asarray(d["noise_rms_mps2"], dtype=float).reshape(-1)
        if noise.size == 1:
            noise = np.repeat(noise, 2)
        n_full = everyone[0][1]["F"].shape[-1]
        active = [a for _, a in noise_of]
        size = max(len(a) for a in active)
        # each member's active states, then (up to the largest count) some of its decoupled
        # ones, as unit-variance white noise (F = 0, C = 0, M = 0 there: P = I, K = 0)
        states = np.stack(
            [
                np.concatenate([a, np.setdiff1d(np.arange(n_full), a)[: size - len(a)]])
                for a in active
            ]
        )
        mats = [everyone[i][1] for i in members]
        F = np.stack([m["F"][np.ix_(ix, ix)] for m, ix in zip(mats, states, strict=True)])
        C = np.stack([m["C"][:, ix] for m, ix in zip(mats, states, strict=True)])
        M = np.stack([m["M"][ix] for m, ix in zip(mats, states, strict=True)])
        W = np.stack([w[np.ix_(ix, ix)] for (w, _), ix in zip(noise_of, states, strict=True)])
        for j, a in enumerate(active):
            W[j, np.arange(len(a), size), np.arange(len(a), size)] = 1.0
        gain = LossGain(F, C, M, W, np.diag(noise**2))
        if size < n_full or not np.all(states == np.arange(n_full)):
            gain.states, gain.n_full = states, n_full
            gain.n_active = np.array([len(a) for a in active])
        if rows is not None:
            gain.rows = rows  # one gain for all of them without per_member: broadcast
            gain.M_all = np.stack([m["M"] for _, m in everyone])
            if kind is not None:
                gain.bank, gain.member_kind = bank, kind[np.asarray(members)]
        adaptation = getattr(observer_file, "adaptation", None) or {}
        if bank is not None and bank.probe >= 0:
            _attach_probe(gain, bank, everyone[bank.probe][1])
        if len(members) > 1 and adaptation.get("mode") == "bank":
            nis_time_s = float({**BANK_DEFAULTS, **adaptation}["nis_time_s"])
            if all("S" in everyone[i][1] for i in members):
                gain.nis_alpha = min(1.0, observer_file.sample_time_s / nis_time_s)
                gain._S_bar_inv = np.linalg.inv(np.stack([everyone[i][1]["S"] for i in members]))
        return gain
    except (ValueError, np.linalg.LinAlgError, KeyError, TypeError):
        return None

"""The nonlinear plant, integrated accurately, and what its sensors would read.

RK4 at ``scenario.plant_rate_hz`` (10 kHz by default: the wheel-hop mode at ≈ 35 Hz gives
ω·h ≈ 0.02, so the local error is ~1e-10 of the state) with the road sampled exactly at the
RK4 stage times and the duty cycle held between accelerometer samples, as a PWM driver
holds it (shifted by the actuator delay, to the plant step).

The real damper (``scenario.damper``) adds to the model's force a rebound/compression
asymmetry of c0 and a Bouc–Wen (or Dahl) hysteretic force, an extra state w::

    Fd = k0·x1 + c0·s(v)·v + Fer + fh·w,    v = x2 − x4
    ẇ  = (v/δ)·(1 − |w|ⁿ·(γ + β·sign(v·w)))

and the sensors (``scenario.sensors``) read ``y_k = LP(z̈)(t_k − d) + b + β_k + LP(n)_k``:
the true accelerations at every plant step through a Butterworth low-pass (bilinear
transform pre-warped at the cut-off, so −3 dB exactly there), delayed by d (linear
interpolation between plant steps), plus offset, random-walk drift and the sensing
element's white noise (``noise_rms_mps2`` over the band 0 … fs/2) through the same low-pass.

:class:`Plant` is the one path from a scenario to measurements and truth, one sample at a
time: :func:`simulate` runs it over a whole scenario into arrays, the bus emulator sends
each sample as it comes. :class:`PlantStepper` is its integrator.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.signal

from gateway.model import STATE_NAMES, QuarterCar
from gateway.sim.effects import DamperModel, SensorEffects
from gateway.sim.scenario import Scenario
from gateway.util.tables import dataframe


class PlantStepper:
    """Integrates the plant ``ẋ = A x + B u tanh(Γx) + E żr`` (and, with a real damper,
    its asymmetry and hysteresis state w = x[5]) with fixed-step RK4 in plain floats."""

    def __init__(
        self, model: QuarterCar, x0: np.ndarray | None = None, damper: DamperModel | None = None
    ) -> None:
        p = model.params
        self._k = (p.ks, p.kt, p.k0, p.c0, p.k1, p.c1, p.fc, p.tau, p.ms, p.mus)
        self.damper = damper = damper or DamperModel()
        self.nstates = 6 if damper.hysteretic else 5
        self.x = [0.0] * self.nstates if x0 is None else [float(v) for v in x0]
        if len(self.x) != self.nstates:
            raise ValueError(f"x0: expected {self.nstates} states, got {len(self.x)}")
        self._ideal = damper.ideal
        if damper.ideal:
            self._f = self._f_model
        else:
            self._cr, self._cc = p.c0 * damper.rebound, p.c0 * damper.compression
            self._fh = damper.hysteresis_force_n if damper.hysteretic else 0.0
            self._hyst = (
                1.0 / damper.hysteresis_deflection_m,
                damper.hysteresis_beta,
                damper.hysteresis_gamma,
                damper.hysteresis_exponent,
            )
            self._f = self._f_real

    # the model's own damper: Fd = k0·x1 + c0·v + Fer
    def _f_model(self, x: list[float], u: float, zr_dot: float) -> tuple[float, ...]:
        ks, kt, k0, c0, k1, c1, fc, tau, ms, mus = self._k
        x1, x2, x3, x4, x5 = x
        dv = x2 - x4
        fd = k0 * x1 + c0 * dv + x5
        return (
            dv,
            (-ks * x1 - fd) / ms,
            x4 - zr_dot,
            (ks * x1 + fd - kt * x3) / mus,
            (fc * u * math.tanh(k1 * x1 + c1 * dv) - x5) / tau,
        )

    def _f_real(self, x: list[float], u: float, zr_dot: float) -> tuple[float, ...]:
        ks, kt, _, _, k1, c1, fc, tau, ms, mus = self._k
        x1, x2, x3, x4, x5 = x[:5]
        dv = x2 - x4
        fd = self.force(x)
        out = (
            dv,
            (-ks * x1 - fd) / ms,
            x4 - zr_dot,
            (ks * x1 + fd - kt * x3) / mus,
            (fc * u * math.tanh(k1 * x1 + c1 * dv) - x5) / tau,
        )
        if self.nstates == 5:
            return out
        return (*out, self.hysteresis_rate(dv, x[5]))

    def hysteresis_rate(self, v: float, w: float) -> float:
        """ẇ = (v/δ)·(1 − |w|ⁿ·(γ + β·sign(v·w)))."""
        inv_delta, beta, gamma, n = self._hyst
        s = 1.0 if v * w > 0 else (-1.0 if v * w < 0 else 0.0)
        rate: float = v * inv_delta * (1.0 - abs(w) ** n * (gamma + beta * s))
        return rate

    def force(self, x: Sequence[float]) -> float:
        """The real damper force Fd (N) of a state."""
        _, _, k0, c0, *_ = self._k
        dv = x[1] - x[3]
        if self._ideal:
            return k0 * x[0] + c0 * dv + x[4]
        c = self._cr if dv > 0 else self._cc
        return k0 * x[0] + c * dv + x[4] + (self._fh * x[5] if self.nstates == 6 else 0.0)

    def accelerations(self, x: Sequence[float]) -> tuple[float, float]:
        """The true [z̈s, z̈us] of a state."""
        ks, kt, *_, ms, mus = self._k
        fd = self.force(x)
        return (-ks * x[0] - fd) / ms, (ks * x[0] + fd - kt * x[2]) / mus

    def advance(
        self,
        u: float | Sequence[float],
        zr_dot: np.ndarray,
        h: float,
        accel_out: list[tuple[float, float]] | None = None,
    ) -> None:
        """Advance ``len(zr_dot) // 2`` RK4 steps of length ``h``.

        ``zr_dot`` holds the road velocity at ``t, t + h/2, t + h, …`` (2·steps + 1 values);
        ``u`` is one duty cycle for every step or one per step. With ``accel_out`` the true
        accelerations at the end of each step are appended to it.
        """
        x = self.x
        f = self._f
        us: Sequence[float] = (u,) * (len(zr_dot) // 2) if isinstance(u, (int, float)) else u
        for i in range(0, len(zr_dot) - 1, 2):
            uj = us[i // 2]
            r0, r1, r2 = zr_dot[i], zr_dot[i + 1], zr_dot[i + 2]
            k1 = f(x, uj, r0)
            k2 = f([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)], uj, r1)
            k3 = f([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)], uj, r1)
            k4 = f([a + h * b for a, b in zip(x, k3, strict=True)], uj, r2)
            x = [
                a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e)
                for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
            ]
            if accel_out is not None:
                accel_out.append(self.accelerations(x))
        self.x = x


class SensorAxis:
    """One accelerometer's dynamics at the plant step h: Butterworth low-pass, then delay."""

    def __init__(self, cutoff_hz: float | None, order: int, delay_s: float, h: float) -> None:
        self.sos: list[tuple[float, ...]] = []
        if cutoff_hz is not None:
            nyquist = 0.5 / h
            if cutoff_hz >= nyquist:
                raise ValueError(
                    f"sensor cut-off {cutoff_hz:g} Hz is not below the plant's "
                    f"Nyquist frequency {nyquist:g} Hz (raise plant_rate_hz)"
                )
            self.sos = [
                tuple(map(float, row))
                for row in scipy.signal.butter(order, cutoff_hz, fs=1.0 / h, output="sos")
            ]
        self._z = [[0.0, 0.0] for _ in self.sos]
        self.lag = delay_s / h  #: delay in plant steps
        self._hist: deque[float] = deque(maxlen=math.ceil(self.lag) + 2)

    def feed(self, a: float) -> None:
        """Take the true acceleration at the next plant step."""
        # direct form II transposed
        for (b0, b1, b2, _, a1, a2), z in zip(self.sos, self._z, strict=True):
            y = b0 * a + z[0]
            z[0] = b1 * a - a1 * y + z[1]
            z[1] = b2 * a - a2 * y
            a = y
        self._hist.append(a)

    def read(self) -> float:
        """The sensor's output now: the filtered signal ``lag`` plant steps ago (the first
        value before the start)."""
        hist = self._hist
        pos = len(hist) - 1 - self.lag
        if pos <= 0:
            return hist[0]
        i = int(pos)
        frac = pos - i
        return hist[i] if frac == 0.0 else hist[i] + frac * (hist[i + 1] - hist[i])


@dataclass
class Excitation:
    """What drives the plant over a scenario, precomputed: duty cycle and road on the sample
    grid, road velocity at every RK4 stage time, sensor noise and drift."""

    time_s: np.ndarray
    duty_cycle: np.ndarray
    road_m: np.ndarray
    road_velocity_fine: np.ndarray  #: at t, t + h/2, t + h, … (2·m per sample)
    noise: np.ndarray  #: (n, 2) sensor noise, m/s²
    substeps: int
    h: float
    drift: np.ndarray | None = None  #: (n, 2) random-walk bias β_k, m/s²

    def road_velocity(self, k: int) -> np.ndarray:
        """The road velocity values RK4 needs from sample k to k + 1."""
        m = self.substeps
        return self.road_velocity_fine[2 * m * k : 2 * m * (k + 1) + 1]


def band_limited_noise(noise: np.ndarray, dt: float, cutoff_hz: float, order: int) -> np.ndarray:
    """White sensor noise (band 0 … 1/2dt) through the sensor's analog Butterworth low-pass:
    its exact frequency response applied to the whole sequence (FFT; circular, which keeps
    the result stationary)."""
    b, a = scipy.signal.butter(order, 2 * math.pi * cutoff_hz, analog=True)
    f = np.fft.rfftfreq(len(noise), dt)
    _, H = scipy.signal.freqs(b, a, worN=2 * math.pi * f)
    return np.fft.irfft(np.fft.rfft(noise) * H, len(noise))


def excitation(scenario: Scenario) -> Excitation:
    fs, m = scenario.sample_rate_hz, scenario.substeps
    n = round(scenario.duration_s * fs) + 1
    dt = 1.0 / fs
    h = dt / m
    fine = np.arange(2 * m * (n - 1) + 1) * (h / 2.0)  # RK4 stage times
    zr_fine, zr_dot_fine = scenario.road.sample(fine)
    t = np.arange(n) * dt
    rng = np.random.default_rng(scenario.seed + 7919)
    noise = scenario.noise_rms_mps2 * rng.standard_normal((n, 2))
    for i, (cut, order) in enumerate(
        zip(scenario.sensors.cutoff_hz, scenario.sensors.order, strict=True)
    ):
        if cut is not None:
            noise[:, i] = band_limited_noise(noise[:, i], dt, cut, order)
    sigma = np.asarray(scenario.sensors.drift_mps2_per_sqrt_s)
    drift = np.zeros((n, 2))
    if np.any(sigma):
        steps = np.random.default_rng(scenario.seed + 104729).standard_normal((n - 1, 2))
        drift[1:] = np.cumsum(steps * sigma * math.sqrt(dt), axis=0)
    return Excitation(
        t, scenario.duty.sample(t), zr_fine[:: 2 * m][:n].copy(), zr_dot_fine, noise, m, h, drift
    )


@dataclass(frozen=True)
class PlantSample:
    """What the plant gives at one sample instant."""

    time_s: float
    accel: tuple[float, float]  #: measured [z̈s, z̈us], m/s², what goes on the bus
    accel_true: tuple[float, float]  #: the true accelerations
    force_n: float  #: the real damper force (hysteresis, asymmetry included)
    road_m: float
    duty_cycle: float  #: the command u_k (held to the next sample)
    duty_applied: float  #: what the damper applies now: u(t_k − d_a)
    state: tuple[float, ...]  #: the plant state (5, or 6 with the hysteresis w)


class Plant:
    """A scenario's plant and sensors, one sample at a time: :meth:`sample` is sample k,
    :meth:`advance` integrates to k + 1 under the command ``duty_cycle[k]``.

    >>> plant = Plant(load_scenario("iso-c"))                  # doctest: +SKIP
    >>> while not plant.done:
    ...     s = plant.sample(); send(s.accel, s.force_n); plant.advance()
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.model = QuarterCar(scenario.parameters)
        self.ex = ex = excitation(scenario)
        self.stepper = PlantStepper(self.model, damper=scenario.damper)
        sens: SensorEffects = scenario.sensors
        self.axes = [
            SensorAxis(sens.cutoff_hz[i], sens.order[i], sens.delay_s[i], ex.h) for i in range(2)
        ]
        self._offset = sens.offset_mps2
        self._lag = scenario.actuator_delay_s / ex.h  # actuator delay, in plant steps
        #: whether the sensors need every plant step (a low-pass or a delay), or only samples
        self._every_step = any(ax.sos or ax.lag for ax in self.axes)
        self.k = 0
        self._feed(self.stepper.accelerations(self.stepper.x))

    @property
    def samples(self) -> int:
        return len(self.ex.time_s)

    @property
    def done(self) -> bool:
        return self.k >= self.samples

    @property
    def time_s(self) -> np.ndarray:
        return self.ex.time_s

    @property
    def duty_cycle(self) -> np.ndarray:
        """The commanded duty cycle at each sample (what the controller sends)."""
        return self.ex.duty_cycle

    def _feed(self, a: tuple[float, float]) -> None:
        self.axes[0].feed(a[0])
        self.axes[1].feed(a[1])

    def _applied(self, j: int) -> float:
        """The duty cycle the damper applies over plant step j: the command of ``t_j − d_a``."""
        idx = math.floor((j - self._lag) / self.ex.substeps + 1e-9)
        return float(self.ex.duty_cycle[max(idx, 0)])

    def sample(self) -> PlantSample:
        """Sample k: measurements, truth and command."""
        k, ex, x = self.k, self.ex, self.stepper.x
        noise, drift = ex.noise[k], ex.drift[k] if ex.drift is not None else (0.0, 0.0)
        a_s, a_us = (
            float(ax.read() + b + d + n)
            for ax, b, d, n in zip(self.axes, self._offset, drift, noise, strict=True)
        )
        return PlantSample(
            float(ex.time_s[k]),
            (a_s, a_us),
            self.stepper.accelerations(x),
            self.stepper.force(x),
            float(ex.road_m[k]),
            float(ex.duty_cycle[k]),
            self._applied(k * ex.substeps),
            tuple(x),
        )

    def advance(self) -> None:
        """Integrate from sample k to k + 1 (nothing after the last sample)."""
        k, ex = self.k, self.ex
        if k + 1 < self.samples:
            m = ex.substeps
            if self._lag == 0.0:
                u: float | list[float] = float(ex.duty_cycle[k])
            else:
                u = [self._applied(k * m + i) for i in range(m)]
            if self._every_step:
                accel: list[tuple[float, float]] = []
                self.stepper.advance(u, ex.road_velocity(k), ex.h, accel)
                for a in accel:
                    self._feed(a)
            else:
                self.stepper.advance(u, ex.road_velocity(k), ex.h)
                self._feed(self.stepper.accelerations(self.stepper.x))
        self.k += 1


@dataclass
class Simulation:
    """One simulated run: everything sampled at the accelerometer instants ``time_s``."""

    scenario: Scenario
    time_s: np.ndarray
    states: np.ndarray  #: (n, 5) true plant state (the model's five)
    accel_true: np.ndarray  #: (n, 2) true [z̈s, z̈us]
    accel: np.ndarray  #: (n, 2) measured: sensor dynamics, offset, drift, noise
    duty_cycle: np.ndarray  #: (n,) u commanded, held from time_s[k] to time_s[k + 1]
    road_m: np.ndarray  #: (n,) road displacement zr
    force_n: np.ndarray  #: (n,) the real damper force Fd
    duty_applied: np.ndarray | None = None  #: (n,) u at the damper (actuator delay)
    hysteresis_w: np.ndarray | None = None  #: (n,) Bouc–Wen state w, if any

    def columns(self) -> dict[str, np.ndarray]:
        """The columns ``damper-gateway simulate`` writes, in order: the sensor input
        ``estimate`` reads (time, the two measured accelerations, u), then the truth."""
        cols = {
            "time_s": self.time_s,
            "sprung_accel_mps2": self.accel[:, 0],
            "unsprung_accel_mps2": self.accel[:, 1],
            "duty_cycle": self.duty_cycle,
            "true_damper_force_n": self.force_n,
            "road_m": self.road_m,
            "true_sprung_accel_mps2": self.accel_true[:, 0],
            "true_unsprung_accel_mps2": self.accel_true[:, 1],
            "applied_duty_cycle": (
                self.duty_cycle if self.duty_applied is None else self.duty_applied
            ),
        }
        cols.update({f"true_{name}": self.states[:, i] for i, name in enumerate(STATE_NAMES)})
        if self.hysteresis_w is not None:
            cols["true_hysteresis_w"] = self.hysteresis_w
        return cols

    def to_dataframe(self) -> Any:
        """:meth:`columns` as a :class:`pandas.DataFrame` (needs pandas)."""
        return dataframe(self.columns())


def simulate(scenario: Scenario) -> Simulation:
    """Run :class:`Plant` over a whole scenario."""
    plant = Plant(scenario)
    n = plant.samples
    nx = plant.stepper.nstates
    states = np.empty((n, nx))
    accel_true = np.empty((n, 2))
    accel = np.empty((n, 2))
    force = np.empty(n)
    applied = np.empty(n)
    while not plant.done:
        k = plant.k
        s = plant.sample()
        states[k], accel_true[k], accel[k] = s.state, s.accel_true, s.accel
        force[k], applied[k] = s.force_n, s.duty_applied
        plant.advance()
    return Simulation(
        scenario,
        plant.time_s,
        states[:, :5],
        accel_true,
        accel,
        plant.duty_cycle,
        plant.ex.road_m,
        force,
        applied,
        states[:, 5] if nx == 6 else None,
    )

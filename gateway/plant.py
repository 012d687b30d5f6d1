"""The nonlinear plant, integrated accurately, and what its sensors would read.

RK4 at ``scenario.plant_rate_hz`` (10 kHz by default: the wheel-hop mode at ≈ 35 Hz gives
ω·h ≈ 0.02, so the local error is ~1e-10 of the state) with the road sampled exactly at the
RK4 stage times and the duty cycle held between accelerometer samples, as a PWM driver
holds it. :class:`PlantStepper` advances one sample at a time (for the bus emulator);
:func:`simulate` runs a whole scenario into arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.model import QuarterCar
from gateway.scenarios import Scenario


class PlantStepper:
    """Integrates ``ẋ = A x + B u tanh(Γx) + E żr`` with fixed-step RK4 in plain floats."""

    def __init__(self, model: QuarterCar, x0: np.ndarray | None = None) -> None:
        p = model.params
        self._k = (p.ks, p.kt, p.k0, p.c0, p.k1, p.c1, p.fc, p.tau, p.ms, p.mus)
        self.x = [0.0] * 5 if x0 is None else [float(v) for v in x0]

    def _f(self, x: list[float], u: float, zr_dot: float) -> tuple[float, ...]:
        ks, kt, k0, c0, k1, c1, fc, tau, ms, mus = self._k
        x1, x2, x3, x4, x5 = x
        dv = x2 - x4
        fd = k0 * x1 + c0 * dv + x5
        return (dv, (-ks * x1 - fd) / ms, x4 - zr_dot, (ks * x1 + fd - kt * x3) / mus,
                (fc * u * math.tanh(k1 * x1 + c1 * dv) - x5) / tau)

    def advance(self, u: float, zr_dot: np.ndarray, h: float) -> None:
        """Advance ``len(zr_dot) // 2`` RK4 steps of length ``h``.

        ``zr_dot`` holds the road velocity at ``t, t + h/2, t + h, …`` (2·steps + 1 values).
        """
        x = self.x
        f = self._f
        for i in range(0, len(zr_dot) - 1, 2):
            r0, r1, r2 = zr_dot[i], zr_dot[i + 1], zr_dot[i + 2]
            k1 = f(x, u, r0)
            k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], u, r1)
            k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], u, r1)
            k4 = f([a + h * b for a, b in zip(x, k3)], u, r2)
            x = [a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e)
                 for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
        self.x = x


@dataclass
class Excitation:
    """What drives the plant over a scenario, precomputed: duty cycle and road on the sample
    grid, road velocity at every RK4 stage time, sensor noise."""

    time_s: np.ndarray
    duty_cycle: np.ndarray
    road_m: np.ndarray
    road_velocity_fine: np.ndarray     #: at t, t + h/2, t + h, … (2·m per sample)
    noise: np.ndarray                  #: (n, 2) sensor noise, m/s²
    substeps: int
    h: float

    def road_velocity(self, k: int) -> np.ndarray:
        """The road velocity values RK4 needs from sample k to k + 1."""
        m = self.substeps
        return self.road_velocity_fine[2 * m * k: 2 * m * (k + 1) + 1]


def excitation(scenario: Scenario) -> Excitation:
    fs, m = scenario.sample_rate_hz, scenario.substeps
    n = int(round(scenario.duration_s * fs)) + 1
    dt = 1.0 / fs
    h = dt / m
    fine = np.arange(2 * m * (n - 1) + 1) * (h / 2.0)       # RK4 stage times
    zr_fine, zr_dot_fine = scenario.road.sample(fine)
    t = np.arange(n) * dt
    rng = np.random.default_rng(scenario.seed + 7919)
    noise = scenario.noise_rms_mps2 * rng.standard_normal((n, 2))
    return Excitation(t, scenario.duty.sample(t), zr_fine[:: 2 * m][:n].copy(), zr_dot_fine,
                      noise, m, h)


@dataclass
class Simulation:
    """One simulated run: everything sampled at the accelerometer instants ``time_s``."""

    scenario: Scenario
    time_s: np.ndarray
    states: np.ndarray            #: (n, 5) true plant state
    accel_true: np.ndarray        #: (n, 2) noise-free [z̈s, z̈us]
    accel: np.ndarray             #: (n, 2) measured, with sensor noise
    duty_cycle: np.ndarray        #: (n,) u held from time_s[k] to time_s[k + 1]
    road_m: np.ndarray            #: (n,) road displacement zr
    force_n: np.ndarray           #: (n,) true damper force Fd = H x


def simulate(scenario: Scenario) -> Simulation:
    """Integrate the plant over a scenario and sample its sensors at ``sample_rate_hz``."""
    model = QuarterCar(scenario.parameters)
    ex = excitation(scenario)
    n = len(ex.time_s)
    stepper = PlantStepper(model)
    states = np.empty((n, 5))
    for k in range(n):
        states[k] = stepper.x
        if k + 1 < n:
            stepper.advance(float(ex.duty_cycle[k]), ex.road_velocity(k), ex.h)
    accel_true = model.accelerations(states)
    return Simulation(scenario, ex.time_s, states, accel_true, accel_true + ex.noise,
                      ex.duty_cycle, ex.road_m, model.force(states))

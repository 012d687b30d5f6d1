"""What an observer design is asked to do: the one validated specification.

Kept free of cvxpy so that the CLI can show defaults and validate arguments cheaply.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from gateway.errors import DesignError
from gateway.model import EstimationModel, Parameters, QuarterCar, SensorModel, estimation_model
from gateway.scenarios import ISO8608_GD0, ISO8608_N0

METHODS = ("h2", "hinf", "kalman", "paper", "published")
#: The adaptation grid `design --adapt` uses: ms over Table 2's ±50 %, c0 over ±20 %, in
#: steps that leave any ms within about 10 % of a grid point (c0: 0.8, 1, 1.2).
ADAPT_MS = (0.5, 0.6, 0.72, 0.86, 1.0, 1.15, 1.3, 1.5)
ADAPT_C0 = (0.8, 1.0, 1.2)
DEFAULT_SENSOR = SensorModel(cutoff_hz=800.0, order=1)


@dataclass(frozen=True)
class DesignSpec:
    """What a design is asked to do; stored in the observer file's ``design`` table."""

    method: str = "h2"
    rate_hz: float = 1000.0
    u_max: float = 1.0               #: certified for every duty cycle in [0, u_max]
    road_class: str = "C"            #: ISO 8608 class of the design road
    speed_mps: float = 20.0
    road_scale: float = 0.2          #: the bench is 1/5 scale
    noise_rms_mps2: tuple[float, float] = (0.05, 0.05)
    er_force_psd: float = 1.0        #: N²/s, white model error on dFer/dt
    body_force_rms: float = 0.3      #: N, rms of the unknown body force d (0: no d state)
    body_force_bandwidth: float = 30.0   #: rad/s, bandwidth ω_d of d
    decay_rate: float = 1.0          #: 1/s: every error mode decays at least this fast
    offset_drift: float = 0.001      #: m/s²/√s: random-walk intensity of each accelerometer
                                     #: offset (0: no offset states)
    #: The sensor the design assumes. The default, a first-order 800 Hz low-pass (0.2 ms
    #: lag), is a robust middle for sensors of 100 Hz – ∞ and delays of 0 – 1 ms that the
    #: design is not told about: a common lag of both accelerometers cannot be told from
    #: a smoother road, so an observer that assumes none pays for any.
    sensor: SensorModel = field(default_factory=lambda: DEFAULT_SENSOR)
    #: Online adaptation: relative values of ms and of c0 (× Table 1) over which a bank of
    #: certified gains is designed; () for either: no adaptation of it (both (): off).
    adapt_ms: tuple[float, ...] = ()
    adapt_c0: tuple[float, ...] = ()
    epsilon: float | None = 2.0      #: Theorem 1's ε (method paper); None: free
    parameters: Parameters = field(default_factory=Parameters)

    def __post_init__(self) -> None:
        for name, box in (("adapt_ms", 0.5), ("adapt_c0", 0.2)):
            values = getattr(self, name)
            if any(not (1 - box - 1e-9 <= v <= 1 + box + 1e-9) for v in values):
                raise DesignError(f"{name} = {values}: every value must lie in the Table 2 box "
                                  f"[{1 - box:g}, {1 + box:g}] (relative to nominal)")
        if self.method not in METHODS:
            raise DesignError(f"unknown method {self.method!r} (expected one of {', '.join(METHODS)})")
        if not 200.0 <= self.rate_hz <= 2000.0:
            raise DesignError(f"rate {self.rate_hz:g} Hz: expected 200 … 2000 Hz")
        if not 0.0 < self.u_max <= 1.0:
            raise DesignError(f"u_max = {self.u_max:g}: expected 0 < u_max <= 1")
        if self.road_class not in ISO8608_GD0:
            raise DesignError(f"road class {self.road_class!r}: expected one of A … H")
        if min(self.noise_rms_mps2) <= 0 or self.speed_mps <= 0 or self.road_scale <= 0:
            raise DesignError("noise rms, speed and road scale must be > 0")
        if min(self.er_force_psd, self.decay_rate, self.body_force_rms, self.offset_drift) < 0 \
                or self.body_force_bandwidth <= 0 \
                or (self.epsilon is not None and self.epsilon <= 0):
            raise DesignError("er_force_psd, decay_rate, body_force_rms and offset_drift must be >= 0, "
                              "body_force_bandwidth and epsilon > 0")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def road_velocity_psd(self) -> float:
        """One-sided PSD of the road velocity, (m/s)²/Hz: (2π n0)²·Gd(n0)·V·scale²."""
        return ((2 * math.pi * ISO8608_N0) ** 2 * ISO8608_GD0[self.road_class]
                * self.speed_mps * self.road_scale ** 2)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["noise_rms_mps2"] = list(self.noise_rms_mps2)
        d["parameters"] = self.parameters.as_dict()
        d["sensor"] = self.sensor.as_dict()
        d["adapt_ms"], d["adapt_c0"] = list(self.adapt_ms), list(self.adapt_c0)
        d["road_velocity_psd"] = self.road_velocity_psd
        return d

    def adaptation_grid(self) -> list[Parameters]:
        """The parameter values of the adaptation bank (nominal first; empty: off)."""
        if not (self.adapt_ms or self.adapt_c0):
            return []
        p = self.parameters
        grid = [p.replace(ms=p.ms * a, c0=p.c0 * b)
                for a in (self.adapt_ms or (1.0,)) for b in (self.adapt_c0 or (1.0,))]
        return sorted(grid, key=lambda q: q != p)

    def estimation_model(self) -> EstimationModel:
        """The design model: the quarter car, with the body-force state when asked for."""
        return estimation_model(QuarterCar(self.parameters),
                                self.body_force_bandwidth if self.body_force_rms > 0 else None,
                                offsets=self.offset_drift > 0, sensor=self.sensor)

    def input_psd(self) -> tuple[float, ...]:
        """One-sided PSDs of the estimation model's inputs, in its order."""
        psd = (self.road_velocity_psd, self.er_force_psd)
        if self.body_force_rms > 0:   # ḋ = −ω d + w: var d = q/(2ω) for two-sided q
            psd += (4.0 * self.body_force_bandwidth * self.body_force_rms ** 2,)
        if self.offset_drift > 0:     # ḃ = w: var b(t) = (q/2)·t = σ²·t
            psd += (2.0 * self.offset_drift ** 2,) * 2
        return psd

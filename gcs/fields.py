"""The signal field of virtual transmitters, eq. (13): one pure implementation shared by the
planners (``gcs.planners.fields`` re-exports it) and the simulator's field sensor
(``gcs.sim_vehicle.sensors.FieldSensor``), so it sits at the package root (docs/ARCHITECTURE.md:
the simulator must not import the planners).

    F(x_i) = sum_j  P_j / |x_i - s_j|^2            (paper eq. 13 has P_j = 1)

x_i, s_j in world NED [m]; P_j a dimensionless transmitter power (default 1, the paper's case);
the result is a dimensionless intensity (the paper's cost).  ``eps_m`` keeps the value finite
at a transmitter.  Measurement noise is multiplicative Gaussian (relative standard deviation
``noise_rel``) plus additive Gaussian (``noise_abs``), drawn from the caller's generator so that
runs are reproducible.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Transmitter:
    """A virtual transmitter: position NED [m] and power (dimensionless, 1 = paper)."""

    position_m: tuple[float, float, float]
    power: float = 1.0


@dataclass(frozen=True)
class SignalField:
    """Configurable field of eq. (13) with sensor noise."""

    transmitters: tuple[Transmitter, ...]
    noise_rel: float = 0.0
    noise_abs: float = 0.0
    eps_m: float = 0.05
    _s: np.ndarray = field(init=False, repr=False, compare=False)
    _pw: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.transmitters:
            raise ValueError("a signal field needs at least one transmitter")
        object.__setattr__(self, "_s", np.array([t.position_m for t in self.transmitters], float))
        object.__setattr__(self, "_pw", np.array([t.power for t in self.transmitters], float))

    @classmethod
    def from_positions(cls, positions: Sequence[Sequence[float]], **kw: float) -> SignalField:
        return cls(tuple(Transmitter(tuple(map(float, p))) for p in positions), **kw)  # type: ignore[arg-type]

    def true_value(self, x: np.ndarray) -> np.ndarray:
        """Noise-free eq. (13) at points x (..., 3) NED [m] -> (...)."""
        x = np.asarray(x, float)
        d2 = ((x[..., None, :] - self._s) ** 2).sum(-1)
        return (self._pw / np.maximum(d2, self.eps_m**2)).sum(-1)

    def measure(self, x: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """What the onboard sensor reports at x (..., 3): eq. (13) with noise."""
        f = self.true_value(x)
        if rng is None or (self.noise_rel == 0 and self.noise_abs == 0):
            return f
        return f * (1 + self.noise_rel * rng.standard_normal(f.shape)) + (
            self.noise_abs * rng.standard_normal(f.shape)
        )


def paper_field(**kw: float) -> SignalField:
    """Four transmitters at different altitudes around a 6 m x 6 m area (Sect. 6.2.1 layout is
    not given in the paper; this is our choice, documented in docs/PLANNERS.md)."""
    return SignalField.from_positions(
        [(0.0, 0.0, -0.5), (6.0, 0.5, -2.5), (0.5, 6.0, -1.5), (6.5, 6.5, -3.5)], **kw
    )


def field_sensor_setup(scenario) -> tuple[SignalField | None, dict]:
    """The field a scenario's simulated vehicles measure and the sensor's timing.

    ``scenario`` is a loaded :class:`gcs.config.ScenarioConfig`.  Transmitters come from
    ``[world.field_sensor] transmitters``; when that list is empty and the scenario's planner is
    ``fss``, from its ``[planner.params] transmitters`` (one list in the file serves the planner
    and the simulator).  Noise: ``world.field_sensor.noise_rel/noise_abs``, or when unset the fss
    planner's ``noise_rel/noise_abs`` (else 0).  -> (field or None when there are no
    transmitters or the sensor is disabled, {"rate_hz", "delay_s", "dropout"}).
    """
    fs = scenario.world.field_sensor
    timing = {"rate_hz": fs.rate_hz, "delay_s": fs.delay_s, "dropout": fs.dropout}
    if not fs.enabled:
        return None, timing
    tx = [(t.position_m, t.power) for t in fs.transmitters]
    noise_rel, noise_abs = fs.noise_rel, fs.noise_abs
    if scenario.planner.name == "fss":
        prm = scenario.planner.typed_params()
        if not tx:
            tx = [(t.position_m, t.power) for t in prm.transmitters]
        noise_rel = prm.noise_rel if noise_rel is None else noise_rel
        noise_abs = prm.noise_abs if noise_abs is None else noise_abs
    if not tx:
        return None, timing
    f = SignalField(
        tuple(Transmitter(tuple(map(float, p)), float(w)) for p, w in tx),  # type: ignore[arg-type]
        noise_rel=float(noise_rel or 0.0),
        noise_abs=float(noise_abs or 0.0),
    )
    return f, timing

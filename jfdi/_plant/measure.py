"""The measurement step: the plant's states and port outputs at a sample (or, for a sensed
model, its detectors' readings), with Gaussian noise from the counter-based generator (drawn
one sample ahead and carried packed by the loop)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, UInt32

from .._scenario.noise import packed_normals, unpack_normals
from .channel_faults import SensorFaultPart
from .dynamics import Dynamics


def rebuilt_observation(model, nominal: dict, u: list, readings: list, u_dot: list) -> tuple:
    """A sensed model's observation ``(x_meas, y_meas, u, readings, u_dot)`` of its
    readings: the states they determine rebuilt with the ``nominal`` parameters and, when
    they determine every state, the nominal model's outputs there (else no measured states
    nor outputs: empty lists)."""
    rebuilt = model.reconstruct_lanes(readings, nominal)
    if any(v is None for v in rebuilt):
        return [], [], u, readings, u_dot
    y = model.evaluate_lanes(rebuilt, None, nominal)[1]
    return rebuilt, y, u, readings, u_dot


class Sensors(eqx.Module):
    """What is measured at a sample, and the inputs u(t).

    - Without detectors: the states x + σ_x·n and the outputs y(x, θ(t)) + σ_y·n.
    - With detectors (a sensed model): the readings r(x, u, θ(t)) + σ_d·n, one per detector,
      each of the plant's true variable; the states they determine rebuilt with the nominal
      parameters (x = θ_nom·r, ``BondGraphModel.reconstruct_lanes``) and, when they
      determine every state, the nominal model's outputs there. Otherwise there are no
      measured states (empty lists): only the readings.
    """

    dynamics: Dynamics  # the plant's: its parameters give the outputs (and the readings)
    sigma_x: list  # per-state σ (lanes)
    sigma_y: list  # per-output σ (lanes)
    key: UInt32[Array, " 2 *batch"]
    dt: Float[Array, ""]
    noise: bool = eqx.field(static=True)
    sigma_d: list = eqx.field(default_factory=list)  # per-detector σ (lanes): sensed models
    nominal: dict | None = None  # the detector's parameters: sensed models' rebuilt states
    faults: SensorFaultPart | None = None  # sensor faults (None: none; the loop carries no
    # held values)

    @property
    def sensed(self) -> bool:
        """Whether the measured channels are the model's detectors."""
        return bool(self.dynamics.model.detector_names)

    @property
    def channels(self) -> int:
        if self.sensed:
            return len(self.sigma_d)
        return len(self.sigma_x) + len(self.sigma_y)

    def normals(self, k) -> list:
        """Sample ``k``'s normals, packed (see ``packed_normals``); ``[]`` without noise.

        - ``k``: the sample index (int32 scalar).
        """
        dtype = self.dynamics.dtype
        return packed_normals(self.key, k, self.channels, dtype) if self.noise else []

    def normals_pair(self, k) -> tuple[list, list]:
        """The normals of samples ``k`` and ``k + 1`` (each as :meth:`normals`), the loop's
        start needs both: one copy of the generator, run by a two-step scan. The scan stores
        its result; used directly, XLA:CPU fuses (recomputes) the hash and transform into each
        consumer of the first observation: a larger program, slower to compile (measured:
        benchmarks/README.md). The values are those of two calls."""
        if not self.noise:
            return [], []
        _, z = jax.lax.scan(lambda c, kk: (c, self.normals(kk)), None, jnp.stack([k, k + 1]))
        return [v[0] for v in z], [v[1] for v in z]

    def measure(self, x: list, k, z: list):
        """``(x_meas, y_meas, u)`` at sample ``k`` (lists of lanes).

        - ``x``: the plant states at the sample.
        - ``k``: the sample index (int32 scalar); the time is k·dt.
        - ``z``: the sample's packed normals (:meth:`normals`).
        """
        return self.observe(x, k, z)[:3]

    def observe(self, x: list, k, z: list):
        """``(x_meas, y_meas, u, readings, u_dot)`` at sample ``k`` (lists of lanes; the
        readings and the inputs' time derivatives ``u_dot`` are empty without detectors).
        Arguments as :meth:`measure`."""
        if self.faults is not None:
            return self.observe_faulty(x, k, z, None)[0]
        dyn = self.dynamics
        t = k * self.dt
        theta = dyn.params(t)
        if self.sensed:
            return self._sensed(x, t, theta, z)
        y = dyn.model.evaluate_lanes(x, None, theta)[1]
        if self.noise:
            n = len(self.sigma_x)
            z = unpack_normals(z, self.channels, dyn.dtype)
            x = [xi + si * zi for xi, si, zi in zip(x, self.sigma_x, z[:n], strict=True)]
            y = [yi + si * zi for yi, si, zi in zip(y, self.sigma_y, z[n:], strict=True)]
        return x, y, dyn.commanded(t), [], []

    def _sensed(self, x: list, t, theta, z: list):
        dyn = self.dynamics
        model = dyn.model
        u = dyn.commanded(t)
        u_dot = [v.astype(dyn.dtype) for v in model.input_rates(t)]
        rates = u_dot if any(model.detector_derivative) else None
        # The detectors read the plant's true variables: its (possibly faulty) inputs.
        r = model.detector_lanes(x, dyn.inputs(t) if dyn.actuator is not None else u, theta, rates)
        if self.noise:
            z = unpack_normals(z, self.channels, dyn.dtype)
            r = [ri + si * zi for ri, si, zi in zip(r, self.sigma_d, z, strict=True)]
        return rebuilt_observation(model, self.nominal, u, r, u_dot)

    def observe_faulty(self, x: list, k, z: list, held: list | None):
        """:meth:`observe` with the sensor faults: ``((x_meas, y_meas, u, readings, u_dot),
        held)``, ``held`` each channel's value at its stuck fault's onset (the loop carries
        it; ``None`` at the first sample). The readings of the plant's true variables see
        the plant's (faulty) inputs; ``u`` is the commanded one."""
        dyn = self.dynamics
        model = dyn.model
        t = k * self.dt
        theta = dyn.params(t)
        u = dyn.commanded(t)
        if self.sensed:
            u_dot = [v.astype(dyn.dtype) for v in model.input_rates(t)]
            rates = u_dot if any(model.detector_derivative) else None
            true = model.detector_lanes(x, dyn.inputs(t), theta, rates)
            sigma = self.sigma_d
        else:
            u_dot = []
            true = list(x) + list(model.evaluate_lanes(x, None, theta)[1])
            sigma = list(self.sigma_x) + list(self.sigma_y)
        noise = None
        if self.noise:
            z = unpack_normals(z, self.channels, dyn.dtype)
            noise = [si * zi for si, zi in zip(sigma, z, strict=True)]
        r, held = self.faults.apply(true, noise, t, held)
        if not self.sensed:
            n = model.n_states
            return (r[:n], r[n:], u, [], []), held
        return rebuilt_observation(model, self.nominal, u, r, u_dot), held

"""A model whose sources play recorded inputs: the same port-Hamiltonian model (every function
delegated, with this model's own ``params``), with ``inputs(t)`` from the recording and its
time counted from a chosen sample, so a simulation (healthy calibration runs, the
identification plant) can start anywhere in the record.

A recorded input that equals the model's own signal at every sample (to 1e-9 relative) keeps
the model's signal, steps switching exactly between samples; any other recorded input is
linear between its samples (what a sampled record says between samples).

The samples are padded to :func:`~jfdi._replay.padding.padded_length` (the record's length is
data, ``n_samples``): records of other lengths make the same programs.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._model.ph import AbstractPortHamiltonian, Params
from .padding import padded_length
from .recording import Recording

MATCH_TOLERANCE = 1e-9


class RecordedInputs(AbstractPortHamiltonian):
    """``base`` with recorded source signals; time t here is ``t_origin + offset + t`` in the
    base model's (the recording's) time.

    - ``values``: (input, sample) recorded inputs on the grid ``dt`` (rows of sources that keep
      the model's signal are unused), padded past the record's ``n_samples`` with its last
      sample; ``recorded``: per source, whether its row is used.
    - ``t_origin``: the recording's first sample time; ``offset``: where t = 0 is, from it.
    """

    name: str = eqx.field(static=True)
    state_names: tuple[str, ...] = eqx.field(static=True)
    input_names: tuple[str, ...] = eqx.field(static=True)
    params: dict[str, Array]
    x0: Array
    base: AbstractPortHamiltonian
    values: Float[Array, "input sample"]
    recorded: Bool[Array, " input"]  # data, not static: any mix of sources, one compile
    n_samples: Int[Array, ""]  # the record's (values' columns past it are padding)
    dt: Float[Array, ""]
    t_origin: Float[Array, ""]
    offset: Float[Array, ""]

    @classmethod
    def of(cls, model: AbstractPortHamiltonian, rec: Recording, x0=None) -> RecordedInputs:
        """``model`` playing ``rec``'s ``u_*`` columns from its first sample (t = 0 there);
        ``x0`` (default: the model's) is the initial state simulations start from."""
        n, size = rec.n_samples, padded_length(rec.n_samples)
        # The model's own signals on the padded grid (one program for every length).
        t = rec.t[0] + rec.dt * np.arange(size)
        t[:n] = rec.t
        own = np.asarray(jax.vmap(model.inputs)(jnp.asarray(t))).reshape(-1, model.n_inputs).T
        rows, recorded = [], []
        for k, s in enumerate(model.input_names):
            u = rec.inputs.get(s)
            if u is None:
                rows.append(own[k])
                recorded.append(False)
                continue
            scale = max(1.0, float(np.max(np.abs(own[k, :n]))))
            recorded.append(bool(np.max(np.abs(u - own[k, :n])) > MATCH_TOLERANCE * scale))
            rows.append(np.pad(np.asarray(u, float), (0, size - n), mode="edge"))
        values = np.stack(rows) if rows else np.zeros((0, size))
        return cls(
            name=model.name,
            state_names=tuple(model.state_names),
            input_names=tuple(model.input_names),
            params=dict(model.params),
            x0=jnp.asarray(model.x0 if x0 is None else x0, float),
            base=model,
            values=jnp.asarray(values, float),
            recorded=jnp.asarray(recorded, bool).reshape(len(recorded)),
            n_samples=jnp.asarray(n, jnp.int32),
            dt=jnp.asarray(rec.dt, float),
            t_origin=jnp.asarray(rec.t[0], float),
            offset=jnp.asarray(0.0),
        )

    def shifted(self, offset) -> RecordedInputs:
        """The same model with t = 0 at ``offset`` seconds after the first sample."""
        return eqx.tree_at(lambda m: m.offset, self, jnp.asarray(offset, self.offset.dtype))

    def input_sources(self) -> dict[str, str]:
        """Each source: ``"recorded"`` or ``"model"`` (its own signal plays)."""
        pairs = zip(self.input_names, np.asarray(self.recorded), strict=True)
        return {s: "recorded" if r else "model" for s, r in pairs}

    # -- the sources ---------------------------------------------------------------------

    def _interp(self, rel):
        n = self.n_samples
        pos = jnp.clip(rel / self.dt, 0, n - 1)  # held, not extrapolated, past the ends
        i = jnp.clip(jnp.floor(pos), 0, n - 2).astype(jnp.int32)
        w = pos - i
        v0, v1 = self.values[:, i], self.values[:, i + 1]
        return v0 + w * (v1 - v0)

    def inputs(self, t: Float[Array, ""], t_side=None) -> Float[Array, " input"]:
        rel = self.offset + t
        side = None if t_side is None else self.t_origin + self.offset + t_side
        own = self.base.inputs(self.t_origin + rel, side)
        if not self.input_names:
            return own
        rec = self._interp(rel)
        own, rec = jnp.broadcast_arrays(own, rec)
        mask = self.recorded.reshape(self.recorded.shape + (1,) * (rec.ndim - 1))
        return jnp.where(mask, rec, own)

    def input_jump_times(self) -> list:
        # The model's own jumps, in this model's time (an instant where a recorded source does
        # not jump only splits a plant step: exact, a little slower).
        return [j - self.t_origin - self.offset for j in self.base.input_jump_times()]

    # -- everything else is the base model's, with this model's parameters ---------------

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.base.parameter_names

    @property
    def graph(self):
        return getattr(self.base, "graph", None)

    def hamiltonian(self, x, params: Params | None = None):
        return self.base.hamiltonian(x, self._p(params))

    def structure(self, x, params: Params | None = None):
        return self.base.structure(x, self._p(params))

    def evaluate(self, x, u, params=None):
        return self.base.evaluate(x, u, self._p(params))

    def evaluate_lanes(self, xs, us, params=None):
        return self.base.evaluate_lanes(xs, us, self._p(params))

    def hamiltonian_lanes(self, xs, params=None):
        return self.base.hamiltonian_lanes(xs, self._p(params))

    def grad_hamiltonian(self, x, params=None):
        return self.base.grad_hamiltonian(x, self._p(params))

    def vector_field(self, x, u, params=None):
        return self.base.vector_field(x, u, self._p(params))

    def output(self, x, params=None):
        return self.base.output(x, self._p(params))

    def dissipation(self, x, params=None):
        return self.base.dissipation(x, self._p(params))

    def dissipation_terms(self, x, params=None):
        return self.base.dissipation_terms(x, self._p(params))

    def structural_signatures(self):
        return self.base.structural_signatures()

    def state_units(self) -> tuple[str, ...]:
        return self.base.state_units()

    # -- a sensed model's detectors (the base model's; input_rates, inherited, reads these inputs) -

    @property
    def detector_names(self) -> tuple[str, ...]:
        return self.base.detector_names

    @property
    def detector_noise(self) -> tuple[float, ...]:
        return self.base.detector_noise

    @property
    def detector_derivative(self) -> tuple[bool, ...]:
        return self.base.detector_derivative

    @property
    def detector_vars(self) -> tuple[int, ...]:
        return self.base.detector_vars

    @property
    def state_detectors(self) -> tuple:
        return self.base.state_detectors

    @property
    def energy_params(self) -> tuple[str, ...]:
        return self.base.energy_params

    @property
    def program(self):
        return self.base.program

    @property
    def reconstructable(self) -> tuple[bool, ...]:
        return self.base.reconstructable

    def detector_lanes(self, xs, us, params=None, us_dot=None) -> list:
        return self.base.detector_lanes(xs, us, self._p(params), us_dot)

    def reconstruct_lanes(self, readings, params=None) -> list:
        return self.base.reconstruct_lanes(readings, self._p(params))

"""The port-Hamiltonian model base class.

ẋ = (J(x) − R(x)) ∇H(x) + G(x) u,   y = G(x)ᵀ ∇H(x),   P_diss = ∇Hᵀ R ∇H ≥ 0.

Every method takes the state with the state axis first and any number of trailing (batch)
axes, ``x: (state, *batch)``, and a parameter dict whose leaves broadcast against ``*batch``.
Keeping the batch trailing lets the batch engine run elementwise on contiguous lanes.
"""

from __future__ import annotations

import abc
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import _x64  # noqa: F401

Params = dict[str, Float[Array, " *batch"]]


def _per_point(fn, x, params, *rest):
    """Apply ``fn(x_point, params_point, *rest_point)`` (written for ``x: (state,)`` and
    scalar parameters) over the trailing batch axes of ``x``, ``rest`` and ``params``."""
    batch = jnp.broadcast_shapes(
        x.shape[1:], *(jnp.shape(v) for v in params.values()), *(r.shape[1:] for r in rest)
    )
    if not batch:
        return fn(x, params, *rest)

    def flat(a, lead):
        a = jnp.asarray(a)
        return jnp.broadcast_to(a, (*a.shape[:lead], *batch)).reshape(*a.shape[:lead], -1)

    pf = {k: flat(v, 0) for k, v in params.items()}
    out = jax.vmap(fn, in_axes=-1, out_axes=-1)(flat(x, 1), pf, *(flat(r, 1) for r in rest))
    return jax.tree.map(lambda o: o.reshape(*o.shape[:-1], *batch), out)


def parameter_names(model) -> tuple[str, ...]:
    """The parameters a fault can change, in the model's order."""
    return tuple(model.parameter_names)


def source_names(model) -> tuple[str, ...]:
    """The actuators a fault can hit: the model's sources, in input order."""
    return tuple(model.input_names)


def sensor_names(model) -> tuple[str, ...]:
    """The sensors a fault can hit, in measured-channel order: a sensed model's detectors;
    otherwise the measured states, then the port outputs ``y_SOURCE``."""
    detectors = tuple(model.detector_names)
    if detectors:
        return detectors
    return tuple(model.state_names) + tuple(f"y_{s}" for s in model.input_names)


def states_measured(model) -> bool:
    """Whether the measurements determine every state: always for a model without
    detectors; for a sensed model, when each state is rebuilt from a reading."""
    return not model.detector_names or all(model.reconstructable)


class AbstractPortHamiltonian(eqx.Module):
    """Base class of port-Hamiltonian models.

    Subclasses give the names (static), the nominal parameters ``params`` (a dict of arrays),
    the initial state ``x0``, the source signals ``inputs(t)``, and the two pure functions
    ``hamiltonian`` and ``structure``. Everything else (∇H by autodiff, vector field, port
    output, dissipated power) is derived. Hand-written nonlinear models subclass this
    directly; bond graphs compile to :class:`jfdi.BondGraphModel`.
    """

    name: eqx.AbstractVar[str]
    state_names: eqx.AbstractVar[tuple[str, ...]]
    input_names: eqx.AbstractVar[tuple[str, ...]]
    params: eqx.AbstractVar[dict[str, Array]]
    x0: eqx.AbstractVar[Array]

    @abc.abstractmethod
    def hamiltonian(
        self, x: Float[Array, " state *batch"], params: Params
    ) -> Float[Array, " *batch"]:
        """Stored energy H(x) with parameters ``params``."""

    @abc.abstractmethod
    def structure(self, x: Float[Array, " state"], params: Params) -> tuple[Array, Array, Array]:
        """(J(x), R(x), G(x)) at one state: (state, state), (state, state), (state, input)."""

    @abc.abstractmethod
    def inputs(self, t: Float[Array, ""], t_side=None) -> Float[Array, " input"]:
        """The sources' values u(t); jumps switch at ``t_side`` (default ``t``)."""

    def input_rates(self, t) -> list:
        """The inputs' time derivatives at ``t`` (lanes), by ``jax.jvp`` of :meth:`inputs`
        (a recorded source played back: the slope of its linear interpolation)."""
        if not self.n_inputs:
            return []
        t = jnp.asarray(t)
        if not jnp.issubdtype(t.dtype, jnp.floating):
            t = t.astype(self.x0.dtype)
        _, du = jax.jvp(lambda s: self.inputs(s), (t,), (jnp.ones_like(t),))
        return list(du)

    def input_jump_times(self) -> list:
        """Instants where u jumps; the plant integration steps onto them."""
        return []

    def input_square_waves(self) -> tuple:
        r"""The timing of the square-wave inputs (static ``SquareWave``\ s): their many jumps,
        the same in every lane, are split on in closed form."""
        return ()

    def process_noise_factors(self) -> tuple[float, ...]:
        """Per state, the factor on the process-noise σ (0: the state gets none)."""
        return (1.0,) * self.n_states

    def state_units(self) -> tuple[str, ...]:
        """Per state, its unit as figures print it (undeclared: "SI")."""
        return ("SI",) * self.n_states

    def evaluate(self, x, u, params=None):
        """(ẋ, y, {name: dissipated power}) in one call; ``u=None`` means zero inputs."""
        if u is None:
            u = jnp.zeros((self.n_inputs, *x.shape[1:]), x.dtype)
        return (
            self.vector_field(x, u, params),
            self.output(x, params),
            self.dissipation_terms(x, params),
        )

    # -- derived ---------------------------------------------------------------------------

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Parameter names in a fixed order (fault ``param`` indices refer to it). JAX
        flattens dicts by sorted key, so the order cannot be the dict's own."""
        return tuple(sorted(self.params))

    @property
    def detector_names(self) -> tuple[str, ...]:
        """The model's sensors (De/Df elements), in reading order; ``()``: none (a hand-written
        model, or a bond graph without detectors: its measured states are the readings)."""
        return ()

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    def _p(self, params: Params | None) -> Params:
        return self.params if params is None else params

    def grad_hamiltonian(
        self, x: Float[Array, " state *batch"], params: Params | None = None
    ) -> Float[Array, " state *batch"]:
        """∇H(x) by autodiff. Lanes are independent, so the gradient of the summed energy is
        the per-lane gradient."""
        p = self._p(params)
        return jax.grad(lambda x_: jnp.sum(self.hamiltonian(x_, p)))(x)

    def vector_field(
        self,
        x: Float[Array, " state *batch"],
        u: Float[Array, " input *batch"],
        params: Params | None = None,
    ) -> Float[Array, " state *batch"]:
        """ẋ = (J − R)∇H + G u."""
        p = self._p(params)

        def f(xp, pp, up):
            J, R, G = self.structure(xp, pp)
            return (J - R) @ self.grad_hamiltonian(xp, pp) + G @ up

        return _per_point(f, x, p, u)

    def output(
        self, x: Float[Array, " state *batch"], params: Params | None = None
    ) -> Float[Array, " input *batch"]:
        """Port output y = Gᵀ∇H (power conjugate to u: yᵀu is the supplied power)."""
        p = self._p(params)

        def f(xp, pp):
            _, _, G = self.structure(xp, pp)
            return G.T @ self.grad_hamiltonian(xp, pp)

        return _per_point(f, x, p)

    def dissipation(
        self, x: Float[Array, " state *batch"], params: Params | None = None
    ) -> Float[Array, " *batch"]:
        """Dissipated power P_diss = ∇Hᵀ R ∇H."""
        p = self._p(params)

        def f(xp, pp):
            _, R, _ = self.structure(xp, pp)
            g = self.grad_hamiltonian(xp, pp)
            return g @ R @ g

        return _per_point(f, x, p)

    # -- lane form: one array per state (the batch kernel's layout; no stacking) ---------

    def evaluate_lanes(self, xs, us, params: Params | None = None):
        """:meth:`evaluate` on lists of per-state / per-input arrays (each of batch shape);
        ``us=None`` means zero inputs. Returns (ẋ list, y list, {name: power})."""
        xs = jnp.broadcast_arrays(*xs)
        x = jnp.stack(xs)
        u = None if us is None else jnp.stack([jnp.broadcast_to(v, xs[0].shape) for v in us])
        f, y, pd = self.evaluate(x, u, params)
        return list(f), list(y), pd

    def hamiltonian_lanes(self, xs, params: Params | None = None):
        """:meth:`hamiltonian` on a list of per-state arrays."""
        return self.hamiltonian(jnp.stack(jnp.broadcast_arrays(*xs)), self._p(params))

    def dissipation_terms(
        self, x: Float[Array, " state *batch"], params: Params | None = None
    ) -> dict[str, Float[Array, " *batch"]]:
        """Dissipated power split by element; generic models have one term, ``"R"``."""
        return {"R": self.dissipation(x, params)}

    def structural_signatures(self) -> dict[str, frozenset[str]] | None:
        """Which states each parameter structurally touches, when the model knows its own
        structure (bond graphs do); ``None`` otherwise."""
        return None

    def with_params(self, **values: Any) -> AbstractPortHamiltonian:
        """A copy with some nominal parameter values replaced."""
        unknown = sorted(set(values) - set(self.params))
        if unknown:
            raise ValueError(f"model {self.name!r}: unknown parameter {unknown[0]!r}")
        new = dict(self.params)
        new.update({k: jnp.asarray(v, dtype=self.x0.dtype) for k, v in values.items()})
        return eqx.tree_at(lambda m: m.params, self, new)

"""Bond graphs compiled to port-Hamiltonian JAX models."""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .elements import SOURCES, STORAGES, Signal

if TYPE_CHECKING:
    from .graph import BondGraph
from .._errors import CausalityError, ModelError
from .._host import device_array
from .._model.ph import AbstractPortHamiltonian, Params
from .._model.sources import Sources, SquareWave
from .causality import CausalProgram, _e, _f, assign_causality, build_program


class BondGraphModel(AbstractPortHamiltonian):
    """A port-Hamiltonian model derived from a bond graph.

    Linear storage elements (H = Σ xᵢ²/(2θᵢ)), linear resistors, (modulated) TF and GY. The
    vector field is the bond graph's causal program evaluated elementwise, i.e. only the
    nonzero terms of (J − R)∇H + G u; ``structure`` gives the matrices themselves.

    Detectors (De, Df) take no power: the dynamics are the power graph's (the graph without
    them, :meth:`BondGraph.power_graph`); ``graph`` is the whole graph. A detector reads its
    junction's common effort (De on a 0-junction) or flow (Df on a 1-junction), one variable
    of the causal program (:meth:`detector_lanes`); a state whose co-energy a detector reads
    directly can be reconstructed from the reading (:meth:`reconstruct_lanes`).
    """

    name: str = eqx.field(static=True)
    description: str = eqx.field(static=True)
    state_names: tuple[str, ...] = eqx.field(static=True)
    input_names: tuple[str, ...] = eqx.field(static=True)
    params: dict[str, Array]
    x0: Array
    sources: Sources
    program: CausalProgram = eqx.field(static=True)
    energy_params: tuple[str, ...] = eqx.field(static=True)  # storage element of each state
    declared_parameters: tuple[str, ...] = eqx.field(static=True)  # as in the file
    graph: BondGraph = eqx.field(static=True)  # the whole graph, detectors included
    # The detectors, by name (sorted): the measured channels of a sensed model.
    detector_names: tuple[str, ...] = eqx.field(static=True, default=())
    detector_noise: tuple[float, ...] = eqx.field(static=True, default=())  # σ factors
    detector_vars: tuple[int, ...] = eqx.field(static=True, default=())  # program variables
    detector_derivative: tuple[bool, ...] = eqx.field(static=True, default=())
    # Per state: the detector whose reading is its co-energy (None: none reads it).
    state_detectors: tuple[int | None, ...] = eqx.field(static=True, default=())

    @classmethod
    def from_bond_graph(cls, bg: BondGraph) -> BondGraphModel:
        """Validate ``bg``, assign causality and compile it (its power graph: detectors
        change no dynamics)."""
        bg.validate()
        full, bg = bg, bg.power_graph()
        storages = [e for e in bg.elements.values() if e.type in STORAGES]
        sources = [e for e in bg.elements.values() if e.type in SOURCES]
        state_index = {e.state: i for i, e in enumerate(storages)}
        source_index = {e.name: i for i, e in enumerate(sources)}
        setter = assign_causality(bg)
        program = build_program(bg, setter, state_index, source_index)
        forms = program.forms()
        names = [e.name for e in sources]
        for k, v in enumerate(program.outputs):
            if any(base[0] == "u" for base in forms[v]):
                raise CausalityError(
                    f"{bg.source}: element {names[k]!r}: its port output "
                    f"depends directly on a source (feedthrough), which the "
                    f"y = Gᵀ∇H form cannot represent"
                )
        for r, ev, fv in program.resistors:
            srcs = sorted({names[b[1]] for b in (*forms[ev], *forms[fv]) if b[0] == "u"})
            if srcs:
                raise CausalityError(
                    f"{bg.source}: element {r!r}: resistor driven directly by "
                    f"source {srcs[0]!r} (feedthrough); put a storage element "
                    f"between them"
                )
        params = {
            e.name: device_array(e.value, float)
            for e in bg.elements.values()
            if e.value is not None
        }
        sig = [e.signal or Signal() for e in sources]

        def arr(field):
            return device_array([getattr(s, field) for s in sig], float).reshape(len(sig))

        model = cls(
            name=bg.name,
            description=bg.description,
            state_names=tuple(e.state for e in storages),
            input_names=tuple(names),
            params=params,
            x0=device_array([e.initial for e in storages], float),
            sources=Sources(
                tuple(s.kind for s in sig),
                arr("value"),
                arr("before"),
                arr("at"),
                arr("amplitude"),
                arr("frequency"),
                arr("phase"),
                tuple(
                    SquareWave.of(s.frequency, s.phase, s.duty, n)
                    for s, n in zip(sig, names, strict=True)
                    if s.kind == "square"
                ),
            ),
            program=program,
            energy_params=tuple(e.name for e in storages),
            declared_parameters=tuple(params),
            graph=full,
            **_detectors(full, bg, storages),
        )
        model.check_initial_state()
        return model

    def check_initial_state(self) -> None:
        """Refuse a model whose vector field divides by zero at its initial state: a TF or GY
        modulated by a state that starts at 0, where the assigned causality makes the
        modulus a divisor (``e₂ = e₁ / m``, ``f₂ = e₁ / r``). Every simulation would fail at
        its first step ("non-finite state"). A modulus that multiplies may be zero (the DC
        motor's GY, modulated by a field flux that starts at 0); a zero value is refused
        when the element is added."""
        for op in self.program.ops:
            if op.kind == "div" and op.mod_state is not None and float(self.x0[op.mod_state]) == 0:
                state = self.state_names[op.mod_state]
                raise ModelError(
                    f"{self.graph.source}: element {op.element!r}: its modulus "
                    f"{op.param}·{state} divides in this causality and state {state!r} starts "
                    f"at 0 (division by zero at t = 0); give {state!r} a nonzero initial value"
                )

    # -- detectors ------------------------------------------------------------------------

    @property
    def reconstructable(self) -> tuple[bool, ...]:
        """Per state: whether a (non-derivative) detector reads its co-energy, so that the
        state follows from the reading through its constitutive law (φ = L·i, q = C·e)."""
        if not self.state_detectors:
            return (False,) * self.n_states
        return tuple(d is not None for d in self.state_detectors)

    def detector_variable(self, name: str) -> int:
        """The causal-program variable detector ``name`` reads (its junction's common effort
        or flow)."""
        return self.detector_vars[self.detector_names.index(name)]

    def detector_lanes(self, xs, us, params: Params | None = None, us_dot=None) -> list:
        """Every detector's reading (lanes, in :attr:`detector_names` order) at the states
        ``xs`` and inputs ``us`` (lanes; ``None``: zero) with parameters ``params``: its
        junction's common flow (Df) or effort (De) from the causal program; a ``derivative``
        detector its rate of change along the vector field, ∂v/∂x·ẋ + ∂v/∂u·u̇ (``us_dot``:
        the inputs' time derivative, lanes; ``None``: zero)."""
        p = self._p(params)
        xs = list(xs)
        us = [jnp.zeros_like(xs[0])] * self.n_inputs if us is None else list(us)

        def read(xs, us):
            zs = jax.grad(lambda v: jnp.sum(self.hamiltonian_lanes(v, p)))(xs)
            env = self.program.evaluate(xs, zs, us, p)
            return [env[v] for v in self.detector_vars]

        if not any(self.detector_derivative):
            out = read(xs, us)
        else:
            xdot = self.evaluate_lanes(xs, us, p)[0]
            udot = [jnp.zeros_like(u) for u in us] if us_dot is None else list(us_dot)

            def like(vs, primals):  # tangents of the primals' shapes and dtypes
                return [
                    jnp.broadcast_to(v, jnp.shape(a)).astype(jnp.result_type(a))
                    for v, a in zip(vs, primals, strict=True)
                ]

            shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in (*xs, *xdot)))
            xs = [jnp.broadcast_to(x, shape) for x in xs]
            values, rates = jax.jvp(read, (xs, us), (like(xdot, xs), like(udot, us)))
            out = [
                r if d else v
                for v, r, d in zip(values, rates, self.detector_derivative, strict=True)
            ]
        shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in (*xs, *out)))
        return [jnp.broadcast_to(v, shape) for v in out]

    def reconstruct_lanes(self, readings, params: Params | None = None) -> list:
        """Per state: x = θ·reading (θ its storage element's parameter from ``params``) where
        :attr:`reconstructable`, else ``None``; ``readings`` in :attr:`detector_names`
        order."""
        p = self._p(params)
        return [
            None if d is None else p[self.energy_params[j]] * readings[d]
            for j, d in enumerate(self.state_detectors or (None,) * self.n_states)
        ]

    # -- the port-Hamiltonian functions ---------------------------------------------------

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.declared_parameters

    def hamiltonian(
        self, x: Float[Array, " state *batch"], params: Params | None = None
    ) -> Float[Array, " *batch"]:
        return self.hamiltonian_lanes(list(x), params)

    def inputs(self, t: Float[Array, ""], t_side=None) -> Float[Array, " input"]:
        return self.sources(t, t_side)

    def input_jump_times(self) -> list:
        return self.sources.jump_times()

    def input_square_waves(self) -> tuple:
        return self.sources.square

    def process_noise_factors(self) -> tuple[float, ...]:
        return tuple(self.graph.elements[e].process_noise for e in self.energy_params)

    def state_units(self) -> tuple[str, ...]:
        """Per state, its element's declared ``unit``, else the energy variable's SI default:
        effort·s for an I element's momentum, flow·s for a C element's displacement."""
        els = [self.graph.elements[e] for e in self.energy_params]
        return tuple(e.unit or ("effort·s" if e.type == "I" else "flow·s") for e in els)

    def evaluate(
        self,
        x: Float[Array, " state *batch"],
        u: Float[Array, " input *batch"] | None,
        params: Params | None = None,
    ):
        """(ẋ, y, {resistor: power}) on stacked arrays: :meth:`evaluate_lanes` on the rows.
        ``u=None`` means zero inputs (y and the dissipation do not depend on u: feedthrough
        is rejected)."""
        xdot, y, pd = self.evaluate_lanes(list(x), None if u is None else list(u), params)
        batch = jnp.broadcast_shapes(*(v.shape for v in xdot))
        xdot = jnp.stack([jnp.broadcast_to(v, batch) for v in xdot])
        y = jnp.stack([jnp.broadcast_to(v, batch) for v in y]) if y else jnp.zeros((0, *batch))
        return xdot, y.astype(xdot.dtype), pd

    def hamiltonian_lanes(self, xs, params=None):
        """H = Σᵢ xᵢ²/(2θᵢ) on a list of per-state arrays (the one implementation; the stacked
        :meth:`hamiltonian` calls it on the rows)."""
        p = self._p(params)
        return sum(x**2 / (2 * p[e]) for x, e in zip(xs, self.energy_params, strict=True))

    def evaluate_lanes(self, xs, us, params=None):
        """One pass of the causal program on per-state / per-input arrays (the one
        implementation; the stacked :meth:`evaluate` calls it): (ẋ list, y list,
        {resistor: power})."""
        p = self._p(params)
        xs = list(xs)
        # ∇H by autodiff, lane by lane (lanes are independent, so the gradient of the summed
        # energy is each lane's gradient).
        zs = jax.grad(lambda v: jnp.sum(self.hamiltonian_lanes(v, p)))(xs)
        if us is None:
            us = [jnp.zeros_like(xs[0])] * self.n_inputs
        env = self.program.evaluate(xs, zs, list(us), p)
        xdot = [env[v] for v in self.program.xdot]
        y = [env[v] for v in self.program.outputs]
        pd = {r: env[ev] * env[fv] for r, ev, fv in self.program.resistors}
        return xdot, y, pd

    def vector_field(self, x, u, params=None):
        return self.evaluate(x, u, params)[0]

    def output(self, x, params=None):
        return self.evaluate(x, None, params)[1]

    def dissipation_terms(self, x, params=None):
        return self.evaluate(x, None, params)[2]

    def dissipation(self, x, params=None):
        terms = self.dissipation_terms(x, params)
        return sum(terms.values()) if terms else jnp.zeros_like(x[0])

    def structure(self, x: Float[Array, " state"], params: Params | None = None):
        """(J, R, G) at one state, from the causal program: ẋ = A z + G u is linear in the
        co-energies z = ∇H and the inputs u; J and −R are A's skew and symmetric parts."""
        p = self._p(params)
        zero_u = jnp.zeros((self.n_inputs,), x.dtype)

        def f(z, u):
            env = self.program.evaluate(x, list(z), list(u), p)
            return jnp.stack([env[v] for v in self.program.xdot])

        z0 = jnp.zeros_like(x)
        A = jax.jacfwd(f, argnums=0)(z0, zero_u)
        G = jax.jacfwd(f, argnums=1)(z0, zero_u).reshape(self.n_states, self.n_inputs)
        return (A - A.T) / 2, -(A + A.T) / 2, G

    def structural_signatures(self) -> dict[str, frozenset[str]]:
        forms = self.program.forms()
        sig: dict[str, set[str]] = {name: set() for name in self.params}
        for i, v in enumerate(self.program.xdot):
            for (kind, j), ps in forms[v].items():
                involved = set(ps)
                if kind == "z":
                    involved.add(self.energy_params[j])  # z_j = x_j / θ_j
                for name in involved:
                    sig[name].add(self.state_names[i])
        return {k: frozenset(v) for k, v in sig.items()}


def _detectors(full: BondGraph, power: BondGraph, storages) -> dict:
    """The detector fields of a model: names (sorted), noise factors, the program variable
    each reads (its junction's common flow or effort, on the power graph's bonds) and which
    detector determines each state (a Df on the 1-junction of an I, a De on the 0-junction
    of a C)."""
    detectors = full.detectors
    if not detectors:
        return {}
    names = tuple(detectors)
    variables = []
    for name in names:
        junction, kind = full.detector_site(name)
        b = power.bonds_of(junction)[0]  # a junction's common variable: any of its bonds
        variables.append(_f(b.index) if kind == "flow" else _e(b.index))
    by_site: dict[tuple[str, str], int] = {}
    for i, name in enumerate(names):
        if not detectors[name].derivative:
            by_site.setdefault(full.detector_site(name), i)
    state_detectors = []
    for e in storages:
        (b,) = power.bonds_of(e.name)
        home = b.target if b.source == e.name else b.source
        kind = "flow" if e.type == "I" else "effort"
        wanted = "1" if e.type == "I" else "0"
        hit = by_site.get((home, kind)) if power.elements[home].type == wanted else None
        state_detectors.append(hit)
    return dict(
        detector_names=names,
        detector_noise=tuple(float(detectors[n].noise) for n in names),
        detector_vars=tuple(variables),
        detector_derivative=tuple(bool(detectors[n].derivative) for n in names),
        state_detectors=tuple(state_detectors),
    )

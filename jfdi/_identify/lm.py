"""Levenberg–Marquardt, the one least-squares path of identification: the damped step and
its acceptance, shared by the recorded-data fit (:mod:`jfdi._identify.fit`) and a study's
joint fit (:mod:`jfdi._identify.joint`). Lanes first: (lane, residual, unknown) Jacobians.

Each step solves (JᵀJ + λ·diag JᵀJ)δ = −Jᵀr; the caller evaluates the residuals and their
Jacobian at y + δ in one forward pass through the plant and keeps the step if it lowers the
cost (λ ÷ 3, else λ × 8). With λ = 0 the step is Gauss–Newton's.

**Why its own steps, not optimistix.** Measured by ``benchmarks/identify_lm.py`` (numbers
in ``benchmarks/README.md``), the same fits with the same start, bounds and budget done by
``optimistix.least_squares(LevenbergMarquardt)``: the estimates and their coverage agree,
but the programs take about twice as long to compile and the fits twice as long to run (a
study's fits at the same budget of steps; four times at the recorded fit's budget). The
solver is a loop of its own beside the caller's: its steps linearise the residuals
(``jax.linearize`` through the window's RK4 scan), materialise the Jacobian from that
linearisation and QR-solve the damped (R + p) × p system, and the covariance and the final
prediction need passes of their own after it (each a further copy of the scan in the
program), where here every evaluation — the start, each step, the final Gauss–Newton step —
is the same forward pass (residuals and columns together) in one loop, and a p × p solve.
Inside the lanes' ``shard_map`` (``jfdi run`` on several devices) optimistix's linear solve
fails on this JAX version (lineax's structure check does not match the sharded residuals),
and it has no bounds: the value's floor and the onset's interval are a projection of each
trial step in the joint fit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

LAMBDA0 = 1e-3  # the first step's damping (relative to diag JᵀJ)


def damped_step(
    jac: Float[Array, "lane res p"], r: Float[Array, "lane res"], lam: Float[Array, " lane"]
) -> Float[Array, "lane p"]:
    """δ solving (JᵀJ + λ·diag JᵀJ)δ = −Jᵀr per lane (λ = 0: the Gauss–Newton step). The
    damping's floor, 10⁻³⁰ of the largest diagonal entry, keeps a column of zeros solvable."""
    ata = jnp.einsum("lri,lrj->lij", jac, jac)
    diag = jnp.diagonal(ata, axis1=1, axis2=2)
    damp = lam[:, None] * (diag + 1e-30 * jnp.max(diag, axis=1, keepdims=True))
    rhs = -jnp.einsum("lri,lr->li", jac, r)
    return jnp.linalg.solve(ata + jax.vmap(jnp.diag)(damp), rhs[..., None])[..., 0]


def accepted(r: Float[Array, "lane res"], r_new, jac_new) -> Array:
    """Per lane, whether the trial point (residuals ``r_new``, Jacobian ``jac_new``) is kept:
    finite and of lower cost than the current point's residuals ``r``."""
    c0, c1 = jnp.sum(r**2, axis=1), jnp.sum(r_new**2, axis=1)
    return jnp.isfinite(c1) & (c1 < c0) & jnp.all(jnp.isfinite(jac_new), axis=(1, 2))


def damping(ok: Array, lam: Float[Array, " lane"]) -> Float[Array, " lane"]:
    """The next step's λ: ÷ 3 after a kept step, × 8 after a rejected one."""
    return jnp.where(ok, lam / 3, lam * 8)


def where(mask: Array, a: Array, b: Array) -> Array:
    """``a`` on the lanes of ``mask`` (lane,), else ``b`` (lanes first, any trailing axes)."""
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim)), a, b)

"""The measurement step: the plant's states and port outputs at a sample, with Gaussian noise
from the counter-based generator (drawn one sample ahead and carried packed by the loop)."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Float, UInt32

from .._scenario.noise import packed_normals, unpack_normals
from .dynamics import Dynamics


class Sensors(eqx.Module):
    """Measured states x + σ_x·n and outputs y(x, θ(t)) + σ_y·n, and the inputs u(t)."""

    dynamics: Dynamics  # the plant's: its parameters give the outputs
    sigma_x: list  # per-state σ (lanes)
    sigma_y: list  # per-output σ (lanes)
    key: UInt32[Array, " 2 *batch"]
    dt: Float[Array, ""]
    noise: bool = eqx.field(static=True)

    @property
    def channels(self) -> int:
        return len(self.sigma_x) + len(self.sigma_y)

    def normals(self, k) -> list:
        """Sample ``k``'s normals, packed (see ``packed_normals``); ``[]`` without noise.

        - ``k``: the sample index (int32 scalar).
        """
        dtype = self.dynamics.dtype
        return packed_normals(self.key, k, self.channels, dtype) if self.noise else []

    def measure(self, x: list, k, z: list):
        """``(x_meas, y_meas, u)`` at sample ``k`` (lists of lanes).

        - ``x``: the plant states at the sample.
        - ``k``: the sample index (int32 scalar); the time is k·dt.
        - ``z``: the sample's packed normals (:meth:`normals`).
        """
        dyn = self.dynamics
        t = k * self.dt
        theta = dyn.params(t)
        y = dyn.model.evaluate_lanes(x, None, theta)[1]
        if self.noise:
            n = len(self.sigma_x)
            z = unpack_normals(z, self.channels, dyn.dtype)
            x = [xi + si * zi for xi, si, zi in zip(x, self.sigma_x, z[:n], strict=True)]
            y = [yi + si * zi for yi, si, zi in zip(y, self.sigma_y, z[n:], strict=True)]
        return x, y, dyn.inputs(t)

"""Counter-based measurement noise (jfdi._scenario.noise, jfdi._scenario.pack): reproducible
per (seed, index), of the requested σ per channel, independent across channels, samples and
scenarios; the lane normals standard normal; the packed carried form exact bit for bit.

References: sample statistics and scipy's Kolmogorov–Smirnov test against the normal CDF,
numpy's sine/cosine for the polynomial ones, and the unpacked normals for the packed form
(hypothesis over arbitrary float32 bit patterns).
"""

from __future__ import annotations

import equinox as eqx
import hypothesis
import hypothesis.strategies
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from helpers import F

import jfdi


def test_noise_reproducible_and_of_the_requested_sigma(model, short):
    sigma = np.array([1e-2, 2e-2, 5e-3, 1e-2, 3e-2])  # φ_a, p, φ_e, then y_Va, y_Ve
    faults = [F("b", 1.0, 0.5)]

    def run(seed, index=0):
        sc = jfdi.make_scenario(model, faults, noise=sigma, seed=seed, index=index)
        return jax.tree.map(np.asarray, short.single(sc))

    (s0, tr0), (s0b, tr0b), (s1, tr1), (_, tr2) = run(0), run(0), run(1), run(0, index=1)
    for k in tr0:
        np.testing.assert_array_equal(tr0[k], tr0b[k], err_msg=k)
    same = jax.tree.map(lambda a, b: np.array_equal(a, b, equal_nan=True), s0, s0b)
    assert jax.tree.all(same)
    # The plant does not see the noise; the measurements do.
    np.testing.assert_array_equal(tr0["x"], tr1["x"])
    for other in (tr1, tr2):
        assert not np.allclose(other["x_meas"], tr0["x_meas"])
        assert not np.allclose(other["y_meas"], tr0["y_meas"])
    assert float(s1.score) != float(s0.score)

    # σ per channel, zero mean, channels and samples independent: 20 scenarios pooled.
    noise = []
    for index in range(20):
        tr = tr2 if index == 1 else run(0, index)[1]
        y_true = np.asarray(model.output(jnp.asarray(tr["x"].T))).T  # outputs: no b
        noise.append(np.concatenate([tr["x_meas"] - tr["x"], tr["y_meas"] - y_true], axis=1))
    noise = np.stack(noise)  # (scenario, sample, channel)
    flat = noise.reshape(-1, len(sigma))
    std = flat.std(axis=0)
    np.testing.assert_allclose(std, sigma, rtol=0.1)
    assert np.all(np.abs(flat.mean(axis=0)) < 0.1 * sigma)
    corr = np.corrcoef(flat.T)
    assert np.max(np.abs(corr - np.eye(len(sigma)))) < 0.1
    lag1 = np.mean(noise[:, 1:] * noise[:, :-1], axis=(0, 1)) / std**2
    assert np.all(np.abs(lag1) < 0.1)
    across = np.mean(noise[1:] * noise[:-1], axis=(0, 1)) / std**2  # neighbouring indices
    assert np.all(np.abs(across) < 0.1)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_lane_normals_are_standard_normal(dtype):
    # Many lanes × samples × channels against the normal CDF (KS), plus the first moments and
    # the polynomial sine/cosine against numpy's.
    from jfdi._scenario.noise import _sincos_2pi, normal_lanes

    keys = jfdi.scenario_keys(3, np.arange(4096))
    z = (
        np.stack([np.stack(normal_lanes(keys, k, 5, dtype)) for k in range(10)])
        .ravel()
        .astype(np.float64)
    )
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)
    assert scipy.stats.kstest(z, "norm").pvalue > 1e-3
    u = np.linspace(0, 1, 100_001)
    s, c = (np.asarray(v, np.float64) for v in _sincos_2pi(jnp.asarray(u, dtype), dtype))
    uu = np.asarray(jnp.asarray(u, dtype), np.float64)
    tol = 2e-7 if dtype == "float32" else 2e-15
    np.testing.assert_allclose(s, np.sin(2 * np.pi * uu), rtol=0, atol=tol)
    np.testing.assert_allclose(c, np.cos(2 * np.pi * uu), rtol=0, atol=tol)


@hypothesis.given(
    bits=hypothesis.strategies.lists(
        hypothesis.strategies.integers(0, 2**32 - 1), min_size=1, max_size=7 * 4
    ),
    count=hypothesis.strategies.integers(1, 7),
)
@hypothesis.settings(max_examples=60, deadline=None)
def test_pack_pairs_round_trip_any_float32_bits(bits, count):
    # Any float32 bit patterns (NaN payloads, infinities, −0, subnormals) and any number of
    # arrays come back exactly, in order; float64 lists pass through untouched.
    from jfdi._scenario.pack import pack_pairs, unpack_pairs

    words = np.resize(np.asarray(bits, np.uint32), (count, 4))
    vs = [jnp.asarray(w.view(np.float32)) for w in words]
    packed = pack_pairs(vs, jnp.float32)
    assert len(packed) == (count + 1) // 2
    got = np.stack([np.asarray(v) for v in unpack_pairs(packed, jnp.float32)])
    np.testing.assert_array_equal(got.view(np.uint32), words)
    v64 = [jnp.asarray(w.astype(np.float64)) for w in words]
    assert all(a is b for a, b in zip(pack_pairs(v64, jnp.float64), v64, strict=True))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("n", [1, 2, 5])
def test_packed_normals_round_trip_bit_for_bit(dtype, n):
    # The engine carries the normals packed (two float32 per uint64); what it reads back
    # must be exactly the normals, so results do not depend on the carried form.
    from jfdi._scenario.noise import normal_lanes, packed_normals, unpack_normals

    keys = jfdi.scenario_keys(5, np.arange(300))
    for step in (0, 1, 977):
        packed = packed_normals(keys, step, n, dtype)
        assert len(packed) == ((n + 1) // 2 if dtype == "float32" else n)
        if dtype == "float32" and n > 1:
            assert packed[0].dtype == jnp.uint64
        got = np.stack(unpack_normals(packed, n, dtype))
        want = np.stack(normal_lanes(keys, step, n, dtype))
        assert got.dtype == want.dtype == np.dtype(dtype) and got.shape == (n, 300)
        np.testing.assert_array_equal(got.view(np.uint8), want.view(np.uint8))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("channels", [(3, 2), (1, 0)])
def test_the_loops_start_draws_the_normals_of_two_calls(dtype, channels):
    # The loop's start draws samples k and k + 1 in one program (a two-step scan, so XLA
    # stores them instead of recomputing the hash in each consumer): exactly the normals
    # the loop's steps draw one sample at a time, compiled (jit) as the loop compiles them.
    from jfdi._plant.dynamics import Dynamics
    from jfdi._plant.measure import Sensors

    model = jfdi.load_model("dc_motor")
    dyn = Dynamics(model, lambda t: model.params, jnp.dtype(dtype))
    nx, ny = channels
    keys = jfdi.scenario_keys(3, np.arange(70))
    zero = jnp.zeros(70, dtype)
    s = Sensors(dyn, [zero] * nx, [zero] * ny, keys, jnp.asarray(1e-3, dtype), True)
    for k in (0, 41):
        k = jnp.asarray(k, jnp.int32)
        pair = eqx.filter_jit(Sensors.normals_pair)(s, k)
        one = eqx.filter_jit(Sensors.normals)
        singles = one(s, k), one(s, k + 1)
        for got, want in zip(pair, singles, strict=True):
            assert len(got) == len(want) > 0
            for g, w in zip(got, want, strict=True):
                assert g.dtype == w.dtype and g.shape == w.shape == (70,)
                np.testing.assert_array_equal(
                    np.asarray(g).view(np.uint8), np.asarray(w).view(np.uint8)
                )

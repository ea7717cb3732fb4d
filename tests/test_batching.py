"""Batching (vmap over each argument and both, several batch shapes), compilation
caching, and float32."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import random_systems as rs
import reference

import jaxscore
from jaxscore.builders import planar_block

SMALL = rs.Shape("raw", d=2, n_contacts=3, n_av=1, n=5, n_actuated=2)


def _both(system, action):
    return jaxscore.scores(system, action), jaxscore.nominal(system, action)


_single = jax.jit(_both)


def _take(tree, index):
    return jax.tree.map(lambda leaf: leaf[index], tree)


def _stack(trees, batch):
    """Stack ``prod(batch)`` pytrees into leaves of leading shape ``batch``."""
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)
    return jax.tree.map(lambda leaf: leaf.reshape(batch + leaf.shape[1:]), stacked)


@pytest.mark.parametrize("batch", [(), (1,), (3, 2)], ids=["unbatched", "1", "3x2"])
@pytest.mark.parametrize("batched", ["system", "action", "both"])
def test_vmap_over_each_argument(batch, batched):
    count = math.prod(batch)
    pairs = [rs.to_jaxscore(*p) for p in rs.random_group(np.random.default_rng(81), SMALL, max(count, 1))]
    systems = [p[0] for p in pairs] if batched in ("system", "both") else [pairs[0][0]] * count
    actions = [p[1] for p in pairs] if batched in ("action", "both") else [pairs[0][1]] * count
    if batch == ():
        result = jax.jit(_both)(systems[0], actions[0])
    else:
        system = _stack(systems, batch) if batched in ("system", "both") else systems[0]
        action = _stack(actions, batch) if batched in ("action", "both") else actions[0]
        f = _both
        for _ in batch:  # one vmap per batch axis, jaxlie style
            f = jax.vmap(f, in_axes=(0 if batched in ("system", "both") else None, 0 if batched in ("action", "both") else None))
        result = jax.jit(f)(system, action)
    for leaf in jax.tree.leaves(result):
        assert leaf.shape[: len(batch)] == batch
    for flat, index in enumerate(np.ndindex(*batch) if batch else [()]):
        expected = _single(systems[flat], actions[flat])
        for got, want in zip(jax.tree.leaves(_take(result, index)), jax.tree.leaves(expected), strict=True):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-10, atol=1e-10)


def test_jit_does_not_recompile_for_new_values():
    """New values of the same shapes, including different modes and padding masks,
    reuse one compilation (modes are data)."""
    traces = []

    @jax.jit
    def f(system, action):
        traces.append(None)  # runs only while tracing
        return jaxscore.scores(system, action)

    pairs = rs.random_group(np.random.default_rng(82), SMALL, 6)
    modes = {tuple(p[0].sliding) + tuple(p[0].active) for p in pairs}
    assert len(modes) > 1
    for pair in pairs:
        f(*rs.to_jaxscore(*pair))
    assert len(traces) == 1
    assert f._cache_size() == 1


def test_builder_sweep_does_not_recompile():
    traces = []

    @jax.jit
    def crash(alpha, p_x):
        traces.append(None)
        return jaxscore.crash_score(*planar_block(alpha, p_x))

    values = [float(crash(jnp.asarray(a), jnp.asarray(p))) for a, p in [(0.0, 0.0), (0.3, 0.1), (-1.2, 0.4)]]
    assert len(traces) == 1 and len(set(values)) == 3


# --- float32 -------------------------------------------------------------------------


def _relative_error(got, want):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    axes = tuple(range(1, want.ndim))
    scale = np.maximum(1.0, np.max(np.abs(want), axis=axes, keepdims=True)) if axes else np.maximum(1.0, np.abs(want))
    return float(np.max(np.abs(got - want) / scale))


@jax.jit
def _block_grid(alpha, p_x):
    return jax.vmap(lambda a, p: _both(*planar_block(a, p, dtype=a.dtype)))(alpha, p_x)


def test_float32_planar_block():
    alpha, p_x = np.meshgrid(np.linspace(-1.4, 1.4, 9), np.linspace(-0.45, 0.45, 5), indexing="ij")
    double = _block_grid(jnp.asarray(alpha.ravel()), jnp.asarray(p_x.ravel()))
    single = _block_grid(jnp.asarray(alpha.ravel(), jnp.float32), jnp.asarray(p_x.ravel(), jnp.float32))
    for got, want in zip(jax.tree.leaves(single), jax.tree.leaves(double), strict=True):
        if jnp.issubdtype(want.dtype, jnp.floating):
            assert got.dtype == jnp.float32
            assert _relative_error(got, want) <= 1e-4
        else:
            np.testing.assert_array_equal(got, want)


def _well_conditioned(system, action) -> bool:
    """Every rank decision clear by float32 standards and conditioning modest: nonzero
    singular values >= ~1e-2 of the largest (``kept`` is relative to the float64
    cut-off, ~2e-14), so float32 rounding (~1e-7 times the condition number) stays
    below the 1e-4 tolerance; every sliding contact's ``v*`` far from zero or exactly
    zero (the lowest-value rule switches at ``sqrt(eps) = 3e-4`` in float32)."""
    kept, dropped = reference.rank_margins(system, action)
    if kept < 1e12 or dropped < 3.0:
        return False
    s, a = reference._as_numpy(system, action)
    for i in np.flatnonzero(s["active"] & s["sliding"]):
        local, scale = reference.local_velocity_command(s, a, i)
        if 1e-12 * scale < np.linalg.norm(local) < 1e-2 * scale:
            return False
    return True


@jax.jit
@jax.vmap
def _batched(system, action):
    return _both(system, action)


@pytest.mark.parametrize(
    "shape",
    [
        rs.Shape("physical", d=2, n_contacts=4, n_av=1, n_bodies=1, n_fingers=1),
        rs.Shape("physical", d=3, n_contacts=5, n_av=2, n_bodies=1, n_fingers=1),
        rs.Shape("raw", d=3, n_contacts=3, n_av=2, n=8, n_actuated=3),
    ],
    ids=["planar", "spatial", "raw"],
)
def test_float32_random_systems(shape):
    pairs = rs.random_group(np.random.default_rng(83), shape, 24, accept=_well_conditioned)
    system, action = rs.stack([p[0] for p in pairs]), rs.stack([p[1] for p in pairs])
    double = _batched(*rs.to_jaxscore(system, action))
    single = _batched(*rs.to_jaxscore(system, action, dtype=jnp.float32))
    for (path, got), want in zip(jax.tree_util.tree_leaves_with_path(single), jax.tree.leaves(double), strict=True):
        name = jax.tree_util.keystr(path)
        if jnp.issubdtype(want.dtype, jnp.floating):
            assert got.dtype == jnp.float32, name
            assert _relative_error(got, want) <= 1e-4, (name, _relative_error(got, want))
        else:
            np.testing.assert_array_equal(got, want, err_msg=name)

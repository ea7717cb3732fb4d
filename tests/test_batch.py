"""Batched entry points on one device: equal to jit(vmap(...)), padding, chunking, errors.

The several-device path runs in a subprocess: tests/test_sharding.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import Mesh

import jaxscore
from jaxscore._batch import _compiled, batch_nominal, batch_scores, batch_size, padded_size, sharded_map
from batch_systems import planar_batch

_reference_scores = jax.jit(jax.vmap(jaxscore.scores))
_reference_nominal = jax.jit(jax.vmap(jaxscore.nominal))


def assert_trees_equal(got, want, atol, rtol=0.0):
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want), strict=True):
        assert g.shape == w.shape and g.dtype == w.dtype
        assert np.all(np.isfinite(np.asarray(g, float)))
        np.testing.assert_allclose(np.asarray(g, float), np.asarray(w, float), rtol=rtol, atol=atol)


@pytest.fixture(scope="module")
def batch13():
    return planar_batch(13, seed=1)


@pytest.mark.parametrize("chunk_size", [None, 1, 4])
def test_batch_scores_equal_vmap(batch13, chunk_size):
    systems, actions = batch13
    # The default fast path is another algorithm: equal to rounding, relative to the value.
    got = batch_scores(systems, actions, chunk_size=chunk_size)
    assert isinstance(got, jaxscore.Scores)
    assert_trees_equal(got, _reference_scores(systems, actions), atol=1e-12, rtol=1e-12)
    # The exact path per chunk is the same per-element program as jit(vmap(scores)).
    exact = batch_scores(systems, actions, chunk_size=chunk_size, fast=False)
    assert_trees_equal(exact, _reference_scores(systems, actions), atol=1e-12)


def test_batch_nominal_equal_vmap(batch13):
    systems, actions = batch13
    got = batch_nominal(systems, actions, chunk_size=5)
    assert isinstance(got, jaxscore.Nominal)
    assert_trees_equal(got, _reference_nominal(systems, actions), atol=1e-12)


def test_batch_scores_float32():
    systems, actions = planar_batch(9, seed=2, dtype=jnp.float32)
    got = batch_scores(systems, actions, chunk_size=4)
    assert got.crash.dtype == jnp.float32
    assert_trees_equal(got, _reference_scores(systems, actions), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("size", [6])
def test_uneven_batch_is_padded_not_dropped(size):
    systems, actions = planar_batch(size, seed=3)
    got = batch_scores(systems, actions, chunk_size=4)  # pads to 8
    assert got.crash.shape == (size,) and got.engage.shape == (size, 3)
    assert_trees_equal(got, _reference_scores(systems, actions), atol=1e-12, rtol=1e-12)


def test_sharded_map_pytrees_and_several_args():
    def fn(x, tree):
        return {"sum": jnp.sum(x) + tree["a"], "outer": jnp.outer(x, tree["b"])}

    x = jnp.arange(21.0).reshape(7, 3)
    tree = {"a": jnp.linspace(0.0, 1.0, 7), "b": jnp.ones((7, 2))}
    got = sharded_map(fn, x, tree, chunk_size=3)
    want = jax.vmap(fn)(x, tree)
    assert got.keys() == want.keys()
    for key in want:
        np.testing.assert_array_equal(np.asarray(got[key]), np.asarray(want[key]))


def test_sharded_map_explicit_one_device_mesh(batch13):
    systems, actions = batch13
    mesh = Mesh(np.asarray(jax.devices()[:1]), ("batch",))
    got = sharded_map(jaxscore.scores, systems, actions, mesh=mesh)
    assert_trees_equal(got, _reference_scores(systems, actions), atol=1e-12)


def test_gradient_through_padding_and_chunks_equals_vmap():
    # The crash score alone keeps the compile short; the plumbing under test
    # (padding, shard_map, chunked lax.map) is the same for every function.
    alpha = jnp.linspace(-0.4, 0.4, 5)

    def total(a, batched):
        systems, actions = jax.vmap(lambda x: jaxscore.builders.planar_block(alpha=x, p_x=0.1))(a)
        return jnp.sum(batched(systems, actions) ** 2)

    batched = lambda s, a: sharded_map(jaxscore.crash_score, s, a, chunk_size=2)  # noqa: E731
    got = jax.grad(total)(alpha, batched)
    want = jax.jit(jax.grad(total, argnums=0), static_argnums=1)(alpha, jax.vmap(jaxscore.crash_score))
    assert np.all(np.isfinite(np.asarray(got)))
    assert float(jnp.max(jnp.abs(got))) > 1e-3  # alpha does move the crash score
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=1e-12)
    # And against a central finite difference of the batched path, along one direction.
    step = 1e-6
    direction = jnp.linspace(1.0, -0.5, alpha.shape[0])
    fd = (total(alpha + step * direction, batched) - total(alpha - step * direction, batched)) / (2 * step)
    np.testing.assert_allclose(float(got @ direction), float(fd), rtol=1e-6, atol=1e-8)


def test_empty_batch_gives_empty_results():
    systems, actions = planar_batch(4, seed=4)
    empty = jax.tree_util.tree_map(lambda leaf: leaf[:0], (systems, actions))
    got = batch_scores(*empty)
    assert got.crash.shape == (0,) and got.slide.shape == (0, 3)
    assert got.slide_mask.dtype == jnp.bool_


def test_compiled_program_is_reused(batch13):
    systems, actions = batch13
    batch_scores(systems, actions, chunk_size=4)
    before = _compiled.cache_info().hits
    batch_scores(systems, actions, chunk_size=4)
    assert _compiled.cache_info().hits == before + 1


@pytest.mark.parametrize(
    ("size", "devices", "chunk", "want"),
    [(13, 1, None, 13), (13, 4, None, 16), (13, 4, 3, 24), (1, 8, 2, 16), (24, 4, 3, 24)],
)
def test_padded_size(size, devices, chunk, want):
    assert padded_size(size, devices, chunk) == want


def test_chunk_larger_than_batch_adds_no_padding():
    x = jnp.arange(5.0)
    assert sharded_map(jnp.sin, x, chunk_size=1000).shape == (5,)
    np.testing.assert_array_equal(np.asarray(sharded_map(jnp.sin, x, chunk_size=1000)), np.asarray(jnp.sin(x)))


def test_mismatched_leading_axes_name_the_leaf():
    with pytest.raises(ValueError, match=r"batched_args\[1\]\['b'\].*size 3.*shape \(4,\)"):
        sharded_map(lambda x, t: x, jnp.ones(3), {"a": jnp.ones(3), "b": jnp.ones(4)})
    with pytest.raises(ValueError, match="scalar"):
        batch_size(jnp.ones(3), jnp.float64(1.0))


def test_bad_arguments_are_named(batch13):
    systems, actions = batch13
    with pytest.raises(ValueError, match="chunk_size"):
        batch_scores(systems, actions, chunk_size=0)
    with pytest.raises(ValueError, match="mesh: expected an axis named 'batch'"):
        batch_scores(systems, actions, mesh=Mesh(np.asarray(jax.devices()[:1]), ("data",)))
    one_system, one_action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    with pytest.raises(ValueError, match=r"systems.jacobian: expected shape \(batch, l, d, n\)"):
        batch_scores(one_system, actions)
    with pytest.raises(ValueError, match=r"actions.C: expected shape \(batch, n_av, n\)"):
        batch_nominal(systems, one_action)
    with pytest.raises(ValueError, match="systems: expected a ContactSystem"):
        batch_scores(actions, actions)

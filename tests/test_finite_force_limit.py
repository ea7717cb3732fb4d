"""``optimize.goal.finite_force_limit``: the budget the QPs' box rows and the starts' clip use."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from block_problems import block_problem
from optimize.goal import finite_force_limit


def _with_limit(limit):  # noqa: ANN001, ANN202
    return dataclasses.replace(block_problem(), force_limit=jnp.asarray(limit, jnp.float64))


@pytest.mark.parametrize("limit, expected", [(50.0, 50.0), (1e-3, 1e-3), (np.inf, 1e12)])
def test_value(limit, expected):
    np.testing.assert_array_equal(finite_force_limit(_with_limit(limit)), expected)


def test_vmap_over_problems():
    limits = [50.0, np.inf, 2.5]
    batch = jax.tree.map(lambda *leaves: jnp.stack(leaves), *[_with_limit(x) for x in limits])
    np.testing.assert_array_equal(jax.vmap(finite_force_limit)(batch), [50.0, 1e12, 2.5])


@pytest.mark.parametrize("limit, slope", [(50.0, 1.0), (np.inf, 0.0)])
def test_gradient_is_finite(limit, slope):
    def value(x):  # noqa: ANN001, ANN202
        return finite_force_limit(dataclasses.replace(block_problem(), force_limit=x))

    x = jnp.asarray(limit, jnp.float64)
    for derivative in (jax.grad(value)(x), jax.jacfwd(value)(x)):
        assert np.isfinite(derivative), derivative
        np.testing.assert_allclose(derivative, slope)
    if np.isfinite(limit):  # against a central difference
        np.testing.assert_allclose((value(x + 1e-3) - value(x - 1e-3)) / 2e-3, slope, rtol=1e-9)


def test_a_nonpositive_limit_is_refused_before_it_gets_here():
    # make_problem validates the budget that finite_force_limit then reads.
    with pytest.raises(ValueError, match=r"^force_limit: expected a number > 0 \(inf: no budget\), got -1\.0$"):
        block_problem(force_limit=-1.0)

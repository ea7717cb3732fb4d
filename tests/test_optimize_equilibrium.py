"""optimize._equilibrium: the optimizer's least-norm forces against the numpy reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
import reference
from random_systems import largest_problem_groups
from optimize._equilibrium import least_norm_contact_forces, static_forces
from optimize._frames import params_to_action, random_params
from optimize.goal import make_problem
from optimize.random_problems import batch_problems


def _forces(problem, key):  # noqa: ANN001, ANN202
    params = random_params(problem, key)
    params = params._replace(skew=jax.random.normal(jax.random.fold_in(key, 1), params.skew.shape))
    action = params_to_action(params, problem)
    ours = least_norm_contact_forces(
        problem.system, action, problem.force_particular, problem.force_null_projector, problem.force_cutoff
    )
    return action, ours


@pytest.mark.parametrize("d", [2, 3])
def test_least_norm_forces_match_the_reference_pseudo_inverse(d):
    """On 150-300 random problems per dimension (the three largest shape groups of 600
    draws) and random actions, where an equilibrium exists
    (the reference residual is zero), the reduced solve equals ``A^+ b`` of the numpy
    reference; where none exists the optimizer's forces need not (documented)."""
    checked = 0
    for group in largest_problem_groups(600, d, seed=40 + d, keep=3):
        batch = batch_problems(group, force_limit=100.0)
        keys = jax.random.split(jax.random.key(d), len(group))
        actions, ours = jax.jit(jax.vmap(_forces))(batch, keys)
        for index in range(len(group)):
            system = jax.tree.map(lambda x: x[index], batch.system)
            action = jax.tree.map(lambda x: x[index], actions)
            s, a = reference._as_numpy(system, action)
            expected, _, residual = reference.nominal_forces(s, a)
            if residual > 1e-9 * (1.0 + np.abs(expected).max()):
                continue
            np.testing.assert_allclose(np.asarray(ours[index]), expected, atol=1e-8 * (1.0 + np.abs(expected).max()))
            checked += 1
    assert checked >= 150, checked


def test_least_norm_forces_of_the_block_and_their_gradient():
    """The planar block: equal to jaxscore.nominal's forces; d/d b_D matches central
    differences, jacfwd equals jacrev."""
    system, action = jaxscore.builders.planar_block(alpha=0.3, p_x=0.1)
    particular, projector, cutoff = static_forces(system)
    ours = least_norm_contact_forces(system, action, particular, projector, cutoff)
    np.testing.assert_allclose(ours, jaxscore.nominal(system, action).contact_force, atol=1e-12)

    def normal_forces(b_D):  # noqa: ANN001, ANN202
        changed = jaxscore.Action(C=action.C, b_C=action.b_C, D=action.D, b_D=b_D)
        return least_norm_contact_forces(system, changed, particular, projector, cutoff)[:, 0]

    forward = jax.jacfwd(normal_forces)(action.b_D)
    np.testing.assert_allclose(forward, jax.jacrev(normal_forces)(action.b_D), atol=1e-12)
    h = 1e-6
    unit = jnp.zeros_like(action.b_D).at[0].set(1.0)
    central = (normal_forces(action.b_D + h * unit) - normal_forces(action.b_D - h * unit)) / (2 * h)
    np.testing.assert_allclose(forward[:, 0], central, atol=1e-7)


def test_static_forces_gradient_is_finite_on_redundant_contacts():
    """A duplicated contact makes A_0 rank-deficient with repeated singular values:
    gradients with respect to the system stay finite."""
    system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)

    def total(jacobian):  # noqa: ANN001, ANN202
        duplicated = jaxscore.builders.from_matrices(
            jnp.concatenate([jacobian, jacobian[:1]]),
            ["slide", "slide", "stick", "slide"],
            jnp.concatenate([system.mu, system.mu[:1]]),
            n_actuated=2,
            external_force=system.external_force,
            slide_direction=jnp.ones((4, 1)),
        )
        particular, projector, cutoff = static_forces(duplicated)
        return jnp.sum(least_norm_contact_forces(duplicated, action, particular, projector, cutoff) ** 2)

    gradient = jax.grad(total)(system.jacobian)
    assert np.all(np.isfinite(np.asarray(gradient)))


@pytest.mark.parametrize("batch_axes", [(), (1,), (3, 1, 2)])
def test_static_forces_under_vmap(batch_axes):
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    particular, projector, _ = static_forces(system)
    stacked = jax.tree.map(lambda x: jnp.broadcast_to(x, batch_axes + x.shape), system)
    fn = static_forces
    for _ in batch_axes:
        fn = jax.vmap(fn)
    batched_particular, batched_projector, _ = fn(stacked)
    np.testing.assert_allclose(batched_particular, jnp.broadcast_to(particular, batch_axes + particular.shape), atol=1e-12)
    np.testing.assert_allclose(batched_projector, jnp.broadcast_to(projector, batch_axes + projector.shape), atol=1e-12)


def test_make_problem_carries_the_static_forces():
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
    particular, projector, _ = static_forces(system)
    np.testing.assert_allclose(problem.force_particular, particular, atol=1e-12)
    np.testing.assert_allclose(problem.force_null_projector, projector, atol=1e-12)
    np.testing.assert_allclose(problem.natural_projector @ problem.natural_projector, problem.natural_projector, atol=1e-12)


def test_pinv_with_cutoff_matches_numpy_and_drops_rounding_sized_matrices():
    from jaxscore._linalg import pinv_with_cutoff

    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.normal(size=(3, 7)))
    np.testing.assert_allclose(pinv_with_cutoff(a, jnp.asarray(1e-12)), np.linalg.pinv(np.asarray(a)), atol=1e-12)
    tiny = 1e-15 * a  # zero up to rounding at unit scale: dropped, unlike a relative cutoff
    assert float(jnp.abs(pinv_with_cutoff(tiny, jnp.asarray(1e-13))).max()) == 0.0
    forward = jax.jacfwd(lambda x: pinv_with_cutoff(x, jnp.asarray(1e-12)))(a)
    reverse = jax.jacrev(lambda x: pinv_with_cutoff(x, jnp.asarray(1e-12)))(a)
    np.testing.assert_allclose(forward, reverse, atol=1e-10)
    h = 1e-6
    unit = jnp.zeros_like(a).at[1, 2].set(1.0)
    central = (pinv_with_cutoff(a + h * unit, 1e-12) - pinv_with_cutoff(a - h * unit, 1e-12)) / (2 * h)
    np.testing.assert_allclose(forward[..., 1, 2], central, atol=1e-7)


def test_psd_pinv_matches_numpy_with_finite_gradients_under_vmap():
    """``psd_pinv`` (the force solve's ``(M M^T)^+``): numpy's pinv on a rank-deficient
    Gram, rounding-sized eigenvalues dropped by the absolute cutoff, jacfwd = jacrev =
    central differences, finite gradients at repeated eigenvalues, and vmap."""
    from jaxscore._linalg import psd_pinv

    rng = np.random.default_rng(1)
    wide = rng.normal(size=(5, 3))
    gram = jnp.asarray(wide @ wide.T)  # rank 3 of 5: two eigenvalues at rounding level
    cutoff = jnp.asarray(1e-10)
    np.testing.assert_allclose(psd_pinv(gram, cutoff), np.linalg.pinv(np.asarray(gram), hermitian=True), atol=1e-10)
    assert float(jnp.abs(psd_pinv(1e-13 * gram, cutoff)).max()) == 0.0  # below the cutoff: nothing kept

    def symmetric(x):  # noqa: ANN001, ANN202  (perturb within the symmetric matrices)
        return psd_pinv(gram + (x + x.T) / 2, cutoff)

    zero = jnp.zeros_like(gram)
    forward, reverse = jax.jacfwd(symmetric)(zero), jax.jacrev(symmetric)(zero)
    np.testing.assert_allclose(forward, reverse, atol=1e-9)
    # Central differences along a direction that keeps the rank (inside the range).
    direction = jnp.asarray(wide @ np.diag([0.3, -0.2, 0.5]) @ wide.T)
    h = 1e-6
    central = (psd_pinv(gram + h * direction, cutoff) - psd_pinv(gram - h * direction, cutoff)) / (2 * h)
    np.testing.assert_allclose(jnp.tensordot(forward, direction, axes=2), central, atol=1e-6)
    repeated = jnp.diag(jnp.asarray([1.0, 1.0, 0.0]))  # repeated and zero eigenvalues
    grad = jax.grad(lambda g: jnp.sum(psd_pinv(g, cutoff) ** 2))(repeated)
    assert bool(jnp.all(jnp.isfinite(grad)))
    batch = jnp.stack([gram, 2.0 * gram, gram + jnp.eye(5)])
    np.testing.assert_allclose(jax.vmap(psd_pinv, in_axes=(0, None))(batch, cutoff), jnp.stack([psd_pinv(g, cutoff) for g in batch]), atol=1e-12)

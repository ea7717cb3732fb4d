"""Gradients: finite differences and ``jacfwd == jacrev`` at generic points, finite
gradients at degenerate ones (float64).

Generic means every rank stays constant near the point: the crash score (a
singular value picked by rank) and the pseudo-inverses are differentiable only
there, so systems with exact redundancy are kept for the finiteness tests.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import random_systems as rs
import reference
from jax.test_util import check_grads

import jaxscore
from jaxscore.builders import Body, contact_jacobian, planar_block

SYSTEM_INPUTS = ("jacobian", "mu", "external_force", "slide_direction")
ACTION_INPUTS = ("C", "b_C", "D", "b_D")
INPUTS = SYSTEM_INPUTS + ACTION_INPUTS


def _split(system, action):
    """Differentiable inputs as a dict; the rest (modes, mask) as a tuple; ``n_a``."""
    inputs = {name: getattr(system, name) for name in SYSTEM_INPUTS} | {name: getattr(action, name) for name in ACTION_INPUTS}
    return inputs, (system.sliding, system.active), system.n_actuated


def _join(inputs, rest, n_actuated):
    sliding, active = rest
    system = jaxscore.ContactSystem(
        sliding=sliding, active=active, n_actuated=n_actuated, **{name: inputs[name] for name in SYSTEM_INPUTS}
    )
    return system, jaxscore.Action(**{name: inputs[name] for name in ACTION_INPUTS})


def _outputs(inputs, rest, n_actuated, with_residual=False):
    """Every differentiable output of the core, flattened."""
    system, action = _join(inputs, rest, n_actuated)
    scores = jaxscore.scores(system, action)
    nominal = jaxscore.nominal(system, action)
    parts = [scores.crash[None], scores.engage, scores.stick, scores.slide]
    parts += [nominal.velocity, nominal.force, nominal.contact_force.reshape(-1)]
    if with_residual:
        parts.append(nominal.residual[None])
    return jnp.concatenate(parts)


def _generic(system, action) -> bool:
    """A point where every output is smooth: no exact redundancy and no near-ambiguous
    rank (reference.rank_margins); every sliding contact's ``v*`` clearly nonzero and
    off the tangent plane (eq. 33 has ``|v_n*| / |v*|``); every sticking contact's
    ``lambda_t`` clearly nonzero (eq. 20 has its norm).

    ``v* = 0`` is not rare in physical systems: e.g. a body held by one sticking contact
    can turn about the axis through it and the sliding contact, so the command imposes
    nothing there (the score's lowest value); any perturbation of ``M`` that breaks
    rigid-body structure makes ``v*`` small but nonzero, so the score jumps.
    """
    kept, dropped = reference.rank_margins(system, action)
    if kept < 1e8 or dropped != np.inf:
        return False
    s, a = reference._as_numpy(system, action)
    forces = reference.nominal(system, action).contact_force
    for i in np.flatnonzero(s["active"]):
        if s["sliding"][i]:
            local, scale = reference.local_velocity_command(s, a, i)
            if np.linalg.norm(local) < 1e-4 * scale or abs(local[0]) < 1e-4 * np.linalg.norm(local):
                return False
        elif np.linalg.norm(forces[i, 1:]) < 1e-4 * max(1.0, np.abs(forces).max()):
            return False
    return True


GENERIC_SHAPES = {
    "planar": rs.Shape("physical", d=2, n_contacts=4, n_av=2, n_bodies=1, n_fingers=2),
    "spatial": rs.Shape("physical", d=3, n_contacts=4, n_av=2, n_bodies=1, n_fingers=1),
}
COUNT = 6


@functools.cache
def _generic_batch(name):
    pairs = rs.random_group(np.random.default_rng(71), GENERIC_SHAPES[name], COUNT, accept=_generic)
    system, action = rs.to_jaxscore(rs.stack([p[0] for p in pairs]), rs.stack([p[1] for p in pairs]))
    return _split(system, action)


@functools.cache
def _jacobians(name):
    """Forward and reverse Jacobians of every output w.r.t. every input (one compile)."""
    inputs, rest, n_actuated = _generic_batch(name)
    f = functools.partial(_outputs, n_actuated=n_actuated)
    both = jax.jit(jax.vmap(lambda x, r: (jax.jacfwd(f)(x, r), jax.jacrev(f)(x, r))))
    return jax.tree.map(np.asarray, both(inputs, rest))


@pytest.mark.parametrize("name", GENERIC_SHAPES)
def test_jacfwd_equals_jacrev(name):
    forward, reverse = _jacobians(name)
    for key in INPUTS:
        assert np.all(np.isfinite(forward[key])), key
        np.testing.assert_allclose(forward[key], reverse[key], rtol=1e-9, atol=1e-9, err_msg=key)
        assert np.max(np.abs(forward[key])) > 1e-3, f"{key}: no output depends on it"


@pytest.mark.parametrize("name", GENERIC_SHAPES)
def test_gradients_match_finite_differences(name):
    """Central differences along a random direction of each input separately, against
    the forward Jacobian contracted with that direction."""
    inputs, rest, n_actuated = _generic_batch(name)
    forward, _ = _jacobians(name)
    evaluate = jax.jit(jax.vmap(functools.partial(_outputs, n_actuated=n_actuated)))
    rng = np.random.default_rng(72)
    step = 1e-6
    for key in INPUTS:
        tangent = rng.normal(size=inputs[key].shape)
        if key in ("C", "D"):  # rows act on actuated coordinates only
            tangent[..., : inputs[key].shape[-1] - n_actuated] = 0.0
        plus = inputs | {key: inputs[key] + step * tangent}
        minus = inputs | {key: inputs[key] - step * tangent}
        difference = (np.asarray(evaluate(plus, rest)) - np.asarray(evaluate(minus, rest))) / (2 * step)
        batch = tangent.shape[0]
        derivative = np.einsum("bok,bk->bo", forward[key].reshape(batch, forward[key].shape[1], -1), tangent.reshape(batch, -1))
        scale = np.maximum(1.0, np.max(np.abs(derivative), axis=1, keepdims=True))
        np.testing.assert_allclose(derivative / scale, difference / scale, atol=1e-6, err_msg=key)


def test_check_grads_through_the_block_builder():
    """``jax.test_util.check_grads`` (forward and reverse) through ``planar_block`` at
    alpha = 0, where ``[C; Row(N)]`` has the singular value 1 three times (module
    docstring of test_block) but ``sigma_min`` is simple, so every score is smooth."""

    def f(alpha, p_x, width, mu_ground, press_force):
        system, action = planar_block(alpha, p_x, width=width, mu_ground=mu_ground, press_force=press_force)
        scores = jaxscore.scores(system, action)
        return jnp.concatenate([scores.crash[None], scores.engage, scores.stick, scores.slide])

    args = tuple(jnp.asarray(x) for x in (0.0, 0.1, 1.2, 0.35, 8.0))  # generic points: see the FD tests
    check_grads(jax.jit(f), args, order=1, modes=("fwd", "rev"), eps=1e-5)
    # At alpha = 0 the crash score peaks: its derivative in alpha is zero.
    crash_slope = jax.grad(lambda a: jaxscore.crash_score(*planar_block(a, 0.0)))(jnp.asarray(0.0))
    assert abs(float(crash_slope)) <= 1e-10


# --- degenerate points ---------------------------------------------------------------


def _block_with_extra_ground_points(points_x):
    """The unit block with its ground contact as several points (rank-deficient N)."""
    system, action = planar_block(0.2, 0.1)
    block = Body(offset=0, kind="rigid", center=jnp.array([0.0, 0.5]))
    up = jnp.array([0.0, 1.0])
    extra = jnp.stack([contact_jacobian(jnp.array([x, 0.0]), up, None, block, 5) for x in points_x])
    k = len(points_x)
    system = jaxscore.ContactSystem(
        jacobian=jnp.concatenate([system.jacobian, extra]),
        sliding=jnp.concatenate([system.sliding, jnp.ones(k, bool)]),
        mu=jnp.concatenate([system.mu, jnp.full(k, 0.3)]),
        slide_direction=jnp.concatenate([system.slide_direction, jnp.ones((k, 1))]),
        external_force=system.external_force,
        active=jnp.ones(3 + k, bool),
        n_actuated=2,
    )
    return system, action


def _box_on_ground():
    """Spatial unit box sliding on the ground on 4 coplanar corners, pushed by a finger
    on top: N's 4 normal rows have rank 3."""
    n = 9
    box = Body(offset=0, kind="rigid", center=jnp.array([0.0, 0.0, 0.5]))
    finger = Body(offset=6, kind="point")
    up = jnp.array([0.0, 0.0, 1.0])
    corners = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
    rows = [contact_jacobian(jnp.array([x, y, 0.0]), up, None, box, n) for x, y in corners]
    rows.append(contact_jacobian(jnp.array([0.1, 0.0, 1.0]), -up, finger, box, n))
    direction = jaxscore.builders.slide_direction_for(jnp.array([1.0, 0.0, 0.0]), up)
    system = jaxscore.ContactSystem(
        jacobian=jnp.stack(rows),
        sliding=jnp.array([True, True, True, True, False]),
        mu=jnp.array([0.3, 0.3, 0.3, 0.3, 0.9]),
        slide_direction=jnp.stack([direction] * 5),
        external_force=jnp.zeros(n).at[2].set(-9.81),
        active=jnp.ones(5, bool),
        n_actuated=3,
    )
    eye = jnp.eye(n)
    action = jaxscore.Action(C=eye[6:8], b_C=jnp.array([1.0, 0.0]), D=-eye[8:9], b_D=jnp.array([5.0]))
    return system, action


PER_CONTACT = ("jacobian", "sliding", "mu", "slide_direction", "active")


def _replace(system, **fields):
    values = {name: getattr(system, name) for name in PER_CONTACT + ("external_force", "n_actuated")}
    return jaxscore.ContactSystem(**(values | fields))


def _degenerate_cases():
    """Degenerate points, grouped so that each group has one shape (one compile)."""
    block = planar_block(0.0, 0.0)
    system, action = planar_block(0.2, 0.1)
    duplicated = _replace(system, **{name: jnp.concatenate([getattr(system, name), getattr(system, name)[:2]]) for name in PER_CONTACT})
    eye = jnp.eye(5)
    pure_force = jaxscore.Action(C=jnp.zeros((0, 5)), b_C=jnp.zeros(0), D=eye[3:], b_D=jnp.array([0.0, -5.0]))
    return {
        "block": {
            "repeated_singular_values": block,
            "sigma_min_zero": planar_block(jnp.pi / 2, 0.0),
            "zero_velocity_command": planar_block(0.4, 0.1, speed=0.0),
            "no_active_contact": (_replace(block[0], active=jnp.zeros(3, bool)), block[1]),
        },
        "redundant_planar": {
            "face_as_points": _block_with_extra_ground_points([0.0, 0.25]),
            "duplicated_contacts": (duplicated, action),
        },
        "redundant_spatial": {"box_on_four_corners": _box_on_ground()},
        "pure_force": {"pure_force_control": (block[0], pure_force)},
    }


DEGENERATE = _degenerate_cases()


@pytest.mark.parametrize("group", DEGENERATE)
def test_gradients_finite_at_degenerate_points(group):
    cases = DEGENERATE[group]
    system, action = jax.tree.map(lambda *leaves: jnp.stack(leaves), *cases.values())
    inputs, rest, n_actuated = _split(system, action)
    total = lambda x, r: jnp.sum(_outputs(x, r, n_actuated, with_residual=True))  # noqa: E731
    tangent = jax.tree.map(jnp.ones_like, inputs)

    @jax.jit
    @jax.vmap
    def gradient_and_slope(x, r, t):
        # Reverse and forward mode: different code paths through the custom JVPs.
        return jax.grad(total)(x, r), jax.jvp(lambda y: total(y, r), (x,), (t,))[1]

    gradient, slope = gradient_and_slope(inputs, rest, tangent)
    for k, case in enumerate(cases):
        for key in INPUTS:
            assert np.all(np.isfinite(gradient[key][k])), f"{case}: d/d{key} not finite"
        assert np.isfinite(float(slope[k])), case


def test_degenerate_cases_are_degenerate():
    """Guard that the points above really are the degenerate ones named."""
    cases = {name: pair for group in DEGENERATE.values() for name, pair in group.items()}
    assert reference.scores(*cases["sigma_min_zero"]).crash <= 1e-6
    for name in ("face_as_points", "duplicated_contacts", "box_on_four_corners"):
        natural = reference.natural_constraint_rows(reference._as_numpy(*cases[name])[0])
        assert np.linalg.matrix_rank(natural) < natural.shape[0], name
    sv = np.linalg.svd(reference.crash_stack(*cases["repeated_singular_values"]), compute_uv=False)
    assert np.sum(np.isclose(sv, 1.0, atol=1e-12)) == 3
    np.testing.assert_array_equal(np.asarray(cases["zero_velocity_command"][1].b_C), 0.0)


def _block_total(params):
    system, action = planar_block(**params)
    scores, nominal = jaxscore.scores(system, action), jaxscore.nominal(system, action)
    return sum(jnp.sum(leaf) for leaf in jax.tree.leaves((scores, nominal)) if jnp.issubdtype(leaf.dtype, jnp.floating))


_block_gradient = jax.jit(jax.grad(_block_total))


@pytest.mark.parametrize("alpha", [0.0, np.pi / 2])
def test_block_parameter_gradients_finite(alpha):
    """Through the builder, at the block's two special angles, w.r.t. every parameter."""
    values = dict(alpha=alpha, p_x=0.0, width=1.0, height=1.0, mass=1.0, mu_ground=0.3, mu_finger=0.8, speed=1.0, press_force=10.0)
    gradient = _block_gradient({k: jnp.asarray(float(v)) for k, v in values.items()})
    for k in values:
        assert np.isfinite(float(gradient[k])), k
    assert float(gradient["press_force"]) != 0.0  # engage depends on the force command

"""What the scores mean: distance to crashing, homogeneity in the force inputs, and
invariance under relabelling contacts and re-expressing the action (float64)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
import random_systems as rs
import reference

import jaxscore

SHAPES = {
    "planar": rs.Shape("physical", d=2, n_contacts=5, n_av=2, n_bodies=1, n_fingers=2),
    "spatial": rs.Shape("physical", d=3, n_contacts=5, n_av=2, n_bodies=1, n_fingers=1),
}
COUNT = 16


@jax.jit
@jax.vmap
def _evaluate(system, action):
    return jaxscore.scores(system, action), jaxscore.nominal(system, action)


_single_scores = jax.jit(jaxscore.scores)


def _numpy(tree):
    return jax.tree.map(np.asarray, tree)


def _batch(name: str, seed: int):
    pairs = rs.random_group(np.random.default_rng(seed), SHAPES[name], COUNT)
    return rs.stack([p[0] for p in pairs]), rs.stack([p[1] for p in pairs]), pairs


def _run(system: rs.System, action: rs.Action):
    return _numpy(_evaluate(*rs.to_jaxscore(system, action)))


@pytest.mark.parametrize("name", SHAPES)
def test_crash_is_distance_to_rank_deficiency(name):
    """``Delta = -sigma_m u_m v_m^T`` with ``|Delta|_2 = S_crash`` makes ``[C; Row(N)]``
    rank-deficient (eqs. 13-18); 200 random perturbations of norm ``0.99 S_crash``
    never do (Weyl: ``sigma_m`` stays ``>= 0.01 S_crash``)."""
    systems, actions, pairs = _batch(name, 11)
    scores, _ = _run(systems, actions)
    rng = np.random.default_rng(12)
    checked = 0
    for k, (s, a) in enumerate(pairs):
        stack = reference.crash_stack(s, a)
        m, n = stack.shape
        crash = float(scores.crash[k])
        if not (1 <= m <= n) or crash < 1e-6:
            continue
        u, sv, vt = np.linalg.svd(stack)
        assert crash == pytest.approx(sv[m - 1], rel=1e-10)
        worst = -sv[m - 1] * np.outer(u[:, m - 1], vt[m - 1])
        assert np.linalg.norm(worst, 2) == pytest.approx(crash, rel=1e-10)
        assert np.linalg.svd(stack + worst, compute_uv=False)[m - 1] <= 1e-10 * max(1.0, sv[0])
        for _ in range(200):
            delta = rng.normal(size=(m, n))
            delta *= 0.99 * crash / np.linalg.norm(delta, 2)
            assert np.linalg.svd(stack + delta, compute_uv=False)[m - 1] >= 0.01 * crash - 1e-12
        checked += 1
    assert checked >= COUNT // 2


@pytest.mark.parametrize("name", SHAPES)
@pytest.mark.parametrize("factor", [0.5, 3.0])
def test_force_scores_scale_with_force_inputs(name, factor):
    """Scaling ``b_D`` and ``F`` (gravity) by ``k > 0`` scales the forces, engage and
    stick by ``k`` (the force equalities are linear; eq. 20 is positively homogeneous)
    and leaves the velocity scores alone. Scaling ``b_C`` scales ``v`` only."""
    systems, actions, _ = _batch(name, 21)
    base_scores, base_nominal = _run(systems, actions)
    scaled_scores, scaled_nominal = _run(
        dataclasses.replace(systems, external_force=factor * systems.external_force),
        dataclasses.replace(actions, b_D=factor * actions.b_D),
    )
    for field in ("engage", "stick"):
        np.testing.assert_allclose(getattr(scaled_scores, field), factor * getattr(base_scores, field), rtol=1e-9, atol=1e-9)
    for field in ("contact_force", "force", "residual"):
        np.testing.assert_allclose(getattr(scaled_nominal, field), factor * getattr(base_nominal, field), rtol=1e-9, atol=1e-9)
    for field in ("crash", "slide"):
        np.testing.assert_allclose(getattr(scaled_scores, field), getattr(base_scores, field), atol=1e-12)

    velocity_scores, velocity_nominal = _run(systems, dataclasses.replace(actions, b_C=factor * actions.b_C))
    np.testing.assert_allclose(velocity_nominal.velocity, factor * base_nominal.velocity, rtol=1e-9, atol=1e-12)
    for field in ("crash", "slide", "engage", "stick"):
        np.testing.assert_allclose(getattr(velocity_scores, field), getattr(base_scores, field), atol=1e-9)


PER_CONTACT = ("jacobian", "sliding", "mu", "slide_direction", "active")


@pytest.mark.parametrize("name", SHAPES)
def test_invariant_under_contact_reordering(name):
    systems, actions, _ = _batch(name, 31)
    order = np.random.default_rng(32).permutation(SHAPES[name].n_contacts)
    permuted = dataclasses.replace(systems, **{f: getattr(systems, f)[:, order] for f in PER_CONTACT})
    base_scores, base_nominal = _run(systems, actions)
    new_scores, new_nominal = _run(permuted, actions)
    assert not np.array_equal(order, np.arange(order.size))
    np.testing.assert_allclose(new_scores.crash, base_scores.crash, atol=1e-10)
    for field in ("engage", "stick", "slide"):
        np.testing.assert_allclose(getattr(new_scores, field), getattr(base_scores, field)[:, order], atol=1e-9)
    for field in ("engage_mask", "stick_mask", "slide_mask"):
        np.testing.assert_array_equal(getattr(new_scores, field), getattr(base_scores, field)[:, order])
    np.testing.assert_allclose(new_nominal.contact_force, base_nominal.contact_force[:, order], atol=1e-9)
    for field in ("velocity", "force", "residual"):
        np.testing.assert_allclose(getattr(new_nominal, field), getattr(base_nominal, field), atol=1e-9)


def _random_orthogonal(rng, size, batch):
    q, _ = np.linalg.qr(rng.normal(size=(batch, size, size)))
    return q


@pytest.mark.parametrize("name", SHAPES)
def test_invariant_under_change_of_action_basis(name):
    """``C -> Q C, b_C -> Q b_C`` and ``D -> R D, b_D -> R b_D`` (orthogonal ``Q, R``)
    describe the same action: every score and nominal quantity is unchanged."""
    systems, actions, _ = _batch(name, 41)
    rng = np.random.default_rng(42)
    q = _random_orthogonal(rng, actions.C.shape[1], COUNT)
    r = _random_orthogonal(rng, actions.D.shape[1], COUNT)
    rotated = rs.Action(
        C=q @ actions.C, b_C=np.einsum("bij,bj->bi", q, actions.b_C), D=r @ actions.D, b_D=np.einsum("bij,bj->bi", r, actions.b_D)
    )
    assert not np.allclose(rotated.C, actions.C)
    base, new = _run(systems, actions), _run(systems, rotated)
    for got, expected in zip(jax.tree.leaves(new), jax.tree.leaves(base), strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-9)


def test_invariant_under_tangent_basis_rotation():
    """Spatial contacts: rotating a contact's tangent rows by ``R`` (and its slide
    direction with them) rotates ``lambda_t`` by ``R`` and changes no score."""
    systems, actions, _ = _batch("spatial", 51)
    rng = np.random.default_rng(52)
    angle = rng.uniform(0, 2 * np.pi, size=(COUNT, SHAPES["spatial"].n_contacts))
    rot = np.stack([np.stack([np.cos(angle), -np.sin(angle)], -1), np.stack([np.sin(angle), np.cos(angle)], -1)], -2)
    jacobian = systems.jacobian.copy()
    jacobian[:, :, 1:] = rot @ systems.jacobian[:, :, 1:]
    rotated = dataclasses.replace(systems, jacobian=jacobian, slide_direction=np.einsum("blij,blj->bli", rot, systems.slide_direction))
    base_scores, base_nominal = _run(systems, actions)
    new_scores, new_nominal = _run(rotated, actions)
    for field in ("crash", "engage", "stick", "slide"):
        np.testing.assert_allclose(getattr(new_scores, field), getattr(base_scores, field), atol=1e-9)
    np.testing.assert_allclose(new_nominal.contact_force[..., 0], base_nominal.contact_force[..., 0], atol=1e-9)
    np.testing.assert_allclose(
        new_nominal.contact_force[..., 1:], np.einsum("blij,blj->bli", rot, base_nominal.contact_force[..., 1:]), atol=1e-9
    )


def test_inactive_slots_are_ignored():
    """Garbage in inactive slots changes nothing; an inactive slot equals no slot at all."""
    systems, actions, _ = _batch("planar", 61)
    rng = np.random.default_rng(62)
    noisy = dataclasses.replace(
        systems, jacobian=np.where(systems.active[:, :, None, None], systems.jacobian, rng.normal(size=systems.jacobian.shape) * 10)
    )
    base, new = _run(systems, actions), _run(noisy, actions)
    for got, expected in zip(jax.tree.leaves(new), jax.tree.leaves(base), strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-9)
    # Dropping an inactive slot of the first system entirely gives the same result.
    k = int(np.flatnonzero(~systems.active.all(axis=1))[0])
    drop = int(np.flatnonzero(~systems.active[k])[0])
    keep = np.array([i for i in range(systems.active.shape[1]) if i != drop])
    single = rs.System(**{f.name: getattr(systems, f.name)[k] for f in dataclasses.fields(rs.System) if f.name != "n_actuated"}, n_actuated=systems.n_actuated)
    smaller = dataclasses.replace(single, **{f: getattr(single, f)[keep] for f in PER_CONTACT})
    action = rs.Action(*(getattr(actions, f.name)[k] for f in dataclasses.fields(rs.Action)))
    full_scores = _numpy(_single_scores(*rs.to_jaxscore(single, action)))
    small_scores = _numpy(_single_scores(*rs.to_jaxscore(smaller, action)))
    assert small_scores.crash == pytest.approx(float(full_scores.crash), abs=1e-10)
    np.testing.assert_allclose(small_scores.engage, full_scores.engage[keep], atol=1e-9)
    np.testing.assert_allclose(small_scores.slide, full_scores.slide[keep], atol=1e-9)


def test_engage_goes_negative_when_pulling():
    """The sign means what Sec. IV-B says: pulling the finger off the block (negative
    press force at alpha = 0) makes the finger's engage score negative."""
    push = _single_scores(*jaxscore.builders.planar_block(0.0, 0.0, press_force=10.0))
    pull = _single_scores(*jaxscore.builders.planar_block(0.0, 0.0, press_force=-10.0))
    assert float(push.engage[2]) > 0 > float(pull.engage[2])

"""jaxscore against the independent numpy reference on 500 random systems (float64).

Systems of one :class:`random_systems.Shape` are stacked and evaluated with a
single ``jit(vmap(...))``; the reference runs in a Python loop.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import random_systems as rs
import reference

import jaxscore

SYSTEMS_PER_SHAPE = 50  # x 10 shapes = 500 systems
TOLERANCE = 1e-8  # absolute, or relative to the quantity's scale when that is > 1
# Systems with a near-ambiguous rank decision are rejected (reference.clear_rank_decisions).
_accept = reference.clear_rank_decisions


@jax.jit
@jax.vmap
def _core(system, action):
    return jaxscore.scores(system, action), jaxscore.nominal(system, action), jaxscore.evaluate(system, action)


@functools.cache
def _group(index: int, shape: rs.Shape):
    rng = np.random.default_rng(1000 + index)
    return rs.random_group(rng, shape, SYSTEMS_PER_SHAPE, accept=_accept)


SHAPES = rs.default_shapes()


def test_shapes_cover_the_contract():
    """500 systems, planar and spatial, physical and raw, n up to 12, pure force and pure velocity."""
    assert SYSTEMS_PER_SHAPE * len(SHAPES) >= 500
    assert {s.d for s in SHAPES} == {2, 3}
    assert {s.kind for s in SHAPES} == {"physical", "raw"}
    assert max(s.dims[0] for s in SHAPES) == 12
    assert any(s.n_av == 0 for s in SHAPES) and any(s.n_av == s.dims[1] for s in SHAPES)


def _close(core, ref, name, index):
    core = np.asarray(core, np.float64)
    ref = np.asarray(ref, np.float64)
    scale = max(1.0, float(np.max(np.abs(ref), initial=0.0)))
    error = float(np.max(np.abs(core - ref), initial=0.0))
    assert error <= TOLERANCE * scale, f"system {index}: {name} core={core} reference={ref} (error {error:.3g})"


@pytest.mark.parametrize("index", range(len(SHAPES)), ids=[f"{s.kind}-d{s.d}-n{s.dims[0]}-l{s.n_contacts}-nav{s.n_av}" for s in SHAPES])
def test_core_matches_reference(index):
    shape = SHAPES[index]
    pairs = _group(index, shape)
    system, action = rs.to_jaxscore(rs.stack([p[0] for p in pairs]), rs.stack([p[1] for p in pairs]))
    scores, nominal, (evaluated_nominal, evaluated_scores) = jax.tree.map(np.asarray, _core(system, action))
    # evaluate() is scores() and nominal() with one force solve: the same numbers.
    for got, want in zip(jax.tree.leaves((evaluated_scores, evaluated_nominal)), jax.tree.leaves((scores, nominal)), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    for k, (s, a) in enumerate(pairs):
        ref_scores = reference.scores(s, a)
        ref_nominal = reference.nominal(s, a)
        for field in ("engage_mask", "stick_mask", "slide_mask"):
            np.testing.assert_array_equal(getattr(scores, field)[k], getattr(ref_scores, field), err_msg=f"system {k}: {field}")
        for field in ("crash", "engage", "stick", "slide"):
            _close(getattr(scores, field)[k], getattr(ref_scores, field), field, k)
        for field in ("velocity", "force", "contact_force", "residual"):
            _close(getattr(nominal, field)[k], getattr(ref_nominal, field), field, k)


def test_random_systems_include_the_hard_cases():
    """The generator really produces redundancy, padding, both modes, infeasible and feasible systems."""
    rank_deficient = padded = mixed = feasible = infeasible = 0
    for index, shape in enumerate(SHAPES[:7]):  # the physical ones
        for s, a in _group(index, shape)[:20]:
            natural = reference.natural_constraint_rows(reference._as_numpy(s, a)[0])
            if natural.shape[0] > reference.row_basis(natural).shape[0]:
                rank_deficient += 1
            padded += int(not s.active.all())
            mixed += int(s.sliding[s.active].any() and (~s.sliding[s.active]).any())
            residual = reference.nominal(s, a).residual
            feasible += int(residual < 1e-9)
            infeasible += int(residual > 1e-3)
    assert min(rank_deficient, padded, mixed, feasible, infeasible) >= 5, (rank_deficient, padded, mixed, feasible, infeasible)


def test_reference_solves_its_equations():
    """Self-check of the reference: v satisfies Lambda v = b_Lambda when that is feasible,
    and zero-residual forces satisfy Newton, force control and sliding friction."""
    rng = np.random.default_rng(7)
    checked = 0
    for shape in SHAPES:
        for s, a in rs.random_group(rng, shape, 5):
            ns, na = reference._as_numpy(s, a)
            nom = reference.nominal(s, a)
            stacked = np.concatenate([na["C"], reference.natural_constraint_rows(ns)])
            rhs = np.concatenate([na["b_C"], np.zeros(stacked.shape[0] - na["C"].shape[0])])
            if np.linalg.matrix_rank(stacked) == stacked.shape[0]:  # full row rank: feasible
                np.testing.assert_allclose(stacked @ nom.velocity, rhs, atol=1e-9)
            if nom.residual < 1e-9:
                lam = nom.contact_force
                newton = np.einsum("ldn,ld->n", s.jacobian * s.active[:, None, None], lam) + nom.force + s.external_force
                np.testing.assert_allclose(newton, 0.0, atol=1e-8)
                np.testing.assert_allclose(a.D @ nom.force, a.b_D, atol=1e-8)
                for i in np.flatnonzero(s.active & s.sliding):
                    np.testing.assert_allclose(lam[i, 1:], -s.mu[i] * lam[i, 0] * s.slide_direction[i], atol=1e-8)
                checked += 1
            np.testing.assert_array_equal(nom.contact_force[~s.active], 0.0)
            np.testing.assert_array_equal(nom.force[: -s.n_actuated], 0.0)
    assert checked >= 5


@pytest.mark.parametrize("d", [2, 3])
def test_numpy_contact_jacobian_matches_builders(d):
    """random_systems' kinematics agree with jaxscore.builders.contact_jacobian (same frame)."""
    rng = np.random.default_rng(d)
    body_size = 3 if d == 2 else 6
    n = 2 * body_size + d
    center_a, center_b = rng.normal(size=d), rng.normal(size=d)
    bodies_np = [(0, "rigid", center_a), (body_size, "rigid", center_b), (2 * body_size, "point", np.zeros(d))]
    bodies_jax = [jaxscore.builders.Body(b[0], b[1], jnp.asarray(b[2])) for b in bodies_np]
    for a_index, b_index in [(None, 0), (2, 1), (0, 1), (1, 2)]:
        point, normal = rng.normal(size=d), rs.unit(rng.normal(size=d))
        frame = rs.random_frame(rng, normal)
        body_a = lambda bodies: None if a_index is None else bodies[a_index]  # noqa: E731
        expected = rs.contact_jacobian(point, frame, body_a(bodies_np), bodies_np[b_index], n)
        got = jaxscore.builders.contact_jacobian(
            jnp.asarray(point), jnp.asarray(normal), body_a(bodies_jax), bodies_jax[b_index], n, frame=jnp.asarray(frame)
        )
        np.testing.assert_allclose(np.asarray(got), expected, atol=1e-12)
        # Physical meaning: (M v)_0 is the normal separation speed of b's point from a's.
        v = rng.normal(size=n)
        point_velocity = lambda bi: 0.0 if bi is None else rs.point_jacobian(point, bodies_np[bi], n) @ v  # noqa: E731
        np.testing.assert_allclose(expected[0] @ v, normal @ (point_velocity(b_index) - point_velocity(a_index)), atol=1e-12)


def test_reference_matches_jaxscore_dataclasses():
    """The reference accepts jaxscore pytrees as well as the numpy mirrors (duck typing)."""
    pairs = rs.random_group(np.random.default_rng(3), SHAPES[0], 2)
    s, a = pairs[0]
    js, ja = rs.to_jaxscore(s, a)
    assert dataclasses.asdict(reference.scores(js, ja)).keys() == dataclasses.asdict(reference.scores(s, a)).keys()
    np.testing.assert_array_equal(reference.scores(js, ja).slide, reference.scores(s, a).slide)

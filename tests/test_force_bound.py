"""The certificate of infeasible forces (optimize.force.force_margin_bound) and the
search's use of it: against scipy's linprog on the numpy reference forces, against
sampled actions (it bounds every one), a closed form, statuses, skipped solves."""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import jaxscore
import reference
from optimize._frames import params_to_action, random_params
from optimize._objective import Weights
from optimize._solve import RESULTS, finish
from optimize.force import force_margin_bound
from optimize.goal import FORCE_BOUND_TOLERANCE, force_scale, forces_infeasible
from optimize.random_problems import batch_problems, random_problem, to_problem
from optimize.search import search, search_batch

search_module = importlib.import_module("optimize.search")  # the module (optimize.search is the function)

MIN_NORMAL = 0.1
FACETS = 16


def reference_bound(p, min_normal=MIN_NORMAL, facets=FACETS):
    """The bound's LP from the numpy reference: forces of every action are
    ``x_0 + P[:, a] y`` (least norm with force-control rows added to ``A_0``), the
    pyramid around the cone, margin capped at ``1 + |F| + n_min``; scipy's HiGHS."""
    s = {
        "jacobian": p.jacobian, "sliding": p.sliding, "mu": p.mu, "slide_direction": p.slide_direction,
        "external_force": p.external_force, "active": p.active, "n_actuated": p.n_actuated,
    }
    n = p.jacobian.shape[-1]
    no_action = {"C": np.zeros((0, n)), "b_C": np.zeros(0), "D": np.zeros((0, n)), "b_D": np.zeros(0)}
    matrix, rhs, active = reference.force_equalities(s, no_action)
    inverse = reference.pinv(matrix)
    x_0 = inverse @ rhs
    null = np.eye(matrix.shape[1]) - inverse @ matrix
    d = p.jacobian.shape[1]
    f_col = len(active) * d
    cap = 1.0 + np.linalg.norm(p.external_force) + min_normal
    rows, bounds = [], []  # rows . [y, t] <= bound
    for k, i in enumerate(active):
        lam_0, gain = x_0[k * d : (k + 1) * d], null[k * d : (k + 1) * d, f_col:]
        rows.append(np.r_[-gain[0], 1.0])
        bounds.append(lam_0[0] - min_normal)
        if p.sliding[i]:
            continue
        mu, weight = p.mu[i], np.sqrt(1.0 + p.mu[i] ** 2)
        if d == 2:
            directions = np.array([[1.0], [-1.0]])
        else:
            angles = 2 * np.pi * np.arange(facets) / facets
            directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        for u in directions:  # (mu lam_n - u . lam_t) / weight >= t
            rows.append(np.r_[-(mu * gain[0] - u @ gain[1:]) / weight, 1.0])
            bounds.append((mu * lam_0[0] - u @ lam_0[1:]) / weight)
    n_y = null.shape[1] - f_col
    result = scipy.optimize.linprog(
        np.r_[np.zeros(n_y), -1.0], A_ub=np.array(rows), b_ub=np.array(bounds),
        bounds=[(None, None)] * n_y + [(None, cap)], method="highs",
    )
    assert result.status == 0, result.message
    return -result.fun, cap


def draw(seed, d, count, fingers=(1, 2, 3)):
    rng = np.random.default_rng(seed)
    return [random_problem(rng, d, int(rng.choice(fingers))) for _ in range(count)]


def jax_bound(p):
    problem = to_problem(p, min_normal_force=MIN_NORMAL)
    return float(problem.force_margin_bound), problem


@pytest.mark.parametrize("d, count", [(2, 150), (3, 100)])
def test_bound_matches_scipy_on_random_problems(d, count):
    """Never above the exact LP optimum; equal to it near 0, where the certificate's
    sign is decided; the same sign everywhere (cut-off rows aside)."""
    near, certified = 0, 0
    for p in draw(10 + d, d, count):
        value, problem = jax_bound(p)
        expected, cap = reference_bound(p)
        scale = float(force_scale(problem))
        assert value <= expected + 1e-9 * scale, (value, expected)
        if abs(expected) < 0.1 * scale:
            near += 1
            assert value == pytest.approx(expected, abs=1e-6 * scale)
        assert (value > 0) == (expected > 0)
        certified += bool(forces_infeasible(problem))
        assert bool(forces_infeasible(problem)) == (expected < -FORCE_BOUND_TOLERANCE * scale)
    assert near >= 10 and 0.3 * count < certified < 0.95 * count  # both kinds, and values near 0


def margins_of(p, action):
    """Smallest engaging / sticking margin of the reference's least-norm forces (the
    circular cone, eq. 20), and whether they are in equilibrium."""
    system = to_problem(p).system
    s, a = reference._as_numpy(system, action)
    contact_force, _, residual = reference.nominal_forces(s, a)
    margins = []
    for i in range(p.jacobian.shape[0]):
        if not p.active[i]:
            continue
        normal, tangential = contact_force[i, 0], np.linalg.norm(contact_force[i, 1:])
        margins.append(normal - MIN_NORMAL)
        if not p.sliding[i]:
            margins.append((p.mu[i] * normal - tangential) / np.sqrt(1 + p.mu[i] ** 2))
    return min(margins), residual


@pytest.mark.parametrize("d", [2, 3])
def test_bound_is_above_every_sampled_action(d):
    """A relaxation: no action's forces (reference, in equilibrium) beat the bound."""
    rng = np.random.default_rng(d)
    tested = 0
    for index, p in enumerate(draw(20 + d, d, 12)):
        value, problem = jax_bound(p)
        scale = float(force_scale(problem))
        keys = jax.random.split(jax.random.key(index), 25)
        for key in keys:
            b_D = jnp.asarray(rng.normal(scale=20.0, size=problem.n_af))
            action = params_to_action(random_params(problem, key, b_D), problem)
            margin, residual = margins_of(p, action)
            if residual > 1e-8 * scale:
                continue
            tested += 1
            assert margin <= value + 1e-9 * scale, (index, margin, value)
    assert tested >= 100


@pytest.mark.parametrize("side_force", [0.0, 2.0, 4.0, 4.9, 5.5, 9.0])
def test_point_mass_on_the_ground_closed_form(side_force):
    """Nothing actuated: lambda = (m g, -F_x), so the bound is the margin itself,
    min(m g - n_min, (mu m g - |F_x|) / sqrt(1 + mu^2)), negative once |F_x| > mu m g."""
    weight, mu = 9.81, 0.5
    system = jaxscore.builders.from_matrices(
        [[[0.0, 1.0], [1.0, 0.0]]], ["stick"], mu, n_actuated=0, external_force=[side_force, -weight]
    )
    from optimize._equilibrium import static_forces

    x_0, projector, _ = static_forces(system)
    value = float(force_margin_bound(system, x_0, projector, MIN_NORMAL))
    expected = min(weight - MIN_NORMAL, (mu * weight - side_force) / np.sqrt(1 + mu**2))
    assert value == pytest.approx(expected, abs=1e-12)


def test_batched_problems_carry_the_same_bound():
    problems = [p for p in draw(3, 2, 40) if (p.n_actuated, p.n_av) == (3, 1)][:6]
    batch = batch_problems(problems, min_normal_force=MIN_NORMAL)
    singles = [jax_bound(p)[0] for p in problems]
    np.testing.assert_allclose(np.asarray(batch.force_margin_bound), singles, rtol=1e-12, atol=1e-12)


# --- the search ---------------------------------------------------------------------

WEIGHTS = Weights(crash=1.0, barrier=1e-5)


def one_finger_pair():
    """Planar one-finger problems (n_a = 3, n_av = 1): one certified, one not."""
    found = {}
    for p in draw(5, 2, 60, fingers=(1,)):
        if (p.n_actuated, p.n_av) != (3, 1):
            continue
        certified = bool(forces_infeasible(to_problem(p, 100.0, MIN_NORMAL)))
        found.setdefault(certified, p)
        if len(found) == 2:
            return found[True], found[False]
    raise AssertionError("no pair drawn")


@pytest.fixture(scope="module")
def pair():
    return one_finger_pair()


_search = jax.jit(search, static_argnames=("restarts", "skip_forces_infeasible", "retry_restarts", "from_ochs"))


def test_certified_problem_skips_its_solves_and_says_why(pair):
    certified, _ = pair
    problem = to_problem(certified, 100.0, MIN_NORMAL)
    key = jax.random.key(0)
    # Without the OCHS start every candidate is a solve (or its re-scoring): steps tell.
    options = dict(restarts=3, weights=WEIGHTS, retry_restarts=0, from_ochs=False)
    skipped = _search(problem, key, **options)
    solved = _search(problem, key, **options, skip_forces_infeasible=False)
    for best in (skipped, solved):
        assert int(best.status) == RESULTS.forces_infeasible
        assert bool(best.goal_included)
        assert np.any(np.asarray(best.negative)[1:])  # some force score names the failure
        assert np.isfinite(float(best.scores.crash))
    assert int(skipped.steps) == 0 and int(solved.steps) > 0


def test_uncertified_problem_is_searched_as_before(pair):
    _, hopeful = pair
    problem = to_problem(hopeful, 100.0, MIN_NORMAL)
    key = jax.random.key(1)
    on = _search(problem, key, restarts=3, weights=WEIGHTS, retry_restarts=0)
    off = _search(problem, key, restarts=3, weights=WEIGHTS, retry_restarts=0, skip_forces_infeasible=False)
    assert int(on.status) == int(off.status) != RESULTS.forces_infeasible
    assert int(on.steps) == int(off.steps) > 0
    np.testing.assert_allclose(np.asarray(on.action.C), np.asarray(off.action.C), atol=1e-12)


def test_batch_lanes_skip_only_the_certified_problems(pair):
    batch = batch_problems(list(pair) * 2, force_limit=100.0, min_normal_force=MIN_NORMAL)
    key = jax.random.key(2)
    options = dict(progress=False, retry_restarts=0, from_ochs=False)  # every candidate a lane's solve
    on = search_batch(batch, key, 3, WEIGHTS, **options)
    off = search_batch(batch, key, 3, WEIGHTS, **options, skip_forces_infeasible=False)
    status_on, status_off = np.asarray(on.status), np.asarray(off.status)
    np.testing.assert_array_equal(status_on, status_off)
    assert list(status_on == RESULTS.forces_infeasible) == [True, False, True, False]
    steps_on, steps_off = np.asarray(on.steps), np.asarray(off.steps)
    assert np.all(steps_on[[0, 2]] == 0) and np.all(steps_off[[0, 2]] > 0)
    np.testing.assert_array_equal(steps_on[[1, 3]], steps_off[[1, 3]])



def test_batch_scores_a_certified_problems_ochs_start_alone(pair):
    """``search_batch`` splits the certified problems off (``_certified_best``): each
    returns its OCHS start (OCHS's own forces, the frame of the key its full set of
    starts would use) scored exactly; the others are searched as a batch of their own."""
    batch = batch_problems(list(pair) * 2, force_limit=100.0, min_normal_force=MIN_NORMAL)
    key = jax.random.key(3)
    options = dict(progress=False, retry_restarts=0)
    split = search_batch(batch, key, 3, WEIGHTS, **options)
    whole = search_batch(batch, key, 3, WEIGHTS, **options, skip_forces_infeasible=False)
    keys = jax.random.split(key, 4)
    for row in (0, 2):
        problem = jax.tree.map(lambda x: x[row], batch)
        start = search_module._ochs_start(problem, jax.random.split(keys[row], 3)[0], lazy=False, margin=False)
        expected = finish(start, problem, WEIGHTS, jnp.zeros((), jnp.int32), jnp.zeros((), bool))
        got = jax.tree.map(lambda x: x[row], split)
        assert int(got.status) == RESULTS.forces_infeasible and int(got.steps) == 0 and bool(got.goal_included)
        for name in ("C", "b_C", "D", "b_D"):
            np.testing.assert_allclose(getattr(got.action, name), getattr(expected.action, name), atol=1e-12)
        np.testing.assert_allclose(got.scores.crash, expected.scores.crash, atol=1e-12)
        np.testing.assert_allclose(got.scores.engage, expected.scores.engage, atol=1e-9)
    # The uncertified ones: the same search whether or not the others are split off.
    np.testing.assert_array_equal(np.asarray(split.status)[[1, 3]], np.asarray(whole.status)[[1, 3]])
    np.testing.assert_array_equal(np.asarray(split.steps)[[1, 3]], np.asarray(whole.steps)[[1, 3]])
    np.testing.assert_allclose(np.asarray(split.scores.crash)[[1, 3]], np.asarray(whole.scores.crash)[[1, 3]], atol=1e-9)

def test_ochs_start_computes_only_the_force_command_it_keeps():
    """The search's OCHS start (``_ochs_start``) skips the margin LP on certified
    problems and OCHS's force QP where it takes the LP's command: alone and under
    ``vmap`` it equals computing both and choosing (as ``lazy=False`` does), and on
    certified problems the LP's margin is indeed never positive."""
    import dataclasses

    from optimize._frames import params_from_action
    from optimize.baselines import ochs
    from optimize.search import _inside_budget, _margin_force, _ochs_start, _with_margin_force

    def both(problem, key):
        own = ochs(problem).action
        own = dataclasses.replace(own, b_D=_inside_budget(own.b_D, problem))
        start = params_from_action(problem, own, key)
        return _with_margin_force(problem, start), _margin_force(problem, params_to_action(start, problem))[0]

    problems = [p for p in draw(7, 2, 80) if (p.n_actuated, p.n_av) == (6, 1)][:12]
    batch = batch_problems(problems, force_limit=100.0, min_normal_force=MIN_NORMAL)
    keys = jax.random.split(jax.random.key(3), len(problems))
    expected, took = jax.jit(jax.vmap(both))(batch, keys)
    certified = np.asarray(jax.vmap(forces_infeasible)(batch))
    took = np.asarray(took)
    assert certified.any() and took.any() and not took.all(), (certified, took)  # both skips are exercised
    assert not np.any(took & certified)
    close = dict(rtol=1e-12, atol=1e-12)
    # Batched as a batch, alone as alone: OCHS's force QP (qpax) itself can end on
    # another point of a flat optimum under vmap than alone.
    for lazy in (True, False):  # search_batch's starts compute both (lazy=False)
        got_all = jax.jit(jax.vmap(lambda p, k: _ochs_start(p, k, lazy)))(batch, keys)
        for got, want in zip(jax.tree.leaves(got_all), jax.tree.leaves(expected)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), **close)
    new, old = jax.jit(_ochs_start), jax.jit(lambda p, k: both(p, k)[0])
    for index in range(len(problems)):
        problem = jax.tree.map(lambda x: x[index], batch)
        for got, want in zip(jax.tree.leaves(new(problem, keys[index])), jax.tree.leaves(old(problem, keys[index]))):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), err_msg=f"problem {index}", **close)


def test_batch_starts_solve_the_margin_lp_of_the_uncertified_problems_only(monkeypatch):
    """``search_batch``'s starts (``_batch_starts``) are the starts of computing both
    force commands for every problem and choosing, with the margin LP solved once, for
    the problems not certified infeasible (padded), and never for a certified one."""
    from optimize.search import initial_params

    problems = [p for p in draw(7, 2, 80) if (p.n_actuated, p.n_av) == (6, 1)][:12]
    batch = batch_problems(problems, force_limit=100.0, min_normal_force=MIN_NORMAL)
    keys = jax.random.split(jax.random.key(3), len(problems))
    certified = np.asarray(jax.vmap(forces_infeasible)(batch))
    assert certified.any() and not certified.all()
    original, solved = search_module._batch_margin_forces, []

    def recording(subset, firsts):
        solved.append(np.asarray(subset.system.jacobian))
        return original(subset, firsts)

    monkeypatch.setattr(search_module, "_batch_margin_forces", recording)
    got = search_module._batch_starts(batch, keys, 3, True)
    want = jax.jit(jax.vmap(lambda p, k: initial_params(p, k, 3, True, lazy_forces=False)))(batch, keys)
    # The LP in a smaller batch may round differently (qpax under vmap).
    for leaf_got, leaf_want in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(np.asarray(leaf_got), np.asarray(leaf_want), rtol=1e-9, atol=1e-9)
    assert len(solved) == 1
    jacobians = np.asarray(batch.system.jacobian)
    assert len(solved[0]) >= int(np.sum(~certified))  # padded by repeats
    for jacobian in solved[0]:  # each a problem not certified
        matches = np.flatnonzero([np.array_equal(jacobian, other) for other in jacobians])
        assert matches.size and not certified[matches].any()


def test_bound_rejects_too_few_spatial_facets():
    """Bad input is a one-line error naming the argument (a pyramid needs >= 3 facets)."""
    p = draw(4, 3, 1, fingers=(1,))[0]
    problem = to_problem(p)
    with pytest.raises(ValueError, match="friction_facets") as error:
        force_margin_bound(problem.system, problem.force_particular, problem.force_null_projector, 0.1, friction_facets=2)
    assert "\n" not in str(error.value)

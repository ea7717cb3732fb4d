"""Trajectory refinement (optimize/trajectory.py, optimize/_trajectory_plan.py).

One 4-step block example is solved once per module (per-step optima, joint action
refinement, plan refinement in one jitted call); the other tests reuse one jitted
``refine_actions`` so the suite compiles each piece once.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxscore
from optimize._trajectory_examples import block_build, block_example, example_problems, refine_example
from optimize._trajectory_plan import plan_gradient, problem_at
from optimize._frames import params_from_action, params_to_action
from optimize._solve import RESULTS
from optimize.trajectory import (
    evaluate_step,
    evaluate_steps,
    exact_step_objective,
    inner_optimum,
    make_trajectory,
    refine_actions,
    refine_actions_batch,
    subspace_distance,
)

refine = jax.jit(refine_actions, static_argnames="polish")  # max_steps is traced: one compilation
inner = jax.jit(inner_optimum)
batch_refine = jax.jit(refine_actions_batch)
STEPS = 60


@pytest.fixture(scope="module")
def example():
    return block_example(4)


@pytest.fixture(scope="module")
def result(example):
    return refine_example(example, outer_steps=6, inner_steps=30)


@pytest.fixture(scope="module")
def problems(example):
    return example_problems(example)


def _ok(status):
    return np.isin(np.asarray(status), [RESULTS.successful, RESULTS.max_steps_reached])


def test_action_refinement_never_lowers_objective_and_keeps_goal(result):
    refined = result.actions
    assert np.all(_ok(result.per_step.status))
    assert float(refined.initial_objective) == pytest.approx(float(result.before))
    assert float(refined.objective) >= float(refined.initial_objective)
    assert not np.any(refined.frozen)
    assert np.all(refined.steps.goal_included) and np.all(_ok(refined.steps.status))
    # Exact scores of the returned actions are all positive where they apply.
    s = refined.steps.scores
    assert np.all(np.asarray(s.crash) > 0)
    assert np.all(np.where(s.engage_mask, s.engage, 1.0) > 0)


def test_plan_refinement_improves_within_bounds_and_keeps_goal(result, example):
    plan = result.plan
    assert np.all(plan.history_ok)
    # Iteration 0 refines the initial plan's actions from the per-step optima.
    assert float(plan.initial_objective) >= float(result.before)
    # Strictly more robust (a margin far above the inner solve's tolerance).
    assert float(plan.objective) > float(plan.initial_objective) + 0.1
    assert float(plan.objective) >= float(result.before)
    assert np.all(plan.theta >= example.lower - 1e-12) and np.all(plan.theta <= example.upper + 1e-12)
    assert np.all(plan.solution.steps.goal_included) and np.all(_ok(plan.solution.steps.status))
    assert float(jnp.max(jnp.abs(plan.theta - example.theta))) > 1e-3  # the plan moved


def test_large_smoothness_weight_shrinks_subspace_distance(result, problems, example):
    start = result.per_step.params
    free = refine(problems, start, example.weights._replace(smoothness=0.0), max_steps=STEPS, per_step_steps=STEPS)
    smooth = refine(problems, start, example.weights._replace(smoothness=10.0), max_steps=STEPS, per_step_steps=STEPS)
    assert float(free.smoothness) > 0.5  # the per-step optima do jump
    assert float(smooth.smoothness) < 0.2 * float(free.smoothness)
    assert np.all(smooth.steps.goal_included)


def test_zero_smoothness_equals_independent_per_step_refinement(result, problems, example):
    start = result.per_step.params
    weights = example.weights._replace(smoothness=0.0)
    # Only the joint loop (one L-BFGS over all steps, shared line search) ...
    joint = refine(problems, start, weights, max_steps=300, per_step_steps=0)
    # ... against only the per-step pass (vmap of the loop on each step alone).
    alone = refine(problems, start, weights, max_steps=0, per_step_steps=300)
    values = lambda params: evaluate_steps(params, problems, weights).value  # noqa: E731
    # The smooth objective both maximize (the returned actions may be the start where
    # the exact-score safeguard applies: compare the optima).
    np.testing.assert_allclose(values(joint.optimum), values(alone.optimum), rtol=1e-8)
    assert np.all(values(alone.optimum) > values(start) - 1e-12)
    joint_actions = jax.vmap(params_to_action)(joint.optimum, problems)
    alone_actions = jax.vmap(params_to_action)(alone.optimum, problems)
    # The objective is flat in the pushing angle near the optimum: the subspaces
    # agree to the solver's tolerance there.
    assert float(jnp.max(jax.vmap(subspace_distance)(joint_actions.C, alone_actions.C))) < 1e-4


def test_envelope_gradient_matches_finite_differences(result, problems, example):
    weights = example.weights
    polished = refine(problems, result.per_step.params, weights, max_steps=300, per_step_steps=300)
    optimum = inner(problems, polished.params, weights, 500)
    # The envelope theorem needs a stationary inner optimum of a smooth objective.
    assert bool(optimum.converged) and float(optimum.gradient_norm) < 1e-4
    theta = example.theta
    gradient = plan_gradient(theta, optimum.params, problems, example.build, example.context, weights)

    def value(theta_new):
        # V at a nearby plan: re-solved from the optimum's parameters in the smooth
        # chart at the new plan (problem_at), so the start is the same action family.
        systems, G, b_G = jax.vmap(example.build)(theta_new, example.context)
        moved = jax.vmap(problem_at)(problems, systems, G, b_G)
        again = inner(moved, optimum.params, weights, 500)
        assert bool(again.converged)
        return float(again.value)

    h = 1e-3
    for t in (0, 3):
        step = jnp.zeros_like(theta).at[t, 0].set(h)
        difference = (value(theta + step) - value(theta - step)) / (2 * h)
        assert abs(float(gradient[t, 0])) > 0.1  # a real slope, not two zeros agreeing
        assert difference == pytest.approx(float(gradient[t, 0]), rel=1e-3)


def test_batch_refines_many_starts_in_one_call(result, problems, example):
    start = result.per_step.params
    # Two starts (seeds): the per-step optima and a random rotation nudge of them.
    noise = 1e-2 * jax.random.normal(jax.random.key(1), start.skew.shape, start.skew.dtype)
    starts = jax.tree.map(lambda a, b: jnp.stack([a, b]), start, start._replace(skew=start.skew + noise))
    trajectories = jax.tree.map(lambda x: jnp.stack([x, x]), problems)
    batch = batch_refine(trajectories, starts, example.weights, max_steps=STEPS, per_step_steps=STEPS)
    assert batch.objective.shape == (2,)
    assert not np.any(batch.frozen)
    assert np.all(batch.objective >= batch.initial_objective)
    assert np.all(batch.steps.goal_included)
    # Element 0 is exactly the single call.
    single = refine(problems, start, example.weights, max_steps=STEPS, per_step_steps=STEPS)
    assert float(batch.objective[0]) == pytest.approx(float(single.objective), rel=1e-9)


def test_problem_at_reproduces_reference_chart(problems, example):
    systems, G, b_G = jax.vmap(example.build)(example.theta, example.context)
    rebuilt = jax.vmap(problem_at)(problems, systems, G, b_G)
    np.testing.assert_allclose(rebuilt.basis, problems.basis, atol=1e-12)
    np.testing.assert_allclose(rebuilt.goal_velocity, problems.goal_velocity, atol=1e-12)


def test_subspace_distance_is_chordal_distance():
    rng = np.random.default_rng(0)
    a = np.linalg.qr(rng.normal(size=(5, 2)))[0].T
    b = np.linalg.qr(rng.normal(size=(5, 2)))[0].T
    angles = scipy.linalg.subspace_angles(a.T, b.T)
    assert float(subspace_distance(jnp.asarray(a), jnp.asarray(b))) == pytest.approx(2 * np.sum(np.sin(angles) ** 2))
    assert float(subspace_distance(jnp.asarray(a), jnp.asarray(-a))) == pytest.approx(0.0, abs=1e-14)


def test_steps_with_different_contact_counts_are_padded():
    three, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.1, press_force=30.0)
    four, G, b_G = block_build(jnp.array([0.1]), (jnp.asarray(0.3), jnp.asarray(True)))
    trajectory = make_trajectory([three, four], [G, G], [b_G, b_G], force_limit=50.0)
    assert trajectory.system.jacobian.shape == (2, 4, 2, 5)
    assert list(np.asarray(trajectory.system.active[0])) == [True, True, True, False]
    assert bool(trajectory.system.active[1, 3])
    # The padded step evaluates exactly like the unpadded one.
    alone = make_trajectory([three], [G], [b_G], force_limit=50.0)
    step = lambda traj, t: jax.tree.map(lambda x: x[t], traj)  # noqa: E731
    evaluate = jax.jit(lambda traj: evaluate_step(params_from_action(step(traj, 0), action), step(traj, 0), jaxscore_weights()))
    padded_eval = evaluate(trajectory)
    plain_eval = evaluate(alone)
    assert float(padded_eval.value) == pytest.approx(float(plain_eval.value), rel=1e-10)
    assert bool(padded_eval.feasible) == bool(plain_eval.feasible)


def jaxscore_weights():
    from optimize._objective import Weights

    return Weights(crash=1.0, slide=1.0, barrier=0.05)


@pytest.mark.parametrize(
    "field, goals, rhs",
    [("goal_matrices", 2, 3), ("goal_rhs", 3, 2)],
)
def test_length_mismatch_is_a_one_line_error(field, goals, rhs):
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    G, b = jnp.eye(3, 5), jnp.array([1.0, 0, 0])
    with pytest.raises(ValueError) as error:
        make_trajectory([system] * 3, [G] * goals, [b] * rhs)
    message = str(error.value)
    assert "\n" not in message and message.startswith(field) and "T = 3" in message


def test_cli_refine_block_writes_figures(result, tmp_path, capsys):
    from jaxscore import cli

    out = tmp_path / "figs"
    # Same shapes and step counts as the module's fixture: reuses its compilation.
    code = cli.main(["refine", "block", "--steps", "4", "--outer-steps", "6", "--inner-steps", "30", "--out", str(out)])
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["plan.png", "plan.svg", "scores.png", "scores.svg", "summary.json"]
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["objective_after"] == pytest.approx(float(result.plan.objective))
    assert summary["objective_after"] >= summary["objective_before"]
    assert summary["goal_included_after"] is True


@pytest.mark.parametrize("argv", [["refine", "nope"], ["refine", "block", "--steps", "1"], ["refine", "block", "--outer-steps", "0"]])
def test_cli_refine_bad_input_is_one_line(argv, tmp_path, capsys):
    from jaxscore import cli

    out = tmp_path / "never"
    assert cli.main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert not out.exists()

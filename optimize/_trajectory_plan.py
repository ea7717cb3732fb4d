"""Plan refinement: move a plan's free parameters ``theta`` (where a finger touches, a
path's waypoints) up the gradient of the best achievable trajectory objective.

A plan is a differentiable builder ``build(theta_t, context_t) -> (system, G, b_G)``
applied at every step (``theta`` ``(T, k)`` free, ``context`` any per-step pytree held
fixed, e.g. the tilt angle), so ``V(theta) = max_p J_traj(p, theta)``
(:mod:`optimize.trajectory`).

Gradient: envelope theorem. At a converged inner optimum ``p*`` (a stationary point
of the smooth barrier objective, interior because of the barriers),
``dV/dtheta = dJ/dtheta (p*, theta) + dJ/dp (p*, theta) dp*/dtheta`` and the second
term vanishes (``dJ/dp = 0``). So the gradient is the partial derivative of
``J_traj`` at *fixed chart parameters*: one backward pass, no differentiation
through the solver, no Hessian solve. We chose it over ``jax.lax.custom_root``
(implicit differentiation of ``p*``) because we need ``V``'s gradient, not ``p*``'s:
``custom_root`` would solve a linear system with the Hessian of ``J`` for a term that
is zero anyway, and over unrolling because unrolled L-BFGS with line searches and
rejected steps is expensive to differentiate and only approximately right. The
cost of the choice: the gradient is exact only as far as the inner solve converged;
tests/test_trajectory.py checks it against finite differences of re-solved optima.

Fixed chart parameters need a chart that moves smoothly with ``theta``.
:func:`optimize.goal.make_problem` takes an SVD basis (no JVP for full matrices,
and arbitrary where singular values repeat), so :func:`problem_at` rebuilds the
problem at ``theta`` from a reference problem at ``theta_0``: the goal-compatible
projector ``P_c(theta)`` (projector JVPs, no eigenvectors), the reference basis
projected onto it and its complement and re-orthonormalized by a Cholesky factor,
``B(theta) = M L^{-T}`` with ``M = [P_c B_c, (I - P_c) B_o]``, ``L L^T = M^T M``.
At ``theta_0`` this is the reference basis itself, so the chart agrees with the
inner solve's.

Outer loop: ``optax.adam`` on ``-V`` with box bounds (``optax.projections.projection_box``)
in a ``jax.lax.scan``; every iteration re-solves the actions warm-started from the
previous ones. An iteration whose inner optimum is not feasible at every step, or
does not keep every step's goal inclusion, reverts to the best plan so far with a
halved step. The best feasible plan is returned, so refinement never lowers the
objective below the initial plan's.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jaxtyping import Array, Bool, Float

from jaxscore import _linalg
from jaxscore._types import Action, ContactSystem

from ._frames import ActionParams, params_from_action
from ._solve import all_positive_status
from .goal import ActionProblem, goal_velocity, make_problem, rank_tolerance
from .trajectory import (
    TrajectorySolution,
    TrajectoryWeights,
    _total,
    evaluate_steps,
    refine_actions,
)

Builder = Callable[[Array, Any], tuple[ContactSystem, Array, Array]]


def problem_at(reference: ActionProblem, system: ContactSystem, G: Array, b_G: Array) -> ActionProblem:
    """``reference``'s problem rebuilt, differentiably, for a nearby ``system`` and goal.

    Ranks, dimensions and flags are the reference's; ``basis`` and ``goal_velocity``
    follow the new system smoothly (module docstring) and equal the reference's when
    the system and goal do.
    """
    n_a = system.n_actuated
    n_u = system.n - n_a
    dtype = system.jacobian.dtype
    velocity, null_projector, _ = goal_velocity(system, G, b_G)  # v* = [N; G]^+ [0; b_G]
    block = null_projector[:, n_u:]  # P_null[:, actuated]
    # Compatible directions: the null space of that block (goal.py's rule, singular
    # values <= rank_tolerance, i.e. eigenvalues of block^T block <= its square).
    tolerance = rank_tolerance(dtype)
    compatible = jnp.eye(n_a, dtype=dtype) - _linalg.psd_range_projector(block.T @ block, jnp.asarray(tolerance**2, dtype))
    basis0 = jax.lax.stop_gradient(reference.basis)
    inside = jnp.arange(n_a, dtype=jnp.int32) < reference.n_compatible
    moved = jnp.where(inside[None, :], compatible @ basis0, basis0 - compatible @ basis0)
    cholesky = jnp.linalg.cholesky(moved.T @ moved)
    basis = jax.scipy.linalg.solve_triangular(cholesky, moved.T, lower=True).T  # M L^{-T}
    return dataclasses.replace(
        reference, system=system, goal_matrix=G, goal_rhs=b_G, basis=basis, goal_velocity=velocity
    )


def plan_problems(
    build: Builder, theta: Array, context: Any, n_av: int, force_limit: Any = jnp.inf, min_normal_force: Any = 0.0
) -> ActionProblem:
    """Stacked problems of the plan ``theta`` (no gradient flows: SVD bases)."""

    def one(theta_t: Array, context_t: Any) -> ActionProblem:
        system, G, b_G = build(theta_t, context_t)
        return make_problem(system, G, b_G, n_av=n_av, force_limit=force_limit, min_normal_force=min_normal_force)

    return jax.vmap(one)(jax.lax.stop_gradient(theta), context)


def plan_regularizer(theta: Array, plan_smoothness: Any) -> Array:
    """``plan_smoothness * sum_t |theta_{t+1} - theta_t|^2`` (waypoints should not jump)."""
    return plan_smoothness * jnp.sum((theta[1:] - theta[:-1]) ** 2)


def plan_value(
    theta: Array,
    params: ActionParams,
    reference: ActionProblem,
    build: Builder,
    context: Any,
    weights: TrajectoryWeights,
    plan_smoothness: Any = 0.0,
) -> Float[Array, ""]:
    """``J_traj(params, theta) - plan regularizer`` at fixed chart ``params``
    (its ``theta``-gradient at the inner optimum is ``dV/dtheta``, module docstring)."""
    systems, G, b_G = jax.vmap(build)(theta, context)
    problems = jax.vmap(problem_at)(reference, systems, G, b_G)
    evaluation = evaluate_steps(params, problems, weights)
    include = jnp.ones_like(evaluation.feasible)
    return _total(evaluation.value, evaluation.action, include, weights) - plan_regularizer(theta, plan_smoothness)


def plan_gradient(
    theta: Array,
    params: ActionParams,
    reference: ActionProblem,
    build: Builder,
    context: Any,
    weights: TrajectoryWeights,
    plan_smoothness: Any = 0.0,
) -> Array:
    """``dV/dtheta`` by the envelope theorem at converged ``params`` for ``reference``."""
    gradient = jax.grad(plan_value)(theta, params, reference, build, context, weights, plan_smoothness)
    return jnp.where(jnp.isfinite(gradient), gradient, 0.0)


def inner_ok(solution: TrajectorySolution) -> Bool[Array, ""]:
    """Every step feasible, solved (successful or out of steps) and goal-including."""
    status = solution.steps.status
    return jnp.all(~solution.frozen) & jnp.all(all_positive_status(status)) & jnp.all(solution.steps.goal_included) & jnp.isfinite(solution.objective)


class PlanSolution(NamedTuple):
    """Result of :func:`refine_plan` (a pytree; vmap stacks every field)."""

    theta: Float[Array, "T k"]
    """The best feasible plan found."""
    solution: TrajectorySolution
    """Its refined actions, exact scores and goal checks."""
    objective: Float[Array, ""]
    """``V`` (exact scores) minus the plan regularizer at ``theta``."""
    initial_objective: Float[Array, ""]
    """The same at the initial plan (after refining its actions)."""
    history_theta: Float[Array, "iters T k"]
    """Plan evaluated at each outer iteration."""
    history_objective: Float[Array, " iters"]
    """Its objective (``-inf`` where not feasible)."""
    history_ok: Bool[Array, " iters"]
    """Whether that iteration's inner optimum was feasible with the goal kept."""


def _adam_init(optimizer: Any, theta: Array) -> Any:
    with jax.numpy_dtype_promotion("standard"):
        return optimizer.init(theta)


class _Carry(NamedTuple):
    theta: Array
    actions: Action
    opt_state: Any
    scale: Array
    best_theta: Array
    best_value: Array
    best: TrajectorySolution


def refine_plan(
    build: Builder,
    theta: Float[Array, "T k"],
    context: Any,
    init_actions: Action,
    lower: Any,
    upper: Any,
    n_av: int,
    weights: TrajectoryWeights = TrajectoryWeights(),
    force_limit: Any = jnp.inf,
    min_normal_force: Any = 0.0,
    plan_smoothness: Any = 0.0,
    outer_steps: int = 20,
    learning_rate: float = 0.02,
    inner_steps: int = 40,
) -> PlanSolution:
    """Refine the plan ``theta`` and its actions jointly (jittable, vmappable over
    ``theta``/``context``/``init_actions``; ``build``, ``n_av`` and step counts static).

    Args:
      build: ``build(theta_t, context_t) -> (system, G, b_G)``, differentiable in ``theta_t``.
      theta: ``(T, k)`` initial plan.
      context: per-step fixed data (leaves ``(T, ...)``), passed to ``build``.
      init_actions: stacked actions for the initial plan (e.g. per-step optima).
      lower, upper: box bounds on ``theta`` (broadcastable).
      n_av: velocity-controlled directions at every step.
      weights: trajectory objective weights.
      force_limit, min_normal_force: as in :func:`optimize.goal.make_problem`.
      plan_smoothness: weight of :func:`plan_regularizer`.
      outer_steps: plan iterations (each one inner solve and one gradient).
      learning_rate: Adam's step on ``theta`` (units of ``theta``).
      inner_steps: L-BFGS iterations of each warm-started inner solve.
    """
    dtype = theta.dtype
    lower = jnp.broadcast_to(jnp.asarray(lower, dtype), theta.shape)
    upper = jnp.broadcast_to(jnp.asarray(upper, dtype), theta.shape)
    theta = optax.projections.projection_box(theta, lower, upper)
    optimizer = optax.adam(learning_rate)

    def inner(theta: Array, actions: Action) -> tuple[ActionProblem, TrajectorySolution]:
        problems = plan_problems(build, theta, context, n_av, force_limit, min_normal_force)
        start = jax.vmap(params_from_action)(problems, actions)
        return problems, refine_actions(problems, start, weights, max_steps=inner_steps, polish=False)

    # The first scan iteration evaluates the initial plan; start "best" empty.
    shapes = jax.eval_shape(lambda: inner(theta, init_actions)[1])
    empty = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    carry = _Carry(
        theta=theta,
        actions=init_actions,
        opt_state=_adam_init(optimizer, theta),
        scale=jnp.ones((), dtype),
        best_theta=theta,
        best_value=jnp.asarray(-jnp.inf, dtype),
        best=empty,
    )

    def step(carry: _Carry, _: Any) -> tuple[_Carry, tuple[Array, Array, Array]]:
        problems, solution = inner(carry.theta, carry.actions)
        ok = inner_ok(solution)
        value = jnp.where(ok, solution.objective - plan_regularizer(carry.theta, plan_smoothness), -jnp.inf)
        better = ok & (value > carry.best_value)
        best_theta = jnp.where(better, carry.theta, carry.best_theta)
        best_value = jnp.where(better, value, carry.best_value)
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), solution, carry.best)
        gradient = plan_gradient(carry.theta, solution.params, problems, build, context, weights, plan_smoothness)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counters with floats
            updates, opt_state = optimizer.update(-gradient, carry.opt_state, carry.theta)
        moved = optax.projections.projection_box(carry.theta + carry.scale * updates, lower, upper)
        # Not feasible here: go back to the best plan with a smaller step.
        theta_next = jnp.where(ok, moved, best_theta)
        actions_next = jax.tree.map(lambda a, b: jnp.where(ok, a, b), solution.actions, best.actions)
        scale = jnp.where(ok, carry.scale, 0.5 * carry.scale)
        opt_state = jax.tree.map(lambda a, b: jnp.where(ok, a, b), opt_state, carry.opt_state)
        new = _Carry(theta_next, actions_next, opt_state, scale, best_theta, best_value, best)
        return new, (carry.theta, value, ok)

    carry, (thetas, values, oks) = jax.lax.scan(step, carry, None, length=outer_steps)
    return PlanSolution(
        theta=carry.best_theta,
        solution=carry.best,
        objective=carry.best_value,
        initial_objective=values[0],
        history_theta=thetas,
        history_objective=values,
        history_ok=oks,
    )


def refine_plan_batch(
    build: Builder,
    thetas: Float[Array, "B T k"],
    context: Any,
    init_actions: Action,
    lower: Any,
    upper: Any,
    n_av: int,
    weights: TrajectoryWeights = TrajectoryWeights(),
    **options: Any,
) -> PlanSolution:
    """:func:`refine_plan` for ``B`` initial plans in one call (``jax.vmap``; issue #6
    item 5). ``thetas`` ``(B, T, k)`` and ``init_actions`` (leaves ``(B, T, ...)``)
    are batched, ``context`` and the bounds are shared; every result field gets a
    leading ``B``. ``options`` are :func:`refine_plan`'s keyword arguments."""
    return jax.vmap(lambda theta, actions: refine_plan(
        build, theta, context, actions, lower, upper, n_av, weights, **options
    ))(thetas, init_actions)

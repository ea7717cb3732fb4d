"""Worked trajectory examples for :mod:`optimize.trajectory` (``jaxscore refine EXAMPLE``).

``block``: the paper's planar block (:func:`jaxscore.builders.planar_block`) pushed
right at 1 m/s over ground whose friction rises and falls along the path
(``mu_ground(t)`` from 0.2 to 0.35 and back; the per-step context, with a flag
for an optional third ground contact under the block's centre, off here). The plan's free
parameter is where the finger presses, ``theta_t = p_x(t)`` (metres from the block's
centre line, bounded to the top edge less 5 cm); the actions choose the pushing
angle and force. Goal at every step: the block's ``(v_x, v_y, omega) = (1, 0, 0)``.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array

from jaxscore.builders import Body, contact_jacobian, planar_block
from jaxscore._types import Action, ContactSystem

from ._objective import Weights
from ._solve import Solution, make_solver
from .goal import ActionProblem
from ._frames import params_from_action
from .trajectory import TrajectoryWeights, exact_objective, refine_actions, solve_steps
from ._trajectory_plan import Builder, plan_problems, refine_plan
from ._trajectory_tilt import tilt_example


class Example(NamedTuple):
    """A plan to refine: builder, initial plan, context, bounds and settings."""

    name: str
    build: Builder
    theta: Array
    """``(T, k)`` initial plan."""
    context: Any
    """Per-step fixed data (leaves ``(T, ...)``)."""
    lower: Array
    upper: Array
    n_av: int
    force_limit: float
    weights: TrajectoryWeights
    theta_label: str
    start_actions: Action
    """Stacked heuristic actions the per-step solves start from."""
    warm_start: str = "solver"
    """How the per-step optima (the "before") are found: ``"solver"``,
    :func:`optimize.solve` per step; ``"polish"``, the per-step pass of
    :func:`optimize.trajectory.refine_actions` alone (this objective, each step
    independently; for examples where :func:`optimize.solve`'s unbounded force
    barrier is exploited, see :mod:`optimize._trajectory_tilt`)."""


BLOCK_GOAL = jnp.eye(3, 5)


def block_build(theta_t: Array, context_t: tuple[Array, Array]) -> tuple[ContactSystem, Array, Array]:
    """Block system at finger position ``theta_t[0]``; ``context_t = (mu_ground, ridge)``.

    Contact 3 is a ground contact under the block's centre (a ridge), active only
    where ``ridge`` is True: steps differ in contact count through the mask.
    """
    mu_ground, ridge = context_t
    dtype = theta_t.dtype
    system, _ = planar_block(alpha=0.0, p_x=theta_t[0], mu_ground=mu_ground, dtype=dtype)
    block = Body(offset=0, kind="rigid", center=jnp.array([0.0, 0.5], dtype))
    middle = contact_jacobian(jnp.zeros(2, dtype), jnp.array([0.0, 1.0], dtype), None, block, 5)
    system = ContactSystem(
        jacobian=jnp.concatenate([system.jacobian, middle[None]], axis=0),
        sliding=jnp.concatenate([system.sliding, jnp.ones(1, bool)]),
        mu=jnp.concatenate([system.mu, mu_ground[None]]),
        slide_direction=jnp.concatenate([system.slide_direction, jnp.ones((1, 1), dtype)], axis=0),
        external_force=system.external_force,
        active=jnp.concatenate([system.active, ridge[None]]),
        n_actuated=system.n_actuated,
    )
    return system, BLOCK_GOAL.astype(dtype), jnp.array([1.0, 0.0, 0.0], dtype)


def block_example(steps: int = 8, start: float = 0.0, dtype: Any = jnp.float64) -> Example:
    """The ``block`` example (module docstring) with ``steps`` time steps; the initial
    plan puts the finger at ``start + 0.2`` at the first step, drifting to ``start``."""
    if steps < 2:
        raise ValueError(f"steps: expected at least 2 time steps, got {steps}")
    phase = jnp.linspace(0.0, 1.0, steps, dtype=dtype)
    mu_ground = 0.2 + 0.15 * jnp.sin(jnp.pi * phase) ** 2
    ridge = jnp.zeros(steps, bool)  # flat ground (the ridge is for tests of masks)
    theta = (start + 0.2 * (1.0 - phase))[:, None]

    def heuristic(mu: Array) -> Action:
        # Press down hard enough that the finger can drag the block, angle 0.
        return planar_block(alpha=0.0, p_x=start, mu_ground=mu, press_force=30.0, dtype=dtype)[1]

    return Example(
        name="block",
        build=block_build,
        theta=theta,
        context=(mu_ground, ridge),
        lower=jnp.full((steps, 1), -0.45, dtype),
        upper=jnp.full((steps, 1), 0.45, dtype),
        n_av=1,
        force_limit=50.0,
        weights=TrajectoryWeights(step=Weights(crash=1.0, slide=1.0, barrier=0.05), smoothness=1.0),
        theta_label="finger position p_x (m)",
        start_actions=jax.vmap(heuristic)(mu_ground),
    )


EXAMPLES = {"block": block_example, "tilt": tilt_example}


def example_problems(example: Example, theta: Array | None = None) -> ActionProblem:
    """Stacked problems of ``example`` at ``theta`` (default its initial plan)."""
    theta = example.theta if theta is None else theta
    return plan_problems(example.build, theta, example.context, example.n_av, example.force_limit)


def per_step_optima(example: Example, problems: ActionProblem, max_steps: Any = 100) -> Solution:
    """Independent per-step optima from the example's heuristic actions (the warm
    start), found as :attr:`Example.warm_start` says."""
    start = jax.vmap(params_from_action)(problems, example.start_actions)
    if example.warm_start == "polish":
        independent = example.weights._replace(smoothness=0.0, force_smoothness=0.0)
        return refine_actions(problems, start, independent, per_step_steps=max_steps, joint=False).steps
    return solve_steps(problems, start, example.weights.step, make_solver(max_steps=max_steps))


class ExampleResult(NamedTuple):
    """Everything :func:`refine_example` computes (a pytree)."""

    per_step: Solution
    """Independent per-step optima at the initial plan (the "before")."""
    actions: Any
    """:class:`optimize.trajectory.TrajectorySolution`: joint action refinement at the initial plan."""
    plan: Any
    """:class:`optimize._trajectory_plan.PlanSolution`: plan and actions refined."""
    before: Array
    """:func:`optimize.trajectory.exact_objective` of the per-step optima (initial plan)."""


@functools.partial(jax.jit, static_argnames=("build", "n_av", "outer_steps", "inner_steps", "per_step_steps", "warm_start"))
def _refine(build, n_av, theta, context, lower, upper, force_limit, weights, start_actions, outer_steps, inner_steps, per_step_steps, warm_start):
    problems = plan_problems(build, theta, context, n_av, force_limit)
    example = Example("", build, theta, context, lower, upper, n_av, force_limit, weights, "", start_actions, warm_start)
    per_step = per_step_optima(example, problems, per_step_steps)
    actions = refine_actions(problems, per_step.params, weights, max_steps=inner_steps)
    plan = refine_plan(
        build, theta, context, per_step.action, lower, upper, n_av, weights, force_limit,
        outer_steps=outer_steps, inner_steps=inner_steps,
    )
    before = exact_objective(per_step.action, problems, weights)
    return ExampleResult(per_step, actions, plan, before)


def refine_example(example: Example, outer_steps: int = 15, inner_steps: int = 40, per_step_steps: int = 100) -> ExampleResult:
    """Per-step optima, joint action refinement and plan refinement of ``example`` in one jitted call."""
    return _refine(
        example.build, example.n_av, example.theta, example.context, example.lower, example.upper,
        jnp.asarray(example.force_limit, example.theta.dtype), example.weights, example.start_actions,
        outer_steps=outer_steps, inner_steps=inner_steps, per_step_steps=per_step_steps, warm_start=example.warm_start,
    )

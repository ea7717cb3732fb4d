"""Worked example (c) of issue #6: a trajectory built from a MuJoCo scene and a
``qpos`` path through MJX (:func:`jaxscore.mjx.contact_system_at`), actions refined.

Scene: ``examples/planar_block.xml``, the paper's planar block in MuJoCo's x-z
plane (dofs ``block_x, block_z, block_rot, finger_x, finger_z``; the finger's
``qpos`` is its offset from ``(0, 1.0195)``, so it presses at ``x = finger_x``).
The path: the block slides right, ``block_x(t)`` from 0 to ``0.1 (T - 1)`` m, while
the finger's contact point drifts over its top face from ``p_x = 0.2`` to ``-0.1`` m
of the block's centre, ``finger_x(t) = block_x(t) + p_x(t)``. The corners slide on
the floor (``mu = 0.3``), the finger sticks (``mu = 0.8``).

Goal at every step: the block's ``qvel`` ``(v_x, v_z, omega) = (1, 0, 0)`` (system
coordinates keep the block's dofs first, ``dof_order``). Plan refinement is not
done for this example (the plan parameters would be ``qpos`` entries: the same
machinery applies with ``build = contact_system_at``, but compiling MJX's collision
inside the plan gradient is slow on the 2-core machine).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array

from jaxscore.builders import planar_block

from ._frames import params_from_action
from ._objective import Weights
from ._solve import Solution, make_solver
from .goal import ActionProblem
from .trajectory import TrajectorySolution, TrajectoryWeights, exact_objective, make_trajectory, refine_actions, solve_steps

SCENE = Path(__file__).resolve().parents[1] / "examples" / "planar_block.xml"
ACTUATED = ("finger_x", "finger_z")
MODES = {"floor": "slide"}
WEIGHTS = TrajectoryWeights(step=Weights(crash=1.0, slide=1.0, barrier=0.05), smoothness=1.0)
FORCE_LIMIT = 50.0


def qpos_path(steps: int, dtype: Any = jnp.float64) -> tuple[Array, Array]:
    """``(qpos (T, 5), p_x (T,))`` of the module docstring's path."""
    phase = jnp.linspace(0.0, 1.0, steps, dtype=dtype)
    block_x = 0.1 * (steps - 1) * phase
    p_x = 0.2 - 0.3 * phase
    zero = jnp.zeros_like(phase)
    return jnp.stack([block_x, zero, zero, block_x + p_x, zero], axis=1), p_x


@functools.lru_cache(maxsize=1)
def _model() -> Any:
    from jaxscore.mjx import load_model

    return load_model(str(SCENE))[1]


def mjx_trajectory(steps: int = 4) -> tuple[ActionProblem, Array, Any]:
    """The trajectory of the scene along :func:`qpos_path`: ``(problems, qpos, start actions)``.

    The start actions are the builder's heuristic (velocity along +x, pressing
    down with 30 N at the finger), valid in the scene's coordinates because both
    order the finger's ``(x, z)`` last.
    """
    if steps < 2:
        raise ValueError(f"steps: expected at least 2 time steps, got {steps}")
    from jaxscore.mjx import contact_system_at

    model = _model()
    qpos, p_x = qpos_path(steps)
    slide_velocity = jnp.array([1.0, 0.0, 0.0, 1.0, 0.0], qpos.dtype)  # block and finger move +x
    build = jax.jit(jax.vmap(lambda q: contact_system_at(model, q, ACTUATED, MODES, slide_velocity=slide_velocity).system))
    systems = build(qpos)
    G = jnp.eye(3, 5, dtype=qpos.dtype)
    b_G = jnp.array([1.0, 0.0, 0.0], qpos.dtype)
    problems = make_trajectory(systems, [G] * steps, [b_G] * steps, n_av=1, force_limit=FORCE_LIMIT)
    start = jax.vmap(lambda x: planar_block(alpha=0.0, p_x=x, press_force=30.0, dtype=qpos.dtype)[1])(p_x)
    return problems, qpos, start


class MjxResult(NamedTuple):
    """Per-step optima and jointly refined actions of the MJX trajectory (a pytree)."""

    per_step: Solution
    actions: TrajectorySolution
    before: Array
    """:func:`optimize.trajectory.exact_objective` of the per-step optima."""


@functools.partial(jax.jit, static_argnames=("per_step_steps",))
def refine_trajectory(problems: ActionProblem, start_actions: Any, weights: TrajectoryWeights, inner_steps: Any, per_step_steps: int) -> MjxResult:
    """Per-step optima (:func:`optimize.solve`) then joint action refinement."""
    start = jax.vmap(params_from_action)(problems, start_actions)
    per_step = solve_steps(problems, start, weights.step, make_solver(max_steps=per_step_steps))
    actions = refine_actions(problems, per_step.params, weights, max_steps=inner_steps)
    return MjxResult(per_step, actions, exact_objective(per_step.action, problems, weights))


def refine_mjx(steps: int = 4, inner_steps: int = 40, per_step_steps: int = 100) -> tuple[MjxResult, Array]:
    """Build the scene's trajectory and refine its actions: ``(result, qpos)``."""
    problems, qpos, start = mjx_trajectory(steps)
    return refine_trajectory(problems, start, WEIGHTS, inner_steps, per_step_steps), qpos

"""The planar block pushed along x (jaxscore.builders.planar_block) as an optimizer problem.

Shared by the optimizer tests and the two-device subprocess (tests/devices_check.py).
"""

from __future__ import annotations

import jax.numpy as jnp

import jaxscore
from optimize.goal import ActionProblem, make_problem

GOAL_X = jnp.array([[1.0, 0.0, 0.0, 0.0, 0.0]])  # the block's v_x


def block_problem(
    p_x: float = 0.2, G: jnp.ndarray = GOAL_X, b_G: tuple[float, ...] = (1.0,), force_limit: float = 50.0,
    min_normal_force: float = 1.0,
) -> ActionProblem:
    """The block with its finger at ``p_x`` (alpha = 0), goal ``G v = b_G`` (default: v_x = 1)."""
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=p_x)
    return make_problem(system, G, jnp.asarray(b_G), force_limit=force_limit, min_normal_force=min_normal_force)

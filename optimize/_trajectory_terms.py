"""Smooth score terms of the trajectory objective (:mod:`optimize.trajectory`).

The plan gradient (:mod:`optimize._trajectory_plan`) uses the envelope theorem,
which needs the inner optimum to be a stationary point of a *differentiable*
objective. Two of the paper's scores have a kink exactly where they are largest,
so a maximizer sits on the kink and the theorem fails there:

* sliding score (eq. 33), ``psi = cos(arctan mu) - |v_n*| / |v*|``: largest when
  the command moves the freed contact tangentially, ``v_n* = 0``, where ``|v_n*|``
  is not differentiable. On the 4-step block one ground contact sat at
  ``psi = cos(arctan 0.2)`` exactly; autodiff took one side of the kink (slope
  -1.43 in ``p_x``) while the value is flat to first order (central differences
  +0.07 at fixed actions).
* sticking score (eq. 20), ``(mu lambda_n - |lambda_t|) cos(arctan mu)``: largest
  at ``lambda_t = 0``.

Here both absolute values are replaced by ``sqrt(x^2 + delta^2 s^2)`` (``delta`` =
:attr:`TrajectoryWeights.kink_smoothing`, ``s`` = ``|v*|`` for the slide score and
the force unit ``1 + |F| + n_min`` for the stick score). That is a *lower bound*,
within ``delta`` (slide) and ``delta s / sqrt(1 + mu^2)`` (stick) of the exact
score, so a positive smoothed barrier argument implies a positive exact score
(feasibility is conservative), as with the crash surrogate ``S~_crash``.

The force barrier arguments (``S_engage - n_min``, the smoothed ``S_stick``) enter
the barrier as ``s c / (s + c)`` (:func:`saturate_force_barriers`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxscore import _linalg
from jaxscore._nominal import nominal_forces
from jaxscore._scores import local_velocity_command, local_velocity_commands
from jaxscore._types import Action

from ._objective import ScoreTerms, crash_surrogate
from .goal import ActionProblem


def smooth_abs(x: Array, width: Array) -> Array:
    """``sqrt(x^2 + width^2)`` (``>= |x|``, smooth; ``width > 0`` keeps gradients finite)."""
    return jnp.sqrt(x * x + width * width)


def smooth_slide_scores(problem: ActionProblem, action: Action, delta: Any) -> Float[Array, " l"]:
    """Eq. (33) with ``|v_n*| / |v*|`` replaced by ``sqrt(v_n*^2 / |v*|^2 + delta^2)``
    (every contact; masked by the caller). Where the command imposes nothing on the
    contact (``|v*|`` below the core's threshold) the ratio is 1, as in the core."""
    system = problem.system
    if jnp.finfo(system.jacobian.dtype).bits < 64:  # the core's precision rule (jaxscore._scores.slide_score)
        local, scale = jax.vmap(lambda i: local_velocity_command(system, action, i))(jnp.arange(system.n_contacts))
    else:
        local, scale = local_velocity_commands(system, action)
    squared = jnp.sum(local * local, axis=-1)
    threshold = jnp.sqrt(jnp.finfo(local.dtype).eps) * scale
    imposed = squared > threshold * threshold
    ratio_squared = _linalg.safe_divide(local[:, 0] ** 2, jnp.where(imposed, squared, 0.0), 1.0)
    cos_cone = 1.0 / jnp.sqrt(1.0 + system.mu * system.mu)
    return cos_cone - jnp.sqrt(ratio_squared + delta * delta)


def saturate_force_barriers(terms: ScoreTerms, saturation: Any) -> ScoreTerms:
    """Force barrier arguments ``s`` replaced by ``s c / (s + c)`` where ``s > 0``.

    ``-log(s)`` alone rewards ``s -> inf``; near jamming the least-norm forces of an
    exact equilibrium grow without bound (2.8e9 N seen on the block), so the
    barrier is bounded by ``-log(c)``. Same sign, so feasibility is unchanged.
    """
    n_l = terms.engage.shape[0]
    index = jnp.arange(terms.barrier_args.shape[0])
    is_force = (index >= 1) & (index < 1 + 2 * n_l)
    args = terms.barrier_args
    positive = args > 0
    safe = jnp.where(positive, args, 1.0)
    saturated = jnp.where(positive, safe * saturation / (safe + saturation), args)
    return terms._replace(barrier_args=jnp.where(is_force, saturated, args))


def smooth_terms(
    action: Action, problem: ActionProblem, temperature: Any, delta: Any, saturation: Any
) -> tuple[ScoreTerms, Float[Array, ""]]:
    """Score terms of the trajectory objective and the force equalities' residual.

    Like :func:`optimize._objective.score_terms` (crash surrogate, exact engage
    score) but with the smoothed stick and slide scores (module docstring) and
    saturated force barriers. Returns ``(terms, residual)``, the residual of
    :func:`jaxscore._nominal.nominal_forces` (absolute).
    """
    system = problem.system
    dtype = system.jacobian.dtype
    contact_force, _, residual = nominal_forces(system, action)
    force_scale = jax.lax.stop_gradient(1.0 + _linalg.safe_norm(system.external_force) + problem.min_normal_force)
    mu = system.mu
    engage = contact_force[:, 0]
    tangential_squared = jnp.sum(contact_force[:, 1:] ** 2, axis=-1)
    width = jnp.asarray(delta, dtype) * force_scale
    stick = (mu * engage - jnp.sqrt(tangential_squared + width * width)) / jnp.sqrt(1.0 + mu * mu)
    slide = smooth_slide_scores(problem, action, jnp.asarray(delta, dtype))
    active = system.active
    stick_mask = active & ~system.sliding
    slide_mask = active & system.sliding
    engage = jnp.where(active, engage, 0.0)
    stick = jnp.where(stick_mask, stick, 0.0)
    slide = jnp.where(slide_mask, slide, 0.0)
    crash = crash_surrogate(system, action.C, jnp.asarray(temperature, dtype))
    args = jnp.concatenate([crash[None], engage - problem.min_normal_force, stick, slide])
    mask = jnp.concatenate([jnp.ones(1, bool), active, stick_mask, slide_mask])
    terms = ScoreTerms(crash, engage, stick, slide, active, stick_mask, slide_mask, args, mask, force_scale)
    return saturate_force_barriers(terms, saturation), residual

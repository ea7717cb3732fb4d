"""Nominal velocity and least-norm forces (paper Sec. III, eqs. 3-11, Sec. IV intro).

Single-instance functions: batch them with ``jax.vmap``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from . import _linalg
from ._types import Action, ContactSystem, Nominal


def natural_constraint_mask(system: ContactSystem) -> Bool[Array, "l d"]:
    """Which rows of ``M`` enter ``N`` (eq. 3): all rows of sticking contacts, the
    normal row of sliding ones, none of inactive ones."""
    d = system.d
    is_normal_row = jnp.arange(d) == 0
    keep = jnp.logical_or(~system.sliding[:, None], is_normal_row[None, :])
    return jnp.logical_and(keep, system.active[:, None])


def natural_constraint(system: ContactSystem) -> Float[Array, "ld n"]:
    """``N`` of eq. (4) at fixed shape ``(l*d, n)``: rows that don't enter are zero.

    Zero rows change neither the pseudo-inverse solution, the row space nor the
    null space, so modes stay data and one compiled function serves all of them.
    """
    mask = natural_constraint_mask(system)
    rows = jnp.where(mask[:, :, None], system.jacobian, 0.0)
    return rows.reshape(-1, system.n)


def velocity_constraint(system: ContactSystem, action: Action) -> tuple[Array, Array]:
    """``Lambda = [C; N]`` and ``b_Lambda = [b_C; 0]`` (eq. 11)."""
    natural = natural_constraint(system)
    stacked = jnp.concatenate([action.C, natural], axis=0)
    rhs = jnp.concatenate([action.b_C, jnp.zeros(natural.shape[0], natural.dtype)])
    return stacked, rhs


def nominal_velocity(system: ContactSystem, action: Action) -> Float[Array, " n"]:
    """``v = Lambda^+ b_Lambda``: least-norm solution of eqs. (4) and (9)."""
    stacked, rhs = velocity_constraint(system, action)
    return _linalg.pinv(stacked) @ rhs


def force_equalities(system: ContactSystem, action: Action) -> tuple[Array, Array]:
    """Linear equalities ``A x = b`` on ``x = [lambda (l*d); f_a (n_a)]``.

    Rows: Newton (eq. 8) ``M^T lambda + [0; f_a] + F = 0``; force control (eq. 10)
    ``D f = b_D``; sliding friction (eq. 7) ``lambda_t = -mu lambda_n s`` for each
    active sliding contact. Inactive contacts get zero columns (so ``lambda_i = 0``).
    """
    l, d, n = system.jacobian.shape
    n_a = system.n_actuated
    n_u = n - n_a
    dtype = system.jacobian.dtype

    jacobian = jnp.where(system.active[:, None, None], system.jacobian, 0.0)
    newton_lambda = jacobian.reshape(l * d, n).T  # (n, l*d): M^T
    newton_actuated = jnp.concatenate([jnp.zeros((n_u, n_a), dtype), jnp.eye(n_a, dtype=dtype)], axis=0)
    newton = jnp.concatenate([newton_lambda, newton_actuated], axis=1)

    force_control = jnp.concatenate(
        [jnp.zeros((action.D.shape[0], l * d), dtype), action.D[:, n_u:]], axis=1
    )

    # Sliding friction (eq. 7): lambda_t,k + mu * s_k * lambda_n = 0, k = 1..d-1.
    applies = jnp.logical_and(system.sliding, system.active)
    friction_rows = jnp.zeros((l, d - 1, l, d), dtype)
    contact = jnp.arange(l)
    tangent = jnp.arange(d - 1)
    friction_rows = friction_rows.at[contact[:, None], tangent[None, :], contact[:, None], tangent[None, :] + 1].set(1.0)
    friction_rows = friction_rows.at[contact[:, None], tangent[None, :], contact[:, None], 0].set(
        system.mu[:, None] * system.slide_direction
    )
    friction_rows = jnp.where(applies[:, None, None, None], friction_rows, 0.0)
    friction = jnp.concatenate(
        [friction_rows.reshape(l * (d - 1), l * d), jnp.zeros((l * (d - 1), n_a), dtype)], axis=1
    )

    matrix = jnp.concatenate([newton, force_control, friction], axis=0)
    rhs = jnp.concatenate([-system.external_force, action.b_D, jnp.zeros(l * (d - 1), dtype)])
    return matrix, rhs


def nominal_forces(system: ContactSystem, action: Action) -> tuple[Array, Array, Array]:
    """Least-norm ``(lambda (l, d), f (n,), residual)`` satisfying eqs. (7), (8), (10).

    "We only pick a unique one by minimizing the magnitude of f and lambda" (Sec. IV):
    ``x = A^+ b`` minimizes ``|lambda|^2 + |f_a|^2`` over all solutions, and is the
    least-squares one when none exists; the residual ``|A x - b|`` says which.
    """
    l, d, n = system.jacobian.shape
    n_a = system.n_actuated
    matrix, rhs = force_equalities(system, action)
    solution = _linalg.pinv(matrix) @ rhs
    residual = _linalg.safe_norm(matrix @ solution - rhs)
    contact_force = solution[: l * d].reshape(l, d)
    force = jnp.concatenate([jnp.zeros(n - n_a, solution.dtype), solution[l * d :]])
    return contact_force, force, residual


def nominal(system: ContactSystem, action: Action) -> Nominal:
    """Nominal velocity, robot force, contact forces and equilibrium residual.

    Args:
      system: one contact system (batch with ``jax.vmap``).
      action: one HFVC action for it.

    Returns:
      A :class:`Nominal`.

    Examples:
      >>> import jaxscore
      >>> system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> sol = jaxscore.nominal(system, action)
      >>> bool(sol.residual < 1e-5)
      True
    """
    contact_force, force, residual = nominal_forces(system, action)
    return Nominal(
        velocity=nominal_velocity(system, action),
        force=force,
        contact_force=contact_force,
        residual=residual,
    )

"""Contact systems and actions from raw matrices."""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._types import Action, ContactSystem

MODES = ("stick", "slide")


def modes_to_sliding(modes: Sequence[str] | ArrayLike) -> Array:
    """``["stick", "slide", ...]`` (or booleans, True = slide) to the ``sliding`` mask."""
    if isinstance(modes, (list, tuple)) and modes and isinstance(modes[0], str):
        for index, mode in enumerate(modes):
            if mode not in MODES:
                raise ValueError(f"contacts[{index}].mode: expected 'stick' or 'slide', got {mode!r}")
        return jnp.asarray([mode == "slide" for mode in modes])
    return jnp.asarray(modes, dtype=bool)


def from_matrices(
    jacobian: ArrayLike,
    modes: Sequence[str] | ArrayLike,
    mu: ArrayLike,
    n_actuated: int,
    external_force: ArrayLike | None = None,
    slide_direction: ArrayLike | None = None,
    active: ArrayLike | None = None,
    dtype: jnp.dtype | None = None,
) -> ContactSystem:
    """A :class:`ContactSystem` from its matrices.

    Args:
      jacobian: ``(l, d, n)`` local contact Jacobians, normal row first.
      modes: ``l`` modes, ``"stick"``/``"slide"`` (or booleans, True = slide).
      mu: ``(l,)`` friction coefficients (a scalar broadcasts).
      n_actuated: number of actuated coordinates (the last ones).
      external_force: ``(n,)``; default zero.
      slide_direction: ``(l, d-1)`` unit tangent directions of sliding; default the
        first tangent (ignored for sticking contacts).
      active: ``(l,)`` mask of real contacts; default all.
      dtype: floating dtype; default that of ``jacobian`` (JAX's default float if an int).

    Examples:
      >>> import jaxscore
      >>> system = jaxscore.builders.from_matrices(
      ...     [[[1.0, 0.0, -1.0], [0.0, 1.0, 0.0]]], ["stick"], 0.5, n_actuated=1)
      >>> system.jacobian.shape
      (1, 2, 3)
    """
    jacobian = jnp.asarray(jacobian, dtype=dtype)
    if not jnp.issubdtype(jacobian.dtype, jnp.floating):
        jacobian = jacobian.astype(jnp.asarray(0.0).dtype)
    dtype = jacobian.dtype
    l, d, n = jacobian.shape
    sliding = jnp.broadcast_to(modes_to_sliding(modes), (l,))
    mu = jnp.broadcast_to(jnp.asarray(mu, dtype), (l,))
    if external_force is None:
        external_force = jnp.zeros(n, dtype)
    if slide_direction is None:
        slide_direction = jnp.zeros((l, d - 1), dtype).at[:, 0].set(1.0)
    if active is None:
        active = jnp.ones(l, bool)
    return ContactSystem(
        jacobian=jacobian,
        sliding=sliding,
        mu=mu,
        slide_direction=jnp.asarray(slide_direction, dtype).reshape(l, d - 1),
        external_force=jnp.asarray(external_force, dtype),
        active=jnp.broadcast_to(jnp.asarray(active, bool), (l,)),
        n_actuated=int(n_actuated),
    )


def action_from_matrices(C: ArrayLike, b_C: ArrayLike, D: ArrayLike, b_D: ArrayLike, n: int, dtype: jnp.dtype | None = None) -> Action:
    """An :class:`Action`; empty ``C``/``D`` (``[]``) become ``(0, n)`` matrices."""

    def matrix(value: ArrayLike) -> Array:
        array = jnp.asarray(value, dtype=dtype)
        return array.reshape(0, n) if array.size == 0 else array

    def vector(value: ArrayLike) -> Array:
        return jnp.asarray(value, dtype=dtype).reshape(-1)

    C, D = matrix(C), matrix(D)
    b_C, b_D = vector(b_C).astype(C.dtype), vector(b_D).astype(D.dtype)
    return Action(C=C, b_C=b_C, D=D.astype(C.dtype), b_D=b_D)

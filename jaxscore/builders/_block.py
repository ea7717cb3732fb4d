"""The paper's planar block-pushing system (Sec. V, Fig. 7)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from .._types import Action, ContactSystem
from ._rigid import Body, contact_jacobian

GRAVITY = 9.81


def planar_block(
    alpha: ArrayLike,
    p_x: ArrayLike,
    *,
    width: ArrayLike = 1.0,
    height: ArrayLike = 1.0,
    mass: ArrayLike = 1.0,
    mu_ground: ArrayLike = 0.3,
    mu_finger: ArrayLike = 0.8,
    speed: ArrayLike = 1.0,
    press_force: ArrayLike = 10.0,
    gravity: ArrayLike = GRAVITY,
    dtype: jnp.dtype | None = None,
) -> tuple[ContactSystem, Action]:
    """Block on the ground pushed right by a point finger on its top edge (Fig. 7).

    Coordinates ``v = (v_x, v_y, omega)`` of the block (at its centre, ``height/2``
    above the ground) then ``(v_x, v_y)`` of the finger (actuated). Contacts:
    0 left and 1 right ground corner (sliding right, ``mu_ground``), 2 the finger at
    ``(p_x, height)``, ``p_x`` measured from the block's centre line (sticking,
    ``mu_finger``). Velocity control along ``(cos alpha, sin alpha)`` at ``speed``
    m/s; force control perpendicular to it, ``D = (sin alpha, -cos alpha)``, so at
    ``alpha = 0`` the finger presses down with ``press_force`` N.

    Every argument is differentiable. Units: m, kg, N, rad, m/s.

    Examples:
      >>> system, action = planar_block(alpha=0.0, p_x=0.0)
      >>> system.jacobian.shape, action.C.shape
      ((3, 2, 5), (1, 5))
    """
    if dtype is None:
        dtype = jnp.result_type(float)
    as_float = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    alpha, p_x, width, height = map(as_float, (alpha, p_x, width, height))
    mass, mu_ground, mu_finger, speed, press_force, gravity = map(
        as_float, (mass, mu_ground, mu_finger, speed, press_force, gravity)
    )
    n = 5
    zero = jnp.zeros((), dtype)
    center = jnp.stack([zero, height / 2])
    block = Body(offset=0, kind="rigid", center=center)
    finger = Body(offset=3, kind="point")
    up = jnp.array([0.0, 1.0], dtype)
    jacobian = jnp.stack(
        [
            contact_jacobian(jnp.stack([-width / 2, zero]), up, None, block, n),
            contact_jacobian(jnp.stack([width / 2, zero]), up, None, block, n),
            contact_jacobian(jnp.stack([p_x, height]), -up, finger, block, n),
        ]
    )
    system = ContactSystem(
        jacobian=jacobian,
        sliding=jnp.array([True, True, False]),
        mu=jnp.stack([mu_ground, mu_ground, mu_finger]),
        # Ground tangent is +x (frame convention): the block slides right.
        slide_direction=jnp.ones((3, 1), dtype),
        external_force=jnp.stack([zero, -mass * gravity, zero, zero, zero]),
        active=jnp.ones(3, bool),
        n_actuated=2,
    )
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    action = Action(
        C=jnp.stack([zero, zero, zero, c, s])[None, :],
        b_C=speed[None],
        D=jnp.stack([zero, zero, zero, s, -c])[None, :],
        b_D=press_force[None],
    )
    return system, action

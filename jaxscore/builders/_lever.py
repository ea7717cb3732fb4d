"""Levering a block up against a corner (paper Fig. 1c and Fig. 5)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from .._types import Action, ContactSystem
from ._rigid import Body, contact_jacobian, slide_direction_for

from ._block import GRAVITY


def lever_block(
    theta: ArrayLike,
    finger_position: ArrayLike = 0.5,
    *,
    width: ArrayLike = 1.0,
    height: ArrayLike = 0.5,
    mass: ArrayLike = 1.0,
    mu_floor: ArrayLike = 0.3,
    mu_wall: ArrayLike = 0.3,
    mu_finger: ArrayLike = 0.8,
    speed: ArrayLike = 1.0,
    press_force: ArrayLike = 10.0,
    gravity: ArrayLike = GRAVITY,
    dtype: jnp.dtype | None = None,
) -> tuple[ContactSystem, Action]:
    """A block leaning in the corner of a floor (``y = 0``) and a wall (``x = 0``,
    on the left), levered up by a point finger on its top face.

    Geometry (planar, m): the block's bottom edge, of length ``width``, runs from its
    wall corner ``P_w = (0, width sin theta)`` to its floor corner ``P_f = (width cos
    theta, 0)``; ``theta`` is that edge's angle to the floor. The block extends
    ``height`` from that edge along its normal ``u = (sin theta, cos theta)`` (up and
    to the right). The finger touches the top face (the one opposite that edge) at
    ``P_w + height u + finger_position * width e``, ``e = (cos theta, -sin theta)``,
    so ``finger_position`` runs from 0 (the wall end) to 1.

    Coordinates ``(v_x, v_y, omega)`` of the block at its centre, then ``(v_x, v_y)``
    of the finger (actuated). Contacts: 0 the floor corner (normal +y, sliding
    towards the wall), 1 the wall corner (normal +x, sliding up), both with their
    own friction; 2 the finger (sticking, normal into the top face).

    Action: levering up is a rotation (clockwise, ``omega = -speed`` rad/s) about the
    instantaneous centre ``(width cos theta, width sin theta)`` where the two corners'
    normals meet. The velocity command is the finger's velocity under that rotation
    (``C`` its unit direction, ``b_C`` its magnitude); the force command presses with
    ``press_force`` N along the perpendicular direction that points into the block.

    Every argument is differentiable. Units: m, kg, N, rad, m/s.

    Examples:
      >>> system, action = lever_block(theta=0.5)
      >>> system.jacobian.shape, action.C.shape, action.D.shape
      ((3, 2, 5), (1, 5), (1, 5))
    """
    if dtype is None:
        dtype = jnp.result_type(float)
    as_float = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    theta, finger_position, width, height = map(as_float, (theta, finger_position, width, height))
    mass, mu_floor, mu_wall, mu_finger = map(as_float, (mass, mu_floor, mu_wall, mu_finger))
    speed, press_force, gravity = map(as_float, (speed, press_force, gravity))
    n = 5
    zero = jnp.zeros((), dtype)
    c, s = jnp.cos(theta), jnp.sin(theta)
    along = jnp.stack([c, -s])  # e: bottom edge direction, wall corner -> floor corner
    up = jnp.stack([s, c])  # u: into the block from its bottom edge
    wall_corner = jnp.stack([zero, width * s])
    floor_corner = jnp.stack([width * c, zero])
    center = wall_corner + 0.5 * width * along + 0.5 * height * up
    finger_point = wall_corner + height * up + finger_position * width * along
    block = Body(offset=0, kind="rigid", center=center)
    finger = Body(offset=3, kind="point")

    floor_normal = jnp.array([0.0, 1.0], dtype)
    wall_normal = jnp.array([1.0, 0.0], dtype)
    jacobian = jnp.stack(
        [
            contact_jacobian(floor_corner, floor_normal, None, block, n),
            contact_jacobian(wall_corner, wall_normal, None, block, n),
            contact_jacobian(finger_point, -up, finger, block, n),
        ]
    )
    # Rotation omega about the instantaneous centre: v(p) = omega * (-(p - c)_y, (p - c)_x).
    pivot = jnp.stack([width * c, width * s])
    omega = -speed

    def velocity_at(point):
        r = point - pivot
        return omega * jnp.stack([-r[1], r[0]])

    slide_direction = jnp.stack(
        [
            slide_direction_for(velocity_at(floor_corner), floor_normal),
            slide_direction_for(velocity_at(wall_corner), wall_normal),
            jnp.ones(1, dtype),  # sticking: unused
        ]
    )
    system = ContactSystem(
        jacobian=jacobian,
        sliding=jnp.array([True, True, False]),
        mu=jnp.stack([mu_floor, mu_wall, mu_finger]),
        slide_direction=slide_direction,
        external_force=jnp.stack([zero, -mass * gravity, zero, zero, zero]),
        active=jnp.ones(3, bool),
        n_actuated=2,
    )
    finger_velocity = velocity_at(finger_point)
    finger_speed = jnp.sqrt(jnp.sum(finger_velocity**2))
    direction = finger_velocity / finger_speed
    perpendicular = jnp.stack([direction[1], -direction[0]])
    # Press into the block: flip the perpendicular if it points out of the top face.
    perpendicular = jnp.where(jnp.dot(perpendicular, -up) >= 0, perpendicular, -perpendicular)
    action = Action(
        C=jnp.concatenate([jnp.zeros(3, dtype), direction])[None, :],
        b_C=finger_speed[None],
        D=jnp.concatenate([jnp.zeros(3, dtype), perpendicular])[None, :],
        b_D=press_force[None],
    )
    return system, action

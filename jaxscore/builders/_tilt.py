"""Tilting a block about a table edge with a point finger (Hou & Mason, "Robust
Execution of Contact-Rich Motion Plans by Hybrid Force-Velocity Control", ICRA 2019)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from .._types import Action, ContactSystem
from ._rigid import Body, contact_jacobian

from ._block import GRAVITY


def tilt_block(
    phi: ArrayLike,
    finger_x: ArrayLike = 0.5,
    finger_y: ArrayLike = 0.0,
    *,
    size: ArrayLike = 0.075,
    mass: ArrayLike = 0.5,
    mu_table: ArrayLike = 0.8,
    mu_finger: ArrayLike = 0.8,
    speed: ArrayLike = 0.1,
    press_force: ArrayLike = 2.0,
    gravity: ArrayLike = GRAVITY,
    dtype: jnp.dtype | None = None,
) -> tuple[ContactSystem, Action]:
    """A cube on a table tilted up about one of its bottom edges by a point finger (spatial).

    Geometry (m): a cube of side ``size`` (75 mm, 0.5 kg by default, as in the ICRA
    2019 experiment; ``mu = 0.8`` everywhere) whose bottom edge along the world ``y``
    axis, ``x = z = 0``, ``|y| <= size/2``, stays on the table. In its own frame the
    cube fills ``x in [-size, 0]``, ``z in [0, size]``; tilting by ``phi`` rotates it
    by ``phi`` about ``+y`` (``R_y(phi)``), which lifts its far side (``x = -size``).
    The finger touches the top face at body point ``(-finger_x * size, finger_y *
    size, size)``: ``finger_x`` runs from 0 (above the edge) to 1 (far side).

    Coordinates: the cube's ``(v, omega)`` (6, world frame at its centre), then the
    finger's velocity (3, actuated). Contacts, all sticking: 0 and 1 the two ends of
    the rotation edge on the table (normal ``+z``, ``mu_table``), 2 the finger (normal
    into the top face, ``mu_finger``). The edge as two point contacts leaves exactly
    one motion: rotation about it.

    Action: rotate about the edge at ``speed`` rad/s. The velocity command is the
    finger's velocity under that rotation (``C`` its unit direction, ``b_C`` its
    magnitude); force control in the two perpendicular directions: pressing with
    ``press_force`` N along the one in the ``xz`` plane that points into the cube,
    and 0 N along ``y``.

    Every argument is differentiable. Units: m, kg, N, rad, m/s, rad/s.

    Examples:
      >>> system, action = tilt_block(phi=0.3)
      >>> system.jacobian.shape, action.C.shape, action.D.shape
      ((3, 3, 9), (1, 9), (2, 9))
    """
    if dtype is None:
        dtype = jnp.result_type(float)
    as_float = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    phi, finger_x, finger_y, size, mass = map(as_float, (phi, finger_x, finger_y, size, mass))
    mu_table, mu_finger, speed, press_force, gravity = map(as_float, (mu_table, mu_finger, speed, press_force, gravity))
    n = 9
    zero = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    c, s = jnp.cos(phi), jnp.sin(phi)
    rotation = jnp.stack([jnp.stack([c, zero, s]), jnp.stack([zero, one, zero]), jnp.stack([-s, zero, c])])  # R_y(phi)

    def world(body_point):
        return rotation @ body_point

    center = world(jnp.stack([-size / 2, zero, size / 2]))
    finger_point = world(jnp.stack([-finger_x * size, finger_y * size, size]))
    top_normal = world(jnp.stack([zero, zero, one]))
    cube = Body(offset=0, kind="rigid", center=center)
    finger = Body(offset=6, kind="point")
    table_normal = jnp.stack([zero, zero, one])
    edge_ends = [jnp.stack([zero, sign * size / 2, zero]) for sign in (-1.0, 1.0)]
    jacobian = jnp.stack(
        [contact_jacobian(p, table_normal, None, cube, n) for p in edge_ends]
        + [contact_jacobian(finger_point, -top_normal, finger, cube, n)]
    )
    system = ContactSystem(
        jacobian=jacobian,
        sliding=jnp.zeros(3, bool),
        mu=jnp.stack([mu_table, mu_table, mu_finger]),
        slide_direction=jnp.zeros((3, 2), dtype).at[:, 0].set(1.0),  # unused: all stick
        external_force=jnp.stack([zero, zero, -mass * gravity, zero, zero, zero, zero, zero, zero]),
        active=jnp.ones(3, bool),
        n_actuated=3,
    )
    # Rotation about the edge (the y axis through the origin): v(p) = speed * (y x p).
    finger_velocity = speed * jnp.stack([finger_point[2], zero, -finger_point[0]])
    finger_speed = jnp.sqrt(jnp.sum(finger_velocity**2))
    direction = finger_velocity / finger_speed
    lateral = jnp.stack([zero, one, zero])
    pressing = jnp.cross(direction, lateral)
    pressing = jnp.where(jnp.dot(pressing, -top_normal) >= 0, pressing, -pressing)
    pad = jnp.zeros(6, dtype)
    action = Action(
        C=jnp.concatenate([pad, direction])[None, :],
        b_C=finger_speed[None],
        D=jnp.stack([jnp.concatenate([pad, pressing]), jnp.concatenate([pad, lateral])]),
        b_D=jnp.stack([press_force, zero]),
    )
    return system, action

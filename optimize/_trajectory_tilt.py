"""Worked example (b) of issue #6: tilting a block from 0 to 45 degrees, refining
where the finger touches its top face along the tilt.

Planar on purpose: :func:`jaxscore.builders.tilt_block` is spatial (9 coordinates,
three 3-D contacts) and its 4-step trajectory took 385 s to compile on the shared
2-core machine; the planar section of the same task (the ICRA 2019 tilting
experiment seen from the side) has 5 coordinates and two 2-D contacts.

Geometry (m, the spatial builder's defaults): a square block of side ``size``
(75 mm, 0.5 kg) on a table, pivoting about its bottom-right corner, the origin. In
its own frame it fills ``x in [-size, 0]``, ``y in [0, size]``; tilting by ``phi``
rotates it by ``-phi`` about the corner, which lifts its far (left) side.

Coordinates: the block's ``(v_x, v_y, omega)`` at its centre, then the finger's
``(v_x, v_y)`` (actuated). Contacts, both sticking: 0 the pivot corner on the table
(normal +y, ``mu_table``), 1 the finger on the top face at body point ``(-f size,
size)`` (normal into the block, ``mu_finger``); ``f`` runs from 0 (above the pivot)
to 1 (far corner). Goal: ``omega = -speed`` (lifting), which with the sticking pivot
is the rotation about the corner.

The plan's free parameter is ``theta_t = f(t)``; the context is ``phi_t``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jaxtyping import Array

from jaxscore._types import Action, ContactSystem
from jaxscore.builders import Body, contact_jacobian
from jaxscore.builders._block import GRAVITY

from ._objective import Weights
from .trajectory import TrajectoryWeights

SIZE = 0.075
MASS = 0.5
SPEED = 0.1  # rad/s
TILT_GOAL = jnp.array([[0.0, 0.0, 1.0, 0.0, 0.0]])


def _rotation(phi: Array) -> Array:
    c, s = jnp.cos(phi), jnp.sin(phi)
    return jnp.stack([jnp.stack([c, s]), jnp.stack([-s, c])])  # R(-phi)


def planar_tilt(
    phi: Any,
    finger: Any,
    *,
    size: Any = SIZE,
    mass: Any = MASS,
    mu_table: Any = 0.8,
    mu_finger: Any = 0.8,
    gravity: Any = GRAVITY,
    dtype: Any = jnp.float64,
) -> ContactSystem:
    """The planar tilting system (module docstring) at tilt ``phi`` with the finger at
    fraction ``finger`` of the top face. Differentiable in every argument."""
    as_float = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    phi, finger, size, mass, mu_table, mu_finger, gravity = map(as_float, (phi, finger, size, mass, mu_table, mu_finger, gravity))
    n = 5
    zero = jnp.zeros((), dtype)
    rotation = _rotation(phi)
    center = rotation @ jnp.stack([-size / 2, size / 2])
    block = Body(offset=0, kind="rigid", center=center)
    hand = Body(offset=3, kind="point")
    point = rotation @ jnp.stack([-finger * size, size])
    top_normal = rotation @ jnp.stack([zero, jnp.ones((), dtype)])
    jacobian = jnp.stack([
        contact_jacobian(jnp.zeros(2, dtype), jnp.array([0.0, 1.0], dtype), None, block, n),
        contact_jacobian(point, -top_normal, hand, block, n),
    ])
    return ContactSystem(
        jacobian=jacobian,
        sliding=jnp.zeros(2, bool),
        mu=jnp.stack([mu_table, mu_finger]),
        slide_direction=jnp.ones((2, 1), dtype),  # unused: both stick
        external_force=jnp.stack([zero, -mass * gravity, zero, zero, zero]),
        active=jnp.ones(2, bool),
        n_actuated=2,
    )


def tilt_build(theta_t: Array, phi_t: Array) -> tuple[ContactSystem, Array, Array]:
    """Plan builder: finger fraction ``theta_t[0]`` at tilt ``phi_t``; goal ``omega = -SPEED``."""
    dtype = theta_t.dtype
    system = planar_tilt(phi_t, theta_t[0], dtype=dtype)
    return system, TILT_GOAL.astype(dtype), jnp.array([-SPEED], dtype)


def tilt_heuristic(phi: Array, finger: Array, press_force: Any = 8.0) -> Action:
    """Velocity control along the finger's velocity under the rotation, pressing into the block."""
    dtype = jnp.asarray(phi).dtype
    point = _rotation(phi) @ jnp.stack([-finger * SIZE, jnp.asarray(SIZE, dtype)])
    velocity = -SPEED * jnp.stack([-point[1], point[0]])  # omega x r, omega = -SPEED
    direction = velocity / jnp.linalg.norm(velocity)
    pressing = jnp.stack([direction[1], -direction[0]])
    into = -(_rotation(phi) @ jnp.array([0.0, 1.0], dtype))
    pressing = jnp.where(jnp.dot(pressing, into) >= 0, pressing, -pressing)
    pad = jnp.zeros(3, dtype)
    return Action(
        C=jnp.concatenate([pad, direction])[None],
        b_C=jnp.linalg.norm(velocity)[None],
        D=jnp.concatenate([pad, pressing])[None],
        b_D=jnp.asarray(press_force, dtype)[None],
    )


def tilt_example(steps: int = 4, dtype: Any = jnp.float64):
    """The ``tilt`` example: ``steps`` tilts from 0 to 45 degrees, finger initially
    at 0.35 of the top face from the pivot (the heuristic start is feasible there at every tilt), bounded to ``f in [0.05, 0.95]``."""
    from ._trajectory_examples import Example  # the examples module imports this one

    if steps < 2:
        raise ValueError(f"steps: expected at least 2 time steps, got {steps}")
    phi = jnp.linspace(0.0, jnp.pi / 4, steps, dtype=dtype)
    theta = jnp.full((steps, 1), 0.35, dtype)
    return Example(
        name="tilt",
        build=tilt_build,
        theta=theta,
        context=phi,
        lower=jnp.full((steps, 1), 0.05, dtype),
        upper=jnp.full((steps, 1), 0.95, dtype),
        n_av=1,
        force_limit=10.0,
        # No linear force weight: the robustness to sticking enters through the
        # (saturated, c = 10 N) barrier only, so unbounded forces are never rewarded.
        weights=TrajectoryWeights(step=Weights(crash=1.0, barrier=0.05), smoothness=1.0, force_saturation=10.0),
        theta_label="finger f on the top face (0 = pivot)",
        start_actions=jax.vmap(tilt_heuristic)(phi, theta[:, 0]),
        # optimize.solve's per-step optima drive S_crash to ~1e-8 with 1e6-1e12 N
        # contact forces (its -log barrier on forces is unbounded): start from the
        # heuristic and polish each step on the trajectory objective instead.
        warm_start="polish",
    )

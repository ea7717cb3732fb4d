"""Write the example inputs of ``jaxscore score`` (run from the repository root).

    .venv/bin/python examples/make_examples.py

* ``planar_block.json``: the paper's block (Fig. 7) at alpha = 0, p_x = 0.
* ``spatial_box.json``: a unit cube on the ground, four sliding corner contacts,
  dragged along +x by a point finger pressing on the centre of its top face
  (velocity control in x and y, force control down).
* ``systems.json``: a list of mixed sizes (block at three angles, the cube).
* ``planar_block_sweep.npz``: the block over 32 push angles, as an NPZ batch.

tests/test_io.py checks the committed files equal what this script builds.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from jaxscore import io  # noqa: E402
from jaxscore._types import Action, ContactSystem  # noqa: E402
from jaxscore.builders import Body, contact_jacobian, planar_block, slide_direction_for  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
SWEEP_ALPHAS = jnp.linspace(-0.6, 0.6, 32)


def spatial_box(press_force: float = 10.0, mass: float = 1.0, mu_ground: float = 0.3, mu_finger: float = 0.8, speed: float = 1.0) -> tuple[ContactSystem, Action]:
    """Unit cube (centre at height 0.5, coordinates (v, omega)) and a point finger (3 coordinates, actuated)."""
    n = 9
    box = Body(offset=0, kind="rigid", center=jnp.array([0.0, 0.0, 0.5]))
    finger = Body(offset=6, kind="point")
    up = jnp.array([0.0, 0.0, 1.0])
    corners = [jnp.array([x, y, 0.0]) for x in (-0.5, 0.5) for y in (-0.5, 0.5)]
    ground = [contact_jacobian(corner, up, None, box, n) for corner in corners]
    top = contact_jacobian(jnp.array([0.0, 0.0, 1.0]), -up, finger, box, n)
    slide = slide_direction_for(jnp.array([1.0, 0.0, 0.0]), up)  # the box slides along +x on the ground
    system = ContactSystem(
        jacobian=jnp.stack(ground + [top]),
        sliding=jnp.array([True, True, True, True, False]),
        mu=jnp.array([mu_ground] * 4 + [mu_finger]),
        slide_direction=jnp.stack([slide] * 4 + [jnp.array([1.0, 0.0])]),
        external_force=jnp.zeros(n).at[2].set(-mass * 9.81),
        active=jnp.ones(5, bool),
        n_actuated=3,
    )
    unit = jnp.eye(n)
    action = Action(
        # Velocity control of the finger in x and y: with y force-controlled instead,
        # the box's y motion would be free and nothing would keep the corners sliding.
        C=unit[6:8],
        b_C=jnp.array([speed, 0.0]),
        D=-unit[8:9],  # presses down with press_force
        b_D=jnp.array([press_force]),
    )
    return system, action


def block_list() -> list[tuple[ContactSystem, Action]]:
    return [planar_block(alpha=alpha, p_x=p_x) for alpha, p_x in ((-0.2, 0.0), (0.0, 0.0), (0.3, 0.2))] + [spatial_box()]


def block_sweep() -> tuple[ContactSystem, Action]:
    return jax.vmap(lambda alpha: planar_block(alpha=alpha, p_x=0.0))(SWEEP_ALPHAS)


def main() -> None:
    io.save_json(os.path.join(HERE, "planar_block.json"), planar_block(alpha=0.0, p_x=0.0))
    io.save_json(os.path.join(HERE, "spatial_box.json"), spatial_box())
    io.save_json(os.path.join(HERE, "systems.json"), block_list())
    io.save_npz(os.path.join(HERE, "planar_block_sweep.npz"), *block_sweep())


if __name__ == "__main__":
    main()

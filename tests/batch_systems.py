"""Mixed batches of planar systems for the batching and sharding tests.

Not a reference: these only feed ``jaxscore``; the tests compare the batched,
sharded and chunked paths with ``jax.jit(jax.vmap(...))`` of the same function.
The mix covers what could make per-element results depend on their batch
neighbours or on padding: both modes on every contact, inactive contacts, and
degenerate commands (velocity along a contact normal, zero force command).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jaxscore


def planar_batch(size: int, seed: int = 0, dtype: jnp.dtype = jnp.float64) -> tuple[jaxscore.ContactSystem, jaxscore.Action]:
    """``size`` planar block systems (l=3, d=2, n=5) with varied geometry and modes."""
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(-1.2, 1.2, size)
    alpha[::5] = np.pi / 2  # velocity straight up: along the finger's normal
    p_x = rng.uniform(-0.6, 0.6, size)
    mu_ground = rng.uniform(0.0, 1.0, size)
    press = rng.uniform(-5.0, 20.0, size)
    press[::7] = 0.0

    def build(a, p, m, f):
        return jaxscore.builders.planar_block(alpha=a, p_x=p, mu_ground=m, press_force=f, dtype=dtype)

    # jit: one compile is cheaper than op-by-op dispatch of the vmapped builder.
    systems, actions = jax.jit(jax.vmap(build))(*(jnp.asarray(x, dtype) for x in (alpha, p_x, mu_ground, press)))
    sliding = rng.random((size, 3)) < 0.5
    active = rng.random((size, 3)) < 0.85
    active[::3] = True
    systems = dataclasses.replace(systems, sliding=jnp.asarray(sliding), active=jnp.asarray(active))
    return systems, actions

"""The lever (Fig. 1c/5) and tilt (ICRA 2019) builders: geometry, kinematic
consistency of the commanded motion, scores against the numpy reference, gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
import reference
from jaxscore.builders._lever import lever_block
from jaxscore.builders._tilt import tilt_block

# Jitted once per builder (eager op-by-op dispatch is what makes small tests slow).
_lever_nominal = jax.jit(lambda theta: (lever_block(theta)[0], jaxscore.nominal(*lever_block(theta))))
_tilt_nominal = jax.jit(lambda phi: (tilt_block(phi)[0], jaxscore.nominal(*tilt_block(phi))))


@pytest.mark.parametrize("theta", [0.3, 0.9, 1.3])
def test_lever_commanded_motion_keeps_every_contact(theta):
    """The levering rotation about the instantaneous centre is a motion the contacts
    allow: the nominal velocity has zero normal velocity at the two sliding corners,
    zero relative velocity at the sticking finger, and slides as declared."""
    system, nominal = _lever_nominal(theta)
    local = np.einsum("ldn,n->ld", np.asarray(system.jacobian), np.asarray(nominal.velocity))
    np.testing.assert_allclose(local[:, 0], 0.0, atol=1e-12)  # no contact separates or penetrates
    np.testing.assert_allclose(local[2], 0.0, atol=1e-12)  # finger sticks
    # Corners slide along their declared directions (floor corner to the wall, wall corner up).
    for i in (0, 1):
        assert local[i, 1] * float(system.slide_direction[i, 0]) > 0
    np.testing.assert_allclose(float(nominal.velocity[2]), -1.0, atol=1e-12)  # omega = -speed


def test_lever_geometry():
    theta, width = 0.4, 1.2
    system, _ = lever_block(theta, width=width)
    # Floor contact: M row 0 is +y velocity of the floor corner (w cos t, 0).
    j = np.asarray(system.jacobian)
    center = np.array([0.0, width * np.sin(theta)]) + 0.5 * width * np.array([np.cos(theta), -np.sin(theta)]) + 0.25 * np.array(
        [np.sin(theta), np.cos(theta)]
    )
    r = np.array([width * np.cos(theta), 0.0]) - center
    np.testing.assert_allclose(j[0, 0, :3], [0.0, 1.0, r[0]], atol=1e-12)
    r_wall = np.array([0.0, width * np.sin(theta)]) - center
    np.testing.assert_allclose(j[1, 0, :3], [1.0, 0.0, -r_wall[1]], atol=1e-12)


@pytest.mark.parametrize("phi", [0.0, 0.4, 1.0])
def test_tilt_commanded_motion_is_rotation_about_edge(phi):
    system, nominal = _tilt_nominal(phi)
    v = np.asarray(nominal.velocity)
    np.testing.assert_allclose(v[3:6], [0.0, 0.1, 0.0], atol=1e-12)  # omega = speed about +y
    local = np.einsum("ldn,n->ld", np.asarray(system.jacobian), v)
    np.testing.assert_allclose(local, 0.0, atol=1e-12)  # every contact sticks
    # Centre velocity = omega x centre (the edge is at the origin).
    size = 0.075
    center = np.array([-size / 2 * np.cos(phi) + size / 2 * np.sin(phi), 0.0, size / 2 * np.sin(phi) + size / 2 * np.cos(phi)])
    np.testing.assert_allclose(v[:3], np.cross([0.0, 0.1, 0.0], center), atol=1e-12)
    assert float(nominal.residual) < 1e-10


@pytest.mark.parametrize("builder,value", [(lever_block, 0.7), (tilt_block, 0.5)])
def test_scores_match_reference(builder, value):
    system, action = builder(value)
    got = jax.jit(jaxscore.scores)(system, action)
    want = reference.scores(system, action)
    for name in ("crash", "engage", "stick", "slide"):
        np.testing.assert_allclose(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), atol=1e-9, err_msg=name)


@pytest.mark.parametrize("builder,args", [(lever_block, (0.7, 0.4)), (tilt_block, (0.5, 0.6, 0.1))])
def test_differentiable_in_every_parameter(builder, args):
    """Gradient of a smooth summary of the scores w.r.t. the geometry, vs central differences."""

    def summary(*params):
        s = jaxscore.scores(*builder(*params))
        return s.crash + jnp.sum(s.engage) * 0.01 + jnp.sum(s.stick) * 0.01

    params = [jnp.asarray(a) for a in args]
    grads = jax.jit(jax.grad(summary, argnums=tuple(range(len(params)))))(*params)
    f = jax.jit(summary)
    h = 1e-6
    for k in range(len(params)):
        up = [p + (h if j == k else 0.0) for j, p in enumerate(params)]
        down = [p - (h if j == k else 0.0) for j, p in enumerate(params)]
        fd = (f(*up) - f(*down)) / (2 * h)
        assert np.isfinite(float(grads[k]))
        np.testing.assert_allclose(float(grads[k]), float(fd), rtol=1e-5, atol=1e-7)


def test_sweeps_run_and_force_qp_feasible_somewhere():
    from jaxscore import sweeps

    for make in (sweeps.lever, sweeps.tilt):
        table = make(points=9)
        assert table.shape == (9,)
        assert np.all(np.isfinite(table.scores.crash))
        assert table.extra["force_feasible"].any()

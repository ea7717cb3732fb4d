"""The paper's planar block (Sec. V, Figs. 7-9) against closed forms derived by hand.

Coordinates ``v = (v_x, v_y, omega, f_x, f_y)``: block at its centre ``(0, h/2)``,
then the finger. Contacts (rows ``[normal; tangent]`` of ``M_i``, block columns
first, finger columns last):

* 0 left corner ``(-w/2, 0)``, normal ``+y``, tangent ``+x``:
  ``[0, 1, -w/2, 0, 0]``, ``[1, 0, h/2, 0, 0]`` (sliding right);
* 1 right corner ``(w/2, 0)``: ``[0, 1, w/2, 0, 0]``, ``[1, 0, h/2, 0, 0]`` (sliding right);
* 2 finger at ``(p_x, h)``, normal ``-y`` into the block, tangent ``-x``:
  ``[0, -1, -p_x, 0, 1]``, ``[-1, 0, h/2, 1, 0]`` (sticking).

Crash (eq. 18). ``N`` = both ground normal rows and both finger rows, rank 4, so
``Null(N)`` is ``u = (1, 0, 0, 1, 0) / sqrt(2)`` (block and finger translate right
together), whatever ``w, h, p_x``. ``[C; Row(N)]`` has Gram ``I - u u^T + c c^T``; on
``span(u, c)`` with ``a = c.u = cos(alpha)/sqrt(2)`` it is ``[[a^2, ab], [ab, 1 + b^2]]``
(``b^2 = 1 - a^2``), eigenvalues ``1 -+ sqrt(1 - a^2)``, the others are 1. So
``S_crash = sqrt(1 - sqrt(1 - cos^2(alpha) / 2))``: ``sqrt(1 - 1/sqrt(2))`` at 0, 0 at
+-90 deg. Nominal velocity: ``v = t u sqrt(2)`` with ``C v = t cos(alpha) = speed``.

Slide (eq. 33), contact 0. ``Lambda_bar = [C; right normal; finger rows]``. With the
right corner ``v_y = -(w/2) omega`` and the finger ``f_x = v_x - (h/2) omega``,
``f_y = v_y + p_x omega``, contact 0's local velocity ``(a, b) = (v_y - (w/2) omega,
v_x + (h/2) omega) = (-w omega, v_x + (h/2) omega)`` ranges over the line
``g . (a, b) = speed`` with ``g = ((h cos(alpha) + (w/2 - p_x) sin(alpha)) / w, cos(alpha))``
(substitute into ``C v = cos(alpha) f_x + sin(alpha) f_y``). Its least-norm point is
along ``g``, so ``|v_n*| / |v*| = |g_n| / |g|``. Contact 1 likewise (left corner
``v_y = (w/2) omega``, ``a = w omega``): ``g = ((-h cos(alpha) + (w/2 + p_x) sin(alpha)) / w,
cos(alpha))``. Unit block at 0: ``g = (1, 1)`` or ``(-1, 1)``: ``1/sqrt(1+mu^2) - 1/sqrt(2)``.

Engage and stick (eqs. 19-20). Unknowns ``lambda_n0, lambda_n1, lambda_2, f``; sliding
friction ``lambda_t0,1 = -mu_g lambda_n0,1`` (slide direction +1). Newton on the
finger: ``f = -(lambda_t2, lambda_n2)``; force control ``sin(alpha) f_x - cos(alpha)
f_y = P``. Block: ``x: lambda_t0 + lambda_t1 - lambda_t2 = 0``; ``y: lambda_n0 +
lambda_n1 - lambda_n2 - m g = 0``; moment about the centre: ``(w/2)(lambda_n1 -
lambda_n0) + (h/2)(lambda_t0 + lambda_t1 + lambda_t2) - p_x lambda_n2 = 0``. With ``S =
lambda_n0 + lambda_n1``:

* ``S = lambda_n2 + m g``, ``lambda_t2 = -mu_g S``,
* ``lambda_n2 = (P - mu_g m g sin(alpha)) / (cos(alpha) + mu_g sin(alpha))``,
* ``lambda_n0,1 = S/2 -+ (h mu_g S + p_x lambda_n2) / w``,
* finger stick ``(mu_f lambda_n2 - mu_g S) / sqrt(1 + mu_f^2)`` (``S > 0``).

The system of 8 equations in 8 unknowns is nonsingular, so the residual is 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

import jaxscore
from jaxscore.builders import planar_block

DEG = np.pi / 180.0
ALPHAS = np.linspace(-90.0, 90.0, 37) * DEG  # 5 degree steps, includes 0 and +-90
BLOCKS = [
    dict(width=1.0, height=1.0, mass=1.0, mu_ground=0.3, mu_finger=0.8, press_force=10.0, speed=1.0),
    dict(width=1.6, height=0.7, mass=2.5, mu_ground=0.45, mu_finger=1.1, press_force=14.0, speed=0.3),
]


def _block_scores(alpha, p_x, params):
    system, action = planar_block(alpha, p_x, **params)
    return jaxscore.scores(system, action), jaxscore.nominal(system, action)


_batched = jax.jit(jax.vmap(_block_scores, in_axes=(0, 0, None)))


def _evaluate(alpha, p_x, params):
    alpha, p_x = np.broadcast_arrays(np.asarray(alpha, float), np.asarray(p_x, float))
    scores, nominal = _batched(jnp.asarray(alpha), jnp.asarray(p_x), params)
    return jax.tree.map(np.asarray, scores), jax.tree.map(np.asarray, nominal)


def crash_closed_form(alpha):
    return np.sqrt(1.0 - np.sqrt(1.0 - np.cos(alpha) ** 2 / 2.0))


def slide_closed_form(alpha, p_x, width, height, mu_ground, **_):
    c, s = np.cos(alpha), np.sin(alpha)
    cone = 1.0 / np.sqrt(1.0 + mu_ground**2)
    g0 = (height * c + (width / 2 - p_x) * s) / width
    g1 = (-height * c + (width / 2 + p_x) * s) / width
    return cone - np.abs(g0) / np.hypot(g0, c), cone - np.abs(g1) / np.hypot(g1, c)


def forces_closed_form(alpha, p_x, width, height, mass, mu_ground, mu_finger, press_force, gravity=9.81, **_):
    weight = mass * gravity
    finger_normal = (press_force - mu_ground * weight * np.sin(alpha)) / (np.cos(alpha) + mu_ground * np.sin(alpha))
    total = finger_normal + weight
    moment = (height * mu_ground * total + p_x * finger_normal) / width
    left, right = total / 2 - moment, total / 2 + moment
    stick = (mu_finger * finger_normal - mu_ground * total) / np.sqrt(1.0 + mu_finger**2)
    return left, right, finger_normal, -mu_ground * total, stick


@pytest.mark.parametrize("params", BLOCKS, ids=["unit", "wide"])
def test_crash_closed_form_and_shape(params):
    p_x = np.where(np.arange(ALPHAS.size) % 2 == 0, 0.0, 0.2 * params["width"])  # crash ignores p_x
    scores, nominal = _evaluate(ALPHAS, p_x, params)
    np.testing.assert_allclose(scores.crash, crash_closed_form(ALPHAS), atol=1e-10)
    # Fig. 8: maximum at alpha = 0, zero at +-90 degrees.
    assert ALPHAS[np.argmax(scores.crash)] == 0.0
    assert scores.crash[0] <= 1e-6 and scores.crash[-1] <= 1e-6
    interior = np.abs(ALPHAS) < 89 * DEG
    expected_velocity = np.array([1.0, 0, 0, 1.0, 0])[None, :] * params["speed"] / np.cos(ALPHAS[interior])[:, None]
    np.testing.assert_allclose(nominal.velocity[interior], expected_velocity, rtol=1e-9, atol=1e-9)


def test_unit_block_at_zero():
    """Hand values for the unit block, alpha = 0, p_x = 0 (mu_g = 0.3, mu_f = 0.8, P = 10, m g = 9.81)."""
    scores, nominal = _evaluate([0.0], [0.0], BLOCKS[0])
    assert scores.crash[0] == pytest.approx(np.sqrt(1.0 - 1.0 / np.sqrt(2.0)), abs=1e-12)
    ground_slide = 1.0 / np.sqrt(1.0 + 0.3**2) - 1.0 / np.sqrt(2.0)
    np.testing.assert_allclose(scores.slide[0], [ground_slide, ground_slide, 0.0], atol=1e-12)
    # lambda_n2 = P = 10; S = 19.81; lambda_n0,1 = 9.905 -+ 0.3 * 19.81 = 3.962, 15.848.
    np.testing.assert_allclose(scores.engage[0], [9.905 - 5.943, 9.905 + 5.943, 10.0], atol=1e-10)
    np.testing.assert_allclose(scores.stick[0], [0.0, 0.0, (8.0 - 5.943) / np.sqrt(1.64)], atol=1e-10)
    np.testing.assert_array_equal(scores.slide_mask[0], [True, True, False])
    np.testing.assert_array_equal(scores.stick_mask[0], [False, False, True])
    assert nominal.residual[0] <= 1e-10


@pytest.mark.parametrize("params", BLOCKS, ids=["unit", "wide"])
def test_slide_closed_form(params):
    alpha, p_x = np.meshgrid(ALPHAS, np.array([-0.3, 0.0, 0.25]) * params["width"], indexing="ij")
    scores, _ = _evaluate(alpha.ravel(), p_x.ravel(), params)
    left, right = slide_closed_form(alpha.ravel(), p_x.ravel(), **params)
    np.testing.assert_allclose(scores.slide[:, 0], left, atol=1e-9)
    np.testing.assert_allclose(scores.slide[:, 1], right, atol=1e-9)
    # Fig. 8 (finger at the centre): both ground contacts lose their sliding score
    # near +-90 degrees; exactly at +-90 the command pushes straight along the ground
    # normals, and the score is cos(arctan mu) - 1 for every finger position.
    centre = p_x.ravel() == 0.0
    near_vertical = np.abs(alpha.ravel()) >= 85 * DEG
    assert np.all(scores.slide[centre & near_vertical, :2] < 0)
    assert np.all(scores.slide[centre & (np.abs(alpha.ravel()) <= 60 * DEG), :2] > 0)
    vertical = np.isclose(np.abs(alpha.ravel()), 90 * DEG)
    np.testing.assert_allclose(scores.slide[vertical, :2], 1.0 / np.sqrt(1.0 + params["mu_ground"] ** 2) - 1.0, atol=1e-9)


@pytest.mark.parametrize("params", BLOCKS, ids=["unit", "wide"])
def test_forces_closed_form(params):
    alpha, p_x = np.meshgrid(np.linspace(-30, 30, 7) * DEG, np.linspace(-0.5, 0.5, 11) * params["width"], indexing="ij")
    scores, nominal = _evaluate(alpha.ravel(), p_x.ravel(), params)
    left, right, finger_normal, finger_tangent, stick = forces_closed_form(alpha.ravel(), p_x.ravel(), **params)
    np.testing.assert_allclose(scores.engage, np.stack([left, right, finger_normal], axis=1), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(nominal.contact_force[:, 2, 1], finger_tangent, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(scores.stick[:, 2], stick, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(nominal.residual, 0.0, atol=1e-9)
    np.testing.assert_allclose(nominal.force[:, 3:], -nominal.contact_force[:, 2, ::-1], atol=1e-9)


@pytest.mark.parametrize("params", BLOCKS, ids=["unit", "wide"])
def test_engage_versus_finger_position(params):
    """Fig. 9: moving the finger right unloads the left corner, which disengages before the
    finger reaches the right corner; the finger's own scores do not change."""
    width = params["width"]
    p_x = np.linspace(-width / 2, width / 2, 41)
    scores, _ = _evaluate(np.zeros_like(p_x), p_x, params)
    left = scores.engage[:, 0]
    assert np.all(np.diff(left) < 0)
    # Zero crossing where lambda_n0 = 0: p_x* = (w S / 2 - h mu_g S) / lambda_n2 (module docstring).
    weight = params["mass"] * 9.81
    total = params["press_force"] + weight
    expected_crossing = (width * total / 2 - params["height"] * params["mu_ground"] * total) / params["press_force"]
    assert left[0] > 0
    assert (expected_crossing < width / 2) == (params is BLOCKS[0])  # unit block: 0.396 < 0.5
    if expected_crossing < width / 2:  # the paper's block (Fig. 9): crosses before the right corner
        crossing = p_x[np.argmax(left < 0)]
        assert left[-1] < 0 and expected_crossing <= crossing < expected_crossing + width / 40 + 1e-12
    else:  # a wide, heavy block never tips off its left corner
        assert np.all(left > 0)
    np.testing.assert_allclose(scores.engage[:, 2], scores.engage[0, 2], rtol=1e-12)
    np.testing.assert_allclose(scores.stick[:, 2], scores.stick[0, 2], rtol=1e-12)
    assert np.all(np.diff(scores.engage[:, 1]) > 0)


def test_block_matches_reference():
    """The block through the independent reference as well (a mixed grid)."""
    alpha = np.array([-85.0, -40.0, 0.0, 12.0, 60.0, 90.0]) * DEG
    p_x = np.array([0.1, -0.4, 0.0, 0.45, -0.2, 0.3])
    scores, nominal = _evaluate(alpha, p_x, BLOCKS[0])
    for k in range(alpha.size):
        system, action = planar_block(alpha[k], p_x[k])
        ref = reference.scores(system, action)
        ref_nominal = reference.nominal(system, action)
        for field in ("crash", "engage", "stick", "slide"):
            np.testing.assert_allclose(getattr(scores, field)[k], getattr(ref, field), atol=1e-9, err_msg=field)
        np.testing.assert_allclose(nominal.velocity[k], ref_nominal.velocity, rtol=1e-9, atol=1e-9)

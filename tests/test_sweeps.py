"""Sweeps (jaxscore/sweeps.py): a batch equals per-point scoring, broadcast/grid shapes,
the worst-score helper, and the qualitative claims of the paper's Sec. V in the data."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
import reference
from jaxscore import sweeps
from jaxscore.builders import planar_block
from optimize.force import SOLVED

_score_one = jax.jit(jaxscore.scores)


def _assert_scores_close(got, want, atol):
    for name in ("crash", "engage", "stick", "slide", "engage_mask", "stick_mask", "slide_mask"):
        np.testing.assert_allclose(np.asarray(getattr(got, name), float), np.asarray(getattr(want, name), float), rtol=0, atol=atol)


def test_sweep_equals_per_point_scoring():
    """The sweep is a batch, not a different computation: equal to 1e-10 in float64."""
    alpha = jnp.linspace(-1.5, 1.5, 5)[:, None]
    p_x = jnp.linspace(-0.4, 0.4, 3)[None, :]
    out = sweeps.sweep(planar_block, alpha=alpha, p_x=p_x)  # broadcasts to (5, 3)
    assert out.crash.shape == (5, 3) and out.engage.shape == (5, 3, 3)
    assert out.crash.dtype == jnp.float64
    for i in range(5):
        for j in range(3):
            want = _score_one(*planar_block(alpha[i, 0], p_x[0, j]))
            _assert_scores_close(jax.tree_util.tree_map(lambda x, i=i, j=j: x[i, j], out), want, atol=1e-10)


def test_grid_is_outer_product_in_keyword_order():
    alpha = jnp.linspace(-1.0, 1.0, 4)
    p_x = jnp.linspace(-0.3, 0.3, 3)
    g = sweeps.grid(planar_block, p_x=p_x, alpha=alpha, mu_ground=0.4)
    assert g.crash.shape == (3, 4)
    s = sweeps.sweep(planar_block, p_x=p_x[:, None], alpha=alpha[None, :], mu_ground=0.4)
    _assert_scores_close(g, s, atol=0.0)
    # Chunked evaluation (with a padded last chunk) is the same batch.
    chunked = sweeps.grid(planar_block, p_x=p_x, alpha=alpha, mu_ground=0.4, chunk_size=5)
    _assert_scores_close(chunked, g, atol=1e-12)
    with pytest.raises(ValueError, match="'alpha' must be a scalar or 1-D"):
        sweeps.grid(planar_block, alpha=jnp.zeros((2, 2)), p_x=0.0)


def test_worst_names_the_smallest_applicable_score():
    s = jaxscore.Scores(
        crash=jnp.array([0.5, 0.1, 0.5]),
        engage=jnp.array([[2.0, -1.0], [2.0, 3.0], [2.0, 3.0]]),
        stick=jnp.array([[0.0, 0.0], [0.0, 0.0], [0.0, -9.0]]),  # contact 1 sticks; contact 0's 0 is masked
        slide=jnp.array([[0.3, 0.0], [0.3, 0.0], [0.3, 0.0]]),
        engage_mask=jnp.ones((3, 2), bool),
        stick_mask=jnp.array([[False, True]] * 3),
        slide_mask=jnp.array([[True, False]] * 3),
    )
    w = sweeps.worst(s)
    np.testing.assert_allclose(np.asarray(w.value), [-1.0, 0.0, -9.0])
    assert [sweeps.KINDS[k] for k in np.asarray(w.kind)] == ["engage", "stick", "stick"]
    assert np.asarray(w.contact).tolist() == [1, 1, 1]
    w_crash = sweeps.worst(jax.tree_util.tree_map(lambda x: x[1], dataclasses.replace(s, stick=s.stick + 1.0)))
    assert sweeps.KINDS[int(w_crash.kind)] == "crash" and int(w_crash.contact) == -1


# --- the paper's claims (Sec. V) in the data ---------------------------------------------


@pytest.fixture(scope="module")
def setting_one():
    return sweeps.setting_one(points=61)


@pytest.fixture(scope="module")
def setting_two():
    return sweeps.setting_two(points=41)


def test_setting_one_crash_max_at_zero_and_zero_at_ninety(setting_one):
    alpha = setting_one.params["alpha_deg"]
    crash = setting_one.scores.crash
    assert alpha[np.argmax(crash)] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(crash[[0, -1]], 0.0, atol=1e-9)
    assert np.all(crash[1:-1] > 0)


def test_setting_one_ground_slide_negative_at_ninety(setting_one):
    slide = setting_one.scores.slide
    assert np.all(slide[[0, -1], :2] < 0)
    # ... and positive at alpha = 0 (both corners keep sliding when pushing straight).
    assert np.all(slide[len(slide) // 2, :2] > 0)


def test_setting_one_force_command_meets_its_constraints(setting_one):
    """Feasible wherever the QP says so, and its forces keep the constraints there.

    For the block every alpha is feasible (pressing harder always helps), so the QP
    must say so everywhere; its infeasible verdicts (a force budget too small, the
    finger off the block) are tested on the same block in tests/test_force.py."""
    status = setting_one.extra["force_status"]
    feasible = setting_one.extra["force_feasible"]
    assert np.all(feasible == (status == SOLVED))
    assert np.all(feasible)
    engage = setting_one.scores.engage[feasible]
    stick = setting_one.scores.stick[feasible]
    assert np.all(engage >= 1.0 - 1e-7)  # min_normal_force = 1 N
    assert np.all(stick[:, 2] >= -1e-7)  # finger in its friction cone
    # Independent check at one point: the numpy reference's forces for that command.
    k = 20
    system, action = planar_block(np.radians(setting_one.params["alpha_deg"][k]), 0.0)
    s, a = reference._as_numpy(system, action)
    forces = reference.nominal_forces(s, dict(a, b_D=np.array([setting_one.extra["b_D_0"][k]])))[0]
    np.testing.assert_allclose(setting_one.scores.engage[k], forces[:, 0], atol=1e-8)


def test_setting_two_left_corner_disengages_before_right_corner(setting_two):
    p_x = setting_two.params["p_x_m"]
    left = setting_two.scores.engage[:, 0]
    assert left[0] > 0 and left[-1] < 0
    first_negative = p_x[np.argmax(left < 0)]
    assert first_negative < 0.5
    assert np.all(np.diff(left) < 0)  # falls steadily as the finger moves right


def test_setting_two_finger_scores_constant(setting_two):
    finger_engage = setting_two.scores.engage[:, 2]
    finger_stick = setting_two.scores.stick[:, 2]
    np.testing.assert_allclose(finger_engage, finger_engage[0], atol=1e-9)
    np.testing.assert_allclose(finger_stick, finger_stick[0], atol=1e-9)
    np.testing.assert_allclose(finger_engage[0], 10.0, atol=1e-9)  # the 10 N press


def test_tables_have_every_column():
    table = sweeps.setting_two(points=5)
    columns = table.columns()
    assert list(columns)[:2] == ["p_x_m", "crash"]
    for name in ("engage_left", "engage_right", "engage_finger", "stick_finger", "slide_left", "slide_right", "worst", "worst_kind"):
        assert name in columns and len(columns[name]) == 5
    assert "stick_left" not in columns  # never applies: sliding contact

"""The planar tilt example's builder (optimize/_trajectory_tilt.py): physics checks
that need no optimizer (the notebooks run the refinements)."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxscore
from jaxscore._nominal import natural_constraint
from optimize._trajectory_tilt import SIZE, SPEED, planar_tilt, tilt_example, tilt_heuristic


def test_tilt_heuristic_realizes_the_rotation_and_is_feasible():
    example = tilt_example(4)
    finger = example.theta[:, 0]

    def check(phi, f):
        system = planar_tilt(phi, f)
        action = tilt_heuristic(phi, f)
        # The unique motion the command allows: N v = 0, C v = b_C.
        stacked = jnp.concatenate([natural_constraint(system), action.C])
        rhs = jnp.concatenate([jnp.zeros(stacked.shape[0] - 1), action.b_C])
        velocity = jnp.linalg.lstsq(stacked, rhs)[0]
        return velocity, jnp.linalg.matrix_rank(stacked), jaxscore.scores(system, action)

    velocity, rank, scores = jax.jit(jax.vmap(check))(example.context, finger)
    assert np.all(rank == 5)  # exactly one motion
    np.testing.assert_allclose(velocity[:, 2], -SPEED, atol=1e-12)  # lifting rotation
    # The centre moves as a point of the block rotating about the pivot (origin).
    for t, phi in enumerate(np.asarray(example.context)):
        c, s = np.cos(phi), np.sin(phi)
        centre = np.array([[c, s], [-s, c]]) @ np.array([-SIZE / 2, SIZE / 2])
        np.testing.assert_allclose(velocity[t, :2], -SPEED * np.array([-centre[1], centre[0]]), atol=1e-12)
    assert np.all(scores.crash > 0) and np.all(scores.engage > 0) and np.all(scores.stick > 0)


def test_tilt_finger_stick_margin_shrinks_away_from_the_pivot():
    # Gravity's torque about the pivot must be balanced through the finger's
    # friction: the farther out the finger, the less margin (what the plan trades).
    near, far = (jaxscore.scores(planar_tilt(0.0, f), tilt_heuristic(jnp.asarray(0.0), jnp.asarray(f))).stick[1] for f in (0.15, 0.5))
    assert float(near) > float(far)

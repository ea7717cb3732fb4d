"""validate_system / validate_action: every bad input names its field and what was expected."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxscore._validate import validate_action, validate_system
from jaxscore.builders import planar_block


@pytest.fixture(scope="module")
def block():
    return planar_block(alpha=0.0, p_x=0.0)


def stacked(tree, batch: int):
    return jax.tree.map(lambda leaf: jnp.stack([leaf] * batch), tree)


def test_valid_single_and_batched_pass(block):
    system, action = block
    validate_system(system)
    validate_action(system, action)
    validate_system(stacked(system, 4))
    validate_action(stacked(system, 4), stacked(action, 4))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: dict(jacobian=s.jacobian[:, :, :4]), r"system.external_force: expected shape (4,) (n,), got (5,)"),
        (lambda s: dict(jacobian=s.jacobian[0]), r"system.jacobian: expected shape (l, d, n)"),
        (lambda s: dict(jacobian=jnp.zeros((3, 4, 5))), r"system.jacobian: expected d = 2 (planar) or 3 (spatial)"),
        (lambda s: dict(mu=s.mu[:2]), r"system.mu: expected shape (3,) (l,), got (2,)"),
        (lambda s: dict(slide_direction=jnp.ones((3, 2))), r"system.slide_direction: expected shape (3, 1) (l, d-1), got (3, 2)"),
        (lambda s: dict(sliding=s.sliding.astype(jnp.int32)), r"system.sliding: expected dtype bool, got int32"),
        (lambda s: dict(mu=s.mu.astype(jnp.float32)), r"system.mu: expected dtype float64, got float32"),
        (lambda s: dict(n_actuated=6), r"system.n_actuated: expected 0 <= n_actuated <= n = 5, got 6"),
        (lambda s: dict(n_actuated=-1), r"system.n_actuated: expected 0 <= n_actuated <= n = 5, got -1"),
        (lambda s: dict(n_actuated=2.0), r"system.n_actuated: expected an integer, got 2.0"),
        (lambda s: dict(mu=s.mu.at[1].set(-0.3)), r"system.mu[1]: expected >= 0, got -0.3"),
        (lambda s: dict(mu=s.mu.at[2].set(jnp.nan)), r"system.mu[2]: expected a finite number, got nan"),
        (lambda s: dict(jacobian=s.jacobian.at[2, 1, 4].set(jnp.inf)), r"system.jacobian[2, 1, 4]: expected a finite number, got inf"),
        (lambda s: dict(external_force=s.external_force.at[1].set(-jnp.inf)), r"system.external_force[1]: expected a finite number"),
        (lambda s: dict(slide_direction=s.slide_direction.at[0, 0].set(0.9)), r"system.slide_direction[0]: expected a unit vector"),
    ],
)
def test_bad_system_names_field(block, change, message):
    system, _ = block
    bad = dataclasses.replace(system, **change(system))
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_system(bad)


def test_direction_checked_only_where_used(block):
    system, _ = block
    # Contact 2 sticks: its slide direction is unused, so any finite value passes...
    validate_system(dataclasses.replace(system, slide_direction=system.slide_direction.at[2, 0].set(3.0)))
    # ... and so does a padding contact's (active False), even if it is marked sliding.
    padded = dataclasses.replace(system, slide_direction=system.slide_direction.at[0, 0].set(0.0), active=system.active.at[0].set(False))
    validate_system(padded)
    # A sign flip is still unit.
    validate_system(dataclasses.replace(system, slide_direction=-system.slide_direction))


def test_batched_errors_name_the_instance(block):
    system, action = block
    batch = stacked(system, 5)
    bad = dataclasses.replace(batch, mu=batch.mu.at[3, 1].set(-1.0))
    with pytest.raises(ValueError, match=re.escape("systems[3].mu[1]: expected >= 0, got -1.0")):
        validate_system(bad, "systems")
    bad = dataclasses.replace(batch, mu=batch.mu[:, :2])
    with pytest.raises(ValueError, match=re.escape("systems.mu: expected shape (5, 3) (B, l), got (5, 2)")):
        validate_system(bad, "systems")
    actions = stacked(action, 5)
    bad_action = dataclasses.replace(actions, D=actions.D.at[4, 0, 1].set(0.5))
    with pytest.raises(ValueError, match=re.escape("actions[4].D[0, 1]: acts on unactuated coordinate 1")):
        validate_action(batch, bad_action, "actions")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: dict(C=a.C.at[0, 2].set(0.1)), "action.C[0, 2]: acts on unactuated coordinate 2 (the first n - n_a = 3 columns must be 0), got 0.1"),
        (lambda a: dict(D=a.D.at[0, 0].set(-1.0)), "action.D[0, 0]: acts on unactuated coordinate 0"),
        (lambda a: dict(C=jnp.zeros((0, 5)), b_C=jnp.zeros(0)), "action: expected n_av + n_af = n_a = 2 rows of C and D together, got 0 + 1 = 1"),
        (lambda a: dict(C=jnp.concatenate([a.C, a.C]), b_C=jnp.ones(2)), "got 2 + 1 = 3"),
        (lambda a: dict(C=a.C[:, :4]), "action.C: expected shape (1, 5) (n_av, n), got (1, 4)"),
        (lambda a: dict(C=a.C[0]), "action.C: expected shape (n_av, n) with n = 5, got (5,)"),
        (lambda a: dict(b_C=jnp.ones(2)), "action.b_C: expected shape (1,) (n_av,), got (2,)"),
        (lambda a: dict(b_D=jnp.ones(())), "action.b_D: expected shape (1,) (n_af,), got ()"),
        (lambda a: dict(b_D=a.b_D.at[0].set(jnp.nan)), "action.b_D[0]: expected a finite number, got nan"),
        (lambda a: dict(b_C=a.b_C.astype(jnp.float32)), "action.b_C: expected dtype float64 (that of system.jacobian), got float32"),
    ],
)
def test_bad_action_names_field(block, change, message):
    system, action = block
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_action(system, dataclasses.replace(action, **change(action)))


def test_empty_C_or_D_allowed(block):
    system, action = block
    unit = jnp.eye(5)
    validate_action(system, dataclasses.replace(action, C=unit[3:5], b_C=jnp.ones(2), D=jnp.zeros((0, 5)), b_D=jnp.zeros(0)))
    validate_action(system, dataclasses.replace(action, C=jnp.zeros((0, 5)), b_C=jnp.zeros(0), D=unit[3:5], b_D=jnp.ones(2)))


def test_traced_input_is_a_clear_error(block):
    system, _ = block
    with pytest.raises(TypeError, match="system.jacobian: validation needs concrete arrays"):
        jax.jit(lambda s: validate_system(s))(system)


def test_numpy_leaves_accepted(block):
    system, action = jax.tree.map(np.asarray, block)
    validate_system(system)
    validate_action(system, action)

"""Contact systems from MuJoCo scenes (jaxscore.mjx) against independent references.

References: MuJoCo's C library (``mj_kinematics``, ``mj_integratePos``,
``mj_forward``'s elliptic-cone ``efc_J``), finite differences, numpy/scipy from the
paper's equations, and the analytic planar block (``jaxscore.builders.planar_block``).

Each jitted MJX pipeline costs seconds to compile, so the functions are built once
per module (fixtures) and batched with ``jax.vmap``.
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.linalg

import jaxscore
import jaxscore.mjx as jmjx
from jaxscore._mjx_spec import resolve_actuated, resolve_modes, resolve_plane
from jaxscore._nominal import natural_constraint_mask

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
PLANAR = str(EXAMPLES / "planar_block.xml")
BOX = str(EXAMPLES / "box_on_table.xml")
TILT = str(EXAMPLES / "tilt_block.xml")

BOX_ACTUATED = ["finger_z", "finger_x", "finger_y"]  # deliberately not MuJoCo's order
BOX_MODES = {"table": "slide"}


def geom_id(mj_model: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)


def qvel_columns(scene: jmjx.SceneSystem) -> np.ndarray:
    """The scene's Jacobians with columns back in MuJoCo's qvel order."""
    return np.asarray(scene.to_qvel(scene.system.jacobian))


# --------------------------------------------------------------------------- scene (b)


@pytest.fixture(scope="module")
def box():
    mj_model, model = jmjx.load_model(BOX)

    def build(qpos):
        return jmjx.contact_system_at(model, qpos, BOX_ACTUATED, BOX_MODES, slide_velocity=box_slide_velocity())

    return mj_model, model, jax.jit(build)


def box_slide_velocity() -> jax.Array:
    return jnp.zeros(9).at[0].set(0.1).at[7].set(0.1)  # box and finger move along +x


def box_qpos(mj_model: mujoco.MjModel, yaw: float = 0.3, finger=(0.05, -0.03)) -> np.ndarray:
    """Box turned about z (so body and world frames differ), finger off-centre."""
    qpos = mj_model.qpos0.copy()
    qpos[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    qpos[7:9] = finger
    return qpos


def box_action(dtype=jnp.float64) -> jaxscore.Action:
    """System coords: box (6), then finger z, x, y (BOX_ACTUATED). Velocity +x at 0.1 m/s;
    force: press 10 N down (f_z = -10), zero along y."""
    e = lambda k: jnp.zeros(9, dtype).at[k].set(1.0)  # noqa: E731
    return jaxscore.Action(
        C=jnp.stack([e(7)]),
        b_C=jnp.array([0.1], dtype),
        D=jnp.stack([e(6), e(8)]),
        b_D=jnp.array([-10.0, 0.0], dtype),
    )


def material_point(mj_model, qpos, body, point_local):
    data = mujoco.MjData(mj_model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(mj_model, data)
    return data.xpos[body] + data.xmat[body].reshape(3, 3) @ point_local


def fd_point_jacobian(mj_model, qpos, body, point, step=1e-6):
    """Central differences of a material point of ``body`` (at world ``point`` at
    ``qpos``) along each qvel direction, moved with ``mj_integratePos``."""
    data = mujoco.MjData(mj_model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(mj_model, data)
    local = data.xmat[body].reshape(3, 3).T @ (point - data.xpos[body])
    columns = []
    for k in range(mj_model.nv):
        moved = []
        for sign in (1.0, -1.0):
            q = qpos.copy()
            mujoco.mj_integratePos(mj_model, q, sign * step * np.eye(mj_model.nv)[k], 1.0)
            moved.append(material_point(mj_model, q, body, local))
        columns.append((moved[0] - moved[1]) / (2 * step))
    return np.stack(columns, axis=1)  # (3, nv)


def test_box_jacobians_equal_finite_differences_of_contact_points(box):
    mj_model, _, build = box
    qpos = box_qpos(mj_model)
    scene = build(jnp.asarray(qpos))
    jacobian = qvel_columns(scene)
    active = np.flatnonzero(np.asarray(scene.system.active))
    assert active.size == 5  # four corners and the finger
    for slot in active:
        geom1, geom2 = np.asarray(scene.geom[slot])
        body_a, body_b = mj_model.geom_bodyid[geom1], mj_model.geom_bodyid[geom2]
        point = np.asarray(scene.position[slot])
        relative = fd_point_jacobian(mj_model, qpos, body_b, point) - fd_point_jacobian(mj_model, qpos, body_a, point)
        expected = np.asarray(scene.frame[slot]) @ relative
        np.testing.assert_allclose(jacobian[slot], expected, atol=1e-8)


def test_box_jacobians_equal_elliptic_efc_rows_of_mujoco(box):
    mj_model, _, build = box
    qpos = box_qpos(mj_model, yaw=-0.7, finger=(-0.08, 0.04))
    scene = build(jnp.asarray(qpos))
    jacobian = qvel_columns(scene)
    data = mujoco.MjData(mj_model)
    data.qpos[:] = qpos
    mujoco.mj_forward(mj_model, data)
    assert mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    efc_jacobian = data.efc_J.reshape(data.nefc, mj_model.nv)
    active = np.flatnonzero(np.asarray(scene.system.active))
    assert data.ncon == active.size
    for k in range(data.ncon):
        contact = data.contact[k]
        candidates = [
            s for s in active
            if tuple(np.asarray(scene.geom[s])) == tuple(contact.geom)
            and np.linalg.norm(np.asarray(scene.position[s]) - contact.pos) < 1e-9
        ]
        assert len(candidates) == 1
        slot = candidates[0]
        np.testing.assert_allclose(np.asarray(scene.frame[slot]), contact.frame.reshape(3, 3), atol=1e-12)
        rows = efc_jacobian[contact.efc_address : contact.efc_address + 3]
        np.testing.assert_allclose(jacobian[slot], rows, atol=1e-12)
        assert float(scene.system.mu[slot]) == pytest.approx(contact.friction[0], abs=1e-15)


def test_box_external_force_is_gravity_and_modes_and_slide_direction(box):
    mj_model, _, build = box
    scene = build(jnp.asarray(box_qpos(mj_model)))
    system = scene.system
    assert scene.dof_order == (0, 1, 2, 3, 4, 5, 8, 6, 7)
    assert system.n_actuated == 3
    box_mass = mj_model.body_mass[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, "box")]
    expected = np.zeros(9)
    expected[2] = -box_mass * 9.81  # the finger is gravity-compensated
    np.testing.assert_allclose(np.asarray(system.external_force), expected, atol=1e-12)
    table = geom_id(mj_model, "table")
    on_table = np.asarray(scene.geom[:, 0]) == table
    np.testing.assert_array_equal(np.asarray(system.sliding), on_table)
    # Frame tangents for an upward normal are (+y, -x): sliding along +x is (0, -1).
    slides = np.flatnonzero(on_table & np.asarray(system.active))
    np.testing.assert_allclose(np.asarray(system.slide_direction)[slides], np.tile([0.0, -1.0], (slides.size, 1)), atol=1e-12)


def reference_crash(system: jaxscore.ContactSystem, action: jaxscore.Action) -> float:
    """eq. (16)-(18) with an explicit orthonormal basis of Row(N) (scipy), numpy SVD."""
    mask = np.asarray(natural_constraint_mask(system))
    rows = np.asarray(system.jacobian)[mask]
    basis = scipy.linalg.orth(rows.T).T
    stacked = np.concatenate([np.asarray(action.C), basis], axis=0)
    sigma = np.linalg.svd(stacked, compute_uv=False)
    return float(sigma[stacked.shape[0] - 1]) if stacked.shape[0] <= system.n else 0.0


def test_box_face_contact_is_redundant_and_crash_uses_row_space(box):
    mj_model, _, build = box
    system = build(jnp.asarray(box_qpos(mj_model))).system
    mask = np.asarray(natural_constraint_mask(system))
    rows = np.asarray(system.jacobian)[mask]
    assert rows.shape[0] == 4 + 3  # four sliding normals, a sticking finger
    assert np.linalg.matrix_rank(rows) == 6 < rows.shape[0]  # the four normals span 3
    action = box_action()
    scores = jax.jit(jaxscore.scores)(system, action)
    crash = float(scores.crash)
    assert crash > 0.05
    assert crash == pytest.approx(reference_crash(system, action), abs=1e-10)
    for field in ("crash", "engage", "stick", "slide"):
        assert np.all(np.isfinite(np.asarray(getattr(scores, field))))
    # Pressing down and pushing +x: every engaged contact pushes, the finger sticks.
    assert np.all(np.asarray(scores.engage)[np.asarray(scores.engage_mask)] > 0)
    assert np.all(np.asarray(scores.stick)[np.asarray(scores.stick_mask)] > 0)


def box_objective(system: jaxscore.ContactSystem) -> jax.Array:
    scores = jaxscore.scores(system, box_action(system.jacobian.dtype))
    return scores.crash + jnp.sum(scores.engage) + jnp.sum(scores.stick) + jnp.sum(scores.slide)


def test_box_score_derivatives_in_qpos_match_finite_differences(box):
    mj_model, model, build = box

    def objective(qpos):
        return box_objective(
            jmjx.contact_system_at(model, qpos, BOX_ACTUATED, BOX_MODES, slide_velocity=box_slide_velocity()).system
        )

    qpos = box_qpos(mj_model)
    coordinates = [0, 1, 2, 7, 8]  # box x, y, z; finger x, y
    # Forward mode (one jvp per qpos direction) compiles far faster than reverse
    # mode through MJX's collision code; both are the same derivative.
    tangents = jnp.asarray(np.eye(mj_model.nq)[coordinates])
    derivative = jax.jit(jax.vmap(lambda t: jax.jvp(objective, (jnp.asarray(qpos),), (t,))[1]))(tangents)
    derivative = np.asarray(derivative)
    assert np.all(np.isfinite(derivative))
    step = 1e-6
    directions = np.eye(mj_model.nq)[coordinates] * step
    batch = jnp.asarray(np.concatenate([qpos[None, :] + directions, qpos[None, :] - directions]))
    values = np.asarray(jax.jit(jax.vmap(box_objective))(jax.vmap(build)(batch).system))
    finite_difference = (values[: len(coordinates)] - values[len(coordinates) :]) / (2 * step)
    np.testing.assert_allclose(derivative, finite_difference, rtol=1e-5, atol=1e-6)
    # Where the finger presses matters: the finger-x derivative is not zero.
    assert abs(float(derivative[3])) > 1e-3


def test_vmap_over_qpos_equals_single_builds(box):
    mj_model, _, build = box
    count = 10  # the batch size of the finite-difference test: its compilation is reused
    fingers = np.stack([np.linspace(-0.1, 0.1, count), np.linspace(0.05, -0.05, count)], axis=1)
    qpos = np.stack([box_qpos(mj_model, yaw=0.1 * i, finger=fingers[i]) for i in range(count)])
    batched = jax.vmap(build)(jnp.asarray(qpos))
    assert batched.system.jacobian.shape == (count, 6, 3, 9)
    for i in (0, 4, count - 1):
        single = build(jnp.asarray(qpos[i]))
        for leaf_batch, leaf_single in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
            np.testing.assert_allclose(np.asarray(leaf_batch[i]), np.asarray(leaf_single), atol=1e-12)


def test_from_forward_data_with_velocity_equals_qpos_build(box):
    """``contact_system`` on (a batch of) ``mjx.forward`` data: the same system as
    from ``qpos`` alone; ``F`` drops the Coriolis terms ``qvel`` brings."""
    mj_model, model, build = box
    mjx = jmjx.mjx

    def forward_and_build(qpos, qvel):
        # MJX itself needs JAX's standard promotion rules (this suite runs strict).
        with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
            data = mjx.forward(model, mjx.make_data(model).replace(qpos=qpos, qvel=qvel))
        return jmjx.contact_system(model, data, BOX_ACTUATED, BOX_MODES, slide_velocity=box_slide_velocity()), data.qfrc_bias

    qpos = np.stack([box_qpos(mj_model), box_qpos(mj_model, yaw=-0.4, finger=(0.1, 0.02))])
    qvel = np.random.default_rng(0).normal(size=(2, mj_model.nv))
    scenes, bias = jax.jit(jax.vmap(forward_and_build))(jnp.asarray(qpos), jnp.asarray(qvel))
    gravity_only = -np.asarray(scenes.system.external_force[0][np.argsort(scenes.dof_order)])
    assert np.max(np.abs(np.asarray(bias[0]) - gravity_only)) > 1e-3  # qvel made Coriolis terms
    for i in range(2):
        single = build(jnp.asarray(qpos[i]))
        for leaf_batch, leaf_single in zip(jax.tree_util.tree_leaves(scenes), jax.tree_util.tree_leaves(single)):
            np.testing.assert_allclose(np.asarray(leaf_batch[i]), np.asarray(leaf_single), atol=1e-10)


# --------------------------------------------------------------------------- scene (a)

# Builder (x, y, omega) = MuJoCo (x, z, -qvel[block_rot]): the hinge turns about +y,
# which is clockwise in the builder's x-y view. This coordinate change is orthogonal
# and leaves the finger's coordinates alone, so the same Action and all scores carry over.
BUILDER_FROM_MUJOCO = np.diag([1.0, 1.0, -1.0, 1.0, 1.0])
BUILDER_CONTACTS = ("left_corner", "right_corner", "fingertip")  # builder's contact order


@pytest.fixture(scope="module")
def planar():
    mj_model, model = jmjx.load_model(PLANAR)

    def build_and_score(p_x, alpha):
        qpos = jnp.zeros(5).at[3].set(p_x)
        # Actuated mixes a joint name and a dof index (as the CLI passes them).
        scene = jmjx.contact_system_at(model, qpos, ["finger_x", "4"], {"floor": "slide"})
        _, action = jaxscore.builders.planar_block(alpha, p_x)
        return scene, jaxscore.scores(scene.system, action)

    return mj_model, jax.jit(jax.vmap(build_and_score))


def test_planar_scene_equals_analytic_block(planar):
    mj_model, build_and_score = planar
    p_x = jnp.linspace(-0.45, 0.45, 7)
    alpha = jnp.linspace(-0.6, 0.6, 7)
    scenes, scores = build_and_score(p_x, alpha)
    assert scenes.system.jacobian.shape == (7, 3, 2, 5)  # d = 2: the x-z plane was detected
    assert scenes.dof_order == (0, 1, 2, 3, 4)
    order = [int(np.flatnonzero(np.asarray(scenes.geom[0, :, 0]) == geom_id(mj_model, name))[0])
             if name == "fingertip" else
             int(np.flatnonzero(np.asarray(scenes.geom[0, :, 1]) == geom_id(mj_model, name))[0])
             for name in BUILDER_CONTACTS]
    for i in range(7):
        system, action = jaxscore.builders.planar_block(alpha[i], p_x[i])
        mine = jax.tree_util.tree_map(lambda x: x[i], scenes.system)
        assert bool(jnp.all(mine.active))
        np.testing.assert_allclose(np.asarray(mine.jacobian)[order] @ BUILDER_FROM_MUJOCO, system.jacobian, atol=1e-6)
        np.testing.assert_allclose(BUILDER_FROM_MUJOCO @ np.asarray(mine.external_force), system.external_force, atol=1e-9)
        np.testing.assert_allclose(np.asarray(mine.mu)[order], system.mu, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(mine.sliding)[order], system.sliding)
        np.testing.assert_allclose(np.asarray(mine.slide_direction)[order][np.asarray(system.sliding)], 1.0)
        expected = jaxscore.scores(system, action)
        mine_scores = jax.tree_util.tree_map(lambda x: x[i], scores)
        assert float(mine_scores.crash) == pytest.approx(float(expected.crash), abs=1e-6)
        for field in ("engage", "stick", "slide", "engage_mask", "stick_mask", "slide_mask"):
            np.testing.assert_allclose(
                np.asarray(getattr(mine_scores, field))[order], np.asarray(getattr(expected, field)), atol=1e-6
            )


# --------------------------------------------------------------------------- scene (c)


def test_tilt_scene_has_an_inactive_slot_and_padding_changes_no_score():
    scene = jmjx.from_mjcf(TILT, ["finger_x", "finger_z"], {})
    mj_model = mujoco.MjModel.from_xml_path(TILT)
    assert scene.system.jacobian.shape == (2, 2, 5)  # left edge is in the air: dropped
    names = [mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in np.asarray(scene.geom[:, 1])]
    assert names == ["pivot", "block_box"]
    system = scene.system
    # Gravity about the pivot: torque m g r_x about +y, r_x the centre's lever arm.
    tilt = np.radians(20.0)
    lever = -0.5 * np.cos(tilt) + 0.49 * np.sin(tilt)
    np.testing.assert_allclose(np.asarray(system.external_force), [0, -9.81, 9.81 * lever, 0, 0], atol=1e-9)
    # Tilt further: velocity along the finger's push, force into the top face.
    normal = np.asarray(scene.frame[1, 0])  # from the finger into the block
    along = np.array([normal[2], -normal[0]])  # in-plane, perpendicular to the normal
    e = lambda row: jnp.asarray(np.concatenate([np.zeros(3), row]))  # noqa: E731
    action = jaxscore.Action(
        C=e(along)[None], b_C=jnp.array([0.1]), D=e(normal[[0, 2]])[None], b_D=jnp.array([5.0])
    )
    # The same system with a padding slot (a copy of contact 0, switched off).
    padded = dataclasses.replace(
        system,
        jacobian=jnp.concatenate([system.jacobian, system.jacobian[:1]]),
        sliding=jnp.concatenate([system.sliding, system.sliding[:1]]),
        mu=jnp.concatenate([system.mu, system.mu[:1]]),
        slide_direction=jnp.concatenate([system.slide_direction, system.slide_direction[:1]]),
        active=jnp.array([True, True, False]),
    )
    score = jax.jit(jaxscore.scores)
    compact, with_padding = score(system, action), score(padded, action)
    assert float(compact.crash) == pytest.approx(float(with_padding.crash), abs=1e-12)
    np.testing.assert_allclose(np.asarray(with_padding.engage)[:2], np.asarray(compact.engage), atol=1e-12)
    assert float(with_padding.engage[2]) == 0.0
    assert np.all(np.isfinite(np.asarray(compact.stick)))


# --------------------------------------------------------------------------- errors and statics


def one_line(error: pytest.ExceptionInfo) -> str:
    message = str(error.value)
    assert "\n" not in message
    return message


def test_actuated_joint_names_and_indices_give_the_permutation():
    mj_model, model = jmjx.load_model(BOX)
    assert resolve_actuated(model, ["box_free"]) == ((6, 7, 8, 0, 1, 2, 3, 4, 5), 6)
    assert resolve_actuated(model, ["8", 6]) == ((0, 1, 2, 3, 4, 5, 7, 8, 6), 2)
    assert resolve_actuated(model, []) == (tuple(range(9)), 0)


@pytest.mark.parametrize(
    ("actuated", "modes", "default_mode", "needle"),
    [
        (["finger_q"], {}, "stick", "no joint named 'finger_q'"),
        (["9"], {}, "stick", "dof index 9 out of range [0, 9)"),
        ([-1], {}, "stick", "dof index -1 out of range"),
        (["finger_x", "6"], {}, "stick", "dof 6 given twice"),
        ([], {"tabel": "slide"}, "stick", "no geom or body named 'tabel'"),
        ([], {"table": "roll"}, "stick", "modes['table']: expected 'stick' or 'slide'"),
        ([], {}, "glide", "default_mode"),
        ([], {"table": "slide", "box_geom": "stick"}, "stick", "both 'stick' and 'slide'"),
    ],
)
def test_bad_names_raise_one_line_value_errors(actuated, modes, default_mode, needle):
    with pytest.raises(ValueError) as error:
        jmjx.system_from_mjcf(BOX, actuated, modes, default_mode)
    assert needle in one_line(error)


def test_geom_keys_beat_body_keys():
    _, model = jmjx.load_model(BOX)
    geom_mode, body_mode, default = resolve_modes(model, {"box": "stick", "table": "slide"}, "stick")
    assert geom_mode[0] == 1 and body_mode[1] == 0 and not default


def test_plane_detection():
    _, planar = jmjx.load_model(PLANAR)
    _, spatial = jmjx.load_model(BOX)
    _, tilted = jmjx.load_model(TILT)
    assert resolve_plane(planar, "auto") == (0.0, -1.0, 0.0)
    assert resolve_plane(tilted, "auto") == (0.0, -1.0, 0.0)
    assert resolve_plane(spatial, "auto") is None
    assert resolve_plane(spatial, "xy") == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError) as error:
        resolve_plane(spatial, "xw")
    assert "plane" in one_line(error)


def test_file_qpos_and_contact_errors(tmp_path):
    with pytest.raises(ValueError) as error:
        jmjx.system_from_mjcf(str(tmp_path / "missing.xml"), [], {})
    assert "no such file" in one_line(error)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><geom type='nonsense'/></worldbody></mujoco>")
    with pytest.raises(ValueError) as error:
        jmjx.system_from_mjcf(str(broken), [], {})
    assert "cannot load" in one_line(error)
    with pytest.raises(ValueError) as error:
        jmjx.system_from_mjcf(PLANAR, ["finger_x"], {}, qpos=[0.0, 0.0])
    assert "qpos: expected 5 values" in one_line(error)
    no_pairs = tmp_path / "no_pairs.xml"
    no_pairs.write_text(
        "<mujoco><worldbody><geom type='plane' size='1 1 .1' contype='0' conaffinity='0'/>"
        "<body><freejoint/><geom type='sphere' size='.1' contype='0' conaffinity='0'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError) as error:
        jmjx.system_from_mjcf(str(no_pairs), [], {})
    assert "no pair of geoms can collide" in one_line(error)


def test_no_active_contact_is_a_one_line_error(tmp_path):
    floating = tmp_path / "floating.xml"
    floating.write_text(
        "<mujoco><worldbody><geom name='floor' type='plane' size='1 1 .1'/>"
        "<body name='ball' pos='0 0 1'><freejoint/><geom type='sphere' size='.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError) as error:
        jmjx.system_from_mjcf(str(floating), [], {"floor": "slide"})
    assert "no active contact" in one_line(error)


def test_slide_velocity_shape_and_traced_model_errors():
    _, model = jmjx.load_model(PLANAR)
    with pytest.raises(ValueError) as error:
        jmjx.contact_system_at(model, jnp.zeros(5), ["finger_x"], slide_velocity=jnp.zeros(3))
    assert "slide_velocity: expected shape (5,)" in one_line(error)
    # A traced model has no concrete joint axes to detect a plane from.
    traced = jax.jit(lambda m, q: jmjx.contact_system_at(m, q, ["finger_x"]).system)
    with pytest.raises(ValueError) as error:
        traced(model, jnp.zeros(5))
    assert "plane='auto' needs a concrete model" in one_line(error)

"""JSON / NPZ interchange: round trips, the committed examples, field-named errors."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxscore import io
from jaxscore._types import Action, ContactSystem
from jaxscore.builders import planar_block

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
JSON_EXAMPLES = ["planar_block.json", "spatial_box.json", "systems.json"]


def _generator():
    spec = importlib.util.spec_from_file_location("make_examples", EXAMPLES / "make_examples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def assert_trees_equal(a, b, atol=0.0):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_allclose(x, y, rtol=0.0, atol=atol)


def as_list(value):
    return value if isinstance(value, list) else [value]


@pytest.mark.parametrize("name", JSON_EXAMPLES)
def test_json_examples_round_trip(name, tmp_path):
    loaded = io.load_json(EXAMPLES / name)
    io.save_json(tmp_path / name, loaded)
    assert_trees_equal(io.load_json(tmp_path / name), loaded)
    # The committed files are exactly what the writer produces (canonical form).
    assert (tmp_path / name).read_text() == (EXAMPLES / name).read_text()


def test_examples_are_what_the_generator_builds():
    generator = _generator()
    # jit: the builders run op by op otherwise, which is slow on a busy CPU; compiled
    # code may round differently in the last bit, hence the tolerance.
    close = dict(atol=1e-14)
    assert_trees_equal(io.load_json(EXAMPLES / "planar_block.json"), jax.jit(lambda: planar_block(alpha=0.0, p_x=0.0))(), **close)
    assert_trees_equal(io.load_json(EXAMPLES / "spatial_box.json"), jax.jit(generator.spatial_box)(), **close)
    assert_trees_equal(io.load_json(EXAMPLES / "systems.json"), jax.jit(generator.block_list)(), **close)
    assert_trees_equal(io.load_npz(EXAMPLES / "planar_block_sweep.npz"), jax.jit(generator.block_sweep)(), **close)


def test_npz_round_trip_and_layout(tmp_path):
    system, action = io.load_npz(EXAMPLES / "planar_block_sweep.npz")
    io.save_npz(tmp_path / "again.npz", system, action)
    assert_trees_equal(io.load_npz(tmp_path / "again.npz"), (system, action))
    with np.load(tmp_path / "again.npz") as file:
        shapes = {key: file[key].shape for key in file.files}
        assert file["sliding"].dtype == np.bool_ and file["n_actuated"].dtype == np.int64
    assert shapes == {
        "jacobian": (32, 3, 2, 5),
        "sliding": (32, 3),
        "mu": (32, 3),
        "slide_direction": (32, 3, 1),
        "external_force": (32, 5),
        "active": (32, 3),
        "n_actuated": (),
        "C": (32, 1, 5),
        "b_C": (32, 1),
        "D": (32, 1, 5),
        "b_D": (32, 1),
    }


def test_npz_single_system_and_no_action(tmp_path):
    system, action = planar_block(alpha=0.1, p_x=0.2)
    io.save_npz(tmp_path / "one.npz", system)
    loaded, loaded_action = io.load_npz(tmp_path / "one.npz")
    assert loaded_action is None
    assert_trees_equal(loaded, jax.tree.map(lambda leaf: leaf[None], system))


def test_json_list_and_action_free_systems():
    system, action = planar_block(alpha=0.0, p_x=0.0)
    text = io.dumps_json([(system, action), system])
    loaded = io.loads_json(text)
    assert isinstance(loaded, list) and len(loaded) == 2
    assert loaded[1][1] is None
    assert_trees_equal(loaded[0], (system, action))
    assert_trees_equal(loaded[1][0], system)
    assert json.loads(io.dumps_json((system, action), indent=None)) == json.loads(text)[0]


def test_inactive_contacts_survive_json(tmp_path):
    system, action = planar_block(alpha=0.0, p_x=0.0)
    padded = dataclasses.replace(system, active=jnp.array([True, True, False]))
    io.save_json(tmp_path / "padded.json", (padded, action))
    assert json.loads((tmp_path / "padded.json").read_text())["contacts"][2]["active"] is False
    assert_trees_equal(io.load_json(tmp_path / "padded.json"), (padded, action))


def test_dtype_argument():
    system, action = io.load_json(EXAMPLES / "planar_block.json", dtype=jnp.float32)
    assert system.jacobian.dtype == jnp.float32 and action.C.dtype == jnp.float32 and system.sliding.dtype == jnp.bool_


def test_loaded_system_scores_like_the_builder():
    import jaxscore

    score = jax.jit(jaxscore.scores)
    loaded = score(*io.load_json(EXAMPLES / "planar_block.json"))
    built = score(*planar_block(alpha=0.0, p_x=0.0))
    for x, y in zip(jax.tree.leaves(loaded), jax.tree.leaves(built)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-12)


def test_writers_leave_nothing_on_error(tmp_path):
    system, action = planar_block(alpha=0.0, p_x=0.0)
    bad = dataclasses.replace(system, mu=system.mu.at[0].set(-1.0))
    target = tmp_path / "out.json"
    target.write_text("previous")
    with pytest.raises(ValueError, match=re.escape("system.mu[0]: expected >= 0")):
        io.save_json(target, (bad, action))
    with pytest.raises(ValueError, match=re.escape("systems[0].mu[0]: expected >= 0")):
        io.save_npz(tmp_path / "out.npz", bad, action)
    with pytest.raises(ValueError, match=re.escape("systems[1].action.C: expected shape (1, 5) (n_av, n), got (1, 4)")):
        io.save_json(target, [(system, action), (system, dataclasses.replace(action, C=action.C[:, :4]))])
    assert target.read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]  # no temporaries, no partial npz


def _block_dict():
    return json.loads((EXAMPLES / "planar_block.json").read_text())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["contacts"][1].update(mu=True), "system.contacts[1].mu: expected a number, got a boolean"),
        (lambda d: d["contacts"][1].update(mu="0.3"), "system.contacts[1].mu: expected a number, got a string"),
        (lambda d: d["contacts"][1].update(mu=[0.3]), "system.contacts[1].mu: expected shape () (), got (1,)"),
        (lambda d: d["contacts"][0]["jacobian"][1].pop(), "system.contacts[0].jacobian: expected a rectangular array of numbers"),
        (lambda d: d["contacts"][2]["jacobian"][0].__setitem__(4, None), "system.contacts[2].jacobian[0][4]: expected a number, got null"),
        (lambda d: d.update(externalforce=[0.0]), "system: unknown key 'externalforce'"),
        (lambda d: d["contacts"][0].update(frame=[1.0]), "system.contacts[0]: unknown key 'frame'"),
        (lambda d: d.pop("n_actuated"), "system.n_actuated: missing (required)"),
        (lambda d: d["action"].pop("b_D"), "system.action.b_D: missing (required)"),
        (lambda d: d["contacts"][2].update(slide_direction=[1.0]), "system.contacts[2].slide_direction: only sliding contacts take one"),
        (lambda d: d["contacts"][0].pop("slide_direction"), "system.contacts[0].slide_direction: missing (required for a sliding contact), expected shape (1,) (d-1,)"),
        (lambda d: d["contacts"][0].update(active=1), "system.contacts[0].active: expected true or false, got a number"),
        (lambda d: d.update(contacts=[]), "system.contacts: expected a non-empty list"),
    ],
)
def test_json_structure_errors(edit, message):
    value = _block_dict()
    edit(value)
    with pytest.raises(ValueError, match=re.escape(message)):
        io.loads_json(json.dumps(value))


def test_extra_keys_for_extended_formats():
    value = _block_dict()
    value["goal"] = {"anything": 1}
    with pytest.raises(ValueError, match="unknown key 'goal'"):
        io.system_from_dict(value)
    system, action = io.system_from_dict(value, extra_keys=("goal",))
    assert isinstance(system, ContactSystem) and isinstance(action, Action)


def _save_raw_npz(path, **changes):
    with np.load(EXAMPLES / "planar_block_sweep.npz") as file:
        arrays = {key: file[key] for key in file.files}
    arrays.update(changes)
    arrays = {key: value for key, value in arrays.items() if value is not None}
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (dict(mu=None), "missing key 'mu'"),
        (dict(b_D=None), "missing key 'b_D' (C, b_C, D, b_D come together)"),
        (dict(extra=np.zeros(1)), "unknown key 'extra'"),
        (dict(n_actuated=np.asarray(2.0)), "n_actuated: expected an integer scalar"),
        (dict(jacobian=np.zeros((3, 2, 5))), "jacobian: expected shape (B, l, d, n), got (3, 2, 5)"),
        (dict(sliding=np.ones((32, 3), np.int8)), "systems.sliding: expected dtype bool, got int8"),
        (dict(mu=np.full((32, 3), "x")), "mu: expected a float array, got dtype <U1"),
        (dict(mu=np.full((32, 3), 0.3) - 0.5 * (np.arange(96).reshape(32, 3) == 31)), "systems[10].mu[1]: expected >= 0, got -0.2"),
        (dict(C=np.tile([[[1.0, 0.0, 0.0, 1.0, 0.0]]], (32, 1, 1))), "actions[0].C[0, 0]: acts on unactuated coordinate 0"),
        (dict(external_force=np.zeros((32, 4))), "systems.external_force: expected shape (32, 5) (B, n), got (32, 4)"),
        (dict(n_actuated=np.asarray(6)), "systems.n_actuated: expected 0 <= n_actuated <= n = 5, got 6"),
        (dict(b_D=np.full((32, 1), np.inf)), "actions[0].b_D[0]: expected a finite number, got inf"),
        (dict(D=np.zeros((32, 0, 5)), b_D=np.zeros((32, 0))), "actions: expected n_av + n_af = n_a = 2 rows of C and D together, got 1 + 0 = 1"),
    ],
)
def test_npz_errors(tmp_path, changes, message):
    path = tmp_path / "bad.npz"
    _save_raw_npz(path, **changes)
    with pytest.raises(ValueError, match=re.escape(message)):
        io.load_npz(path)


def test_corrupt_npz(tmp_path):
    path = tmp_path / "bad.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable .npz file"):
        io.load_npz(path)

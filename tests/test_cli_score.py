"""``jaxscore score``: outputs equal the Python API, bad input is one line on stderr, batching by shape."""

from __future__ import annotations

import copy
import io as std_io
import json
import math
import pathlib
import subprocess
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
from jaxscore import _cli_score, io
from jaxscore.builders import planar_block
from jaxscore.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_cli(capsys, *argv):
    code = main(["score", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(result, message):
    code, out, err = result
    assert code != 0
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert message in err, err


def parse_one_json_value(text):
    value, end = json.JSONDecoder().raw_decode(text)
    assert text[end:].strip() == "", "more than one JSON value on stdout"
    return value


@jax.jit
def reference(system, action):
    """The Python API on one system."""
    return jaxscore.scores(system, action), jaxscore.nominal(system, action)


def assert_result_matches(result, system, action, rtol=1e-9, atol=1e-9):
    score, solution = reference(system, action)
    close = dict(rtol=rtol, atol=atol)
    np.testing.assert_allclose(result["crash"], score.crash, **close)
    assert len(result["contacts"]) == system.n_contacts
    for index, contact in enumerate(result["contacts"]):
        for key, mask in (("engage", score.engage_mask), ("stick", score.stick_mask), ("slide", score.slide_mask)):
            if bool(mask[index]):
                np.testing.assert_allclose(contact[key], getattr(score, key)[index], **close)
            else:
                assert contact[key] is None
    np.testing.assert_allclose(result["velocity"], solution.velocity, **close)
    np.testing.assert_allclose(result["force"], solution.force, **close)
    np.testing.assert_allclose(result["contact_force"], solution.contact_force, **close)
    np.testing.assert_allclose(result["residual"], solution.residual, **close)
    assert set(result) == {"crash", "contacts", "velocity", "force", "contact_force", "residual"}


# --------------------------------------------------------------------------- good input


def test_default_is_the_planar_block(capsys):
    code, out, err = run_cli(capsys, "--json")
    assert code == 0 and err == ""
    assert_result_matches(parse_one_json_value(out), *planar_block(alpha=0.0, p_x=0.0))


def test_table_is_aligned_and_matches_json(capsys):
    code, table, _ = run_cli(capsys)
    assert code == 0
    result = parse_one_json_value(run_cli(capsys, "--json")[1])
    lines = table.splitlines()
    assert "planar block" in lines[0]
    assert lines[1].split() == ["contact", "mode", "engage", "stick", "slide"]
    rows = lines[2:5]
    assert [row.split()[1] for row in rows] == ["slide", "slide", "stick"]
    assert len({len(line) for line in lines[1:5]}) == 1  # every contact row as wide as the header
    for row, contact in zip(rows, result["contacts"]):
        cells = row.split()[2:]
        for cell, key in zip(cells, ("engage", "stick", "slide")):
            if contact[key] is None:
                assert cell == "—"
            else:
                assert math.isclose(float(cell), contact[key], rel_tol=1e-5)
    assert lines[5].split()[0] == "crash" and math.isclose(float(lines[5].split()[1]), result["crash"], rel_tol=1e-5)
    assert lines[6].split()[0] == "residual"


@pytest.mark.parametrize("name", ["planar_block.json", "spatial_box.json", "systems.json"])
def test_json_examples_equal_python_api(capsys, name):
    code, out, err = run_cli(capsys, "--json", EXAMPLES / name)
    assert code == 0 and err == ""
    results = parse_one_json_value(out)
    loaded = io.load_json(EXAMPLES / name)
    assert isinstance(results, list) == isinstance(loaded, list)
    for result, (system, action) in zip(*(map(lambda v: v if isinstance(v, list) else [v], (results, loaded)))):
        assert_result_matches(result, system, action)


def test_npz_example_equals_python_api_and_chunks_compile_once(capsys, monkeypatch):
    system, action = io.load_npz(EXAMPLES / "planar_block_sweep.npz")
    monkeypatch.setattr(_cli_score, "CHUNK_SIZE", 7)  # 32 systems: 5 chunks, the last padded
    compiled = _cli_score._score_batch._cache_size()
    code, out, _ = run_cli(capsys, "--json", EXAMPLES / "planar_block_sweep.npz")
    assert code == 0
    assert _cli_score._score_batch._cache_size() == compiled + 1
    results = parse_one_json_value(out)
    assert len(results) == 32
    for index, result in enumerate(results):
        assert_result_matches(result, *jax.tree.map(lambda leaf: leaf[index], (system, action)))


def test_stdin(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", std_io.StringIO((EXAMPLES / "planar_block.json").read_text()))
    code, out, _ = run_cli(capsys, "--json", "-")
    assert code == 0
    assert_result_matches(parse_one_json_value(out), *io.load_json(EXAMPLES / "planar_block.json"))


def test_inactive_contact_is_null_and_off(capsys, tmp_path):
    value = json.loads((EXAMPLES / "planar_block.json").read_text())
    value["contacts"][0]["active"] = False
    path = tmp_path / "padded.json"
    path.write_text(json.dumps(value))
    code, out, _ = run_cli(capsys, "--json", path)
    assert code == 0
    result = parse_one_json_value(out)
    assert result["contacts"][0] == {"engage": None, "stick": None, "slide": None}
    assert_result_matches(result, *io.load_json(path))
    code, table, _ = run_cli(capsys, path)
    assert table.splitlines()[2].split() == ["0", "off", "—", "—", "—"]


def test_x32_computes_in_float32_and_restores_x64(capsys, monkeypatch):
    seen = []
    original = _cli_score._score_batch
    monkeypatch.setattr(_cli_score, "_score_batch", lambda s, a: (seen.append(s.jacobian.dtype), original(s, a))[1])
    code, out, _ = run_cli(capsys, "--json", "--x32", EXAMPLES / "planar_block.json")
    assert code == 0 and seen == [jnp.float32]
    assert jax.config.jax_enable_x64  # the in-process caller's setting is back
    assert_result_matches(parse_one_json_value(out), *io.load_json(EXAMPLES / "planar_block.json"), rtol=1e-4, atol=1e-4)
    code, _, _ = run_cli(capsys, "--json", "--no-x64", EXAMPLES / "planar_block.json")
    code, _, _ = run_cli(capsys, "--json", "--x64", EXAMPLES / "planar_block.json")
    assert seen == [jnp.float32, jnp.float32, jnp.float64]


def test_progress_bar_only_on_stderr(capsys):
    code, out, err = run_cli(capsys, "--json", "--progress", EXAMPLES / "systems.json")
    assert code == 0 and "scoring" in err
    assert len(parse_one_json_value(out)) == 4
    code, out, err = run_cli(capsys, "--json", EXAMPLES / "systems.json")  # not a terminal: no bar
    assert code == 0 and err == ""


# --------------------------------------------------------------------------- many systems, mixed sizes


def _mixed_systems(count: int, seed: int = 0) -> list[dict]:
    """Planar blocks with 1, 2 or 0 velocity-controlled directions and spatial boxes, shuffled."""
    rng = np.random.default_rng(seed)
    block = json.loads((EXAMPLES / "planar_block.json").read_text())
    box = json.loads((EXAMPLES / "spatial_box.json").read_text())
    systems = []
    for index in range(count):
        kind = index % 4
        alpha, p_x, mass = rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 2.0)
        c, s = math.cos(alpha), math.sin(alpha)
        if kind == 3:
            system = copy.deepcopy(box)
            system["action"]["b_C"] = [rng.uniform(0.5, 2.0), rng.uniform(-0.5, 0.5)]
            system["action"]["b_D"] = [rng.uniform(5.0, 15.0)]
            system["external_force"][2] = -9.81 * mass
            systems.append(system)
            continue
        system = copy.deepcopy(block)
        system["contacts"][2]["jacobian"] = [[0.0, -1.0, -p_x, 0.0, 1.0], [-1.0, 0.0, 0.5, 1.0, 0.0]]
        system["contacts"][2]["mu"] = rng.uniform(0.5, 1.0)
        system["external_force"][1] = -9.81 * mass
        press = rng.uniform(5.0, 15.0)
        if kind == 0:  # the paper's action
            system["action"] = {"C": [[0, 0, 0, c, s]], "b_C": [1.0], "D": [[0, 0, 0, s, -c]], "b_D": [press]}
        elif kind == 1:  # pure velocity control, D empty
            system["action"] = {"C": [[0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], "b_C": [c, s], "D": [], "b_D": []}
        else:  # pure force control, C empty
            system["action"] = {"C": [], "b_C": [], "D": [[0, 0, 0, 1, 0], [0, 0, 0, 0, -1]], "b_D": [0.3 * press, press]}
        systems.append(system)
    order = rng.permutation(count)
    return [systems[i] for i in order]


@pytest.mark.slow
def test_mixed_sizes_in_input_order_one_compilation_per_group(capsys, monkeypatch, tmp_path):
    systems = _mixed_systems(200)
    path = tmp_path / "mixed.json"
    path.write_text(json.dumps(systems))
    calls = []
    original = _cli_score._score_batch
    monkeypatch.setattr(_cli_score, "_score_batch", lambda s, a: (calls.append(s.jacobian.shape[0]), original(s, a))[1])
    compiled = original._cache_size()
    code, out, err = run_cli(capsys, "--json", path)
    assert code == 0 and err == ""
    groups = 4
    assert calls == [64] * groups  # one call per shape group (50 systems each, padded to 64)...
    assert original._cache_size() == compiled + groups  # ... and one compilation each (batch sizes seen nowhere else)
    results = parse_one_json_value(out)
    assert len(results) == 200
    loaded = io.load_json(path)
    for result, (system, action) in zip(results, loaded):
        assert_result_matches(result, system, action)


# --------------------------------------------------------------------------- bad input


def _block():
    return json.loads((EXAMPLES / "planar_block.json").read_text())


def _edit(function):
    def edited():
        value = _block()
        function(value)
        return value

    return edited


def _list_with_bad_fourth():
    systems = [_block() for _ in range(5)]
    systems[3]["contacts"][1]["jacobian"].append([0.0] * 5)
    return systems


BAD_JSON = {
    "wrong jacobian shape": (_list_with_bad_fourth, "systems[3].contacts[1].jacobian: expected shape (2, 5) (d, n), got (3, 5)"),
    "wrong external force shape": (_edit(lambda d: d["external_force"].pop()), "system.external_force: expected shape (5,) (n,), got (4,)"),
    "wrong slide direction shape": (_edit(lambda d: d["contacts"][0].update(slide_direction=[1.0, 0.0])), "system.contacts[0].slide_direction: expected shape (1,) (d-1,), got (2,)"),
    "wrong C shape": (_edit(lambda d: d["action"]["C"][0].pop()), "system.action.C: expected shape (1, 5) (n_av, n), got (1, 4)"),
    "wrong b_D shape": (_edit(lambda d: d["action"]["b_D"].append(1.0)), "system.action.b_D: expected shape (1,) (n_af,), got (2,)"),
    "d not 2 or 3": (_edit(lambda d: d["contacts"][0].update(jacobian=[[0.0] * 5])), "system.contacts[0].jacobian: expected a (d, n) matrix with d = 2 (planar) or 3 (spatial), got shape (1, 5)"),
    "n_actuated too large": (_edit(lambda d: d.update(n_actuated=6)), "system.n_actuated: expected 0 <= n_actuated <= n = 5, got 6"),
    "n_actuated negative": (_edit(lambda d: d.update(n_actuated=-1)), "system.n_actuated: expected 0 <= n_actuated <= n = 5, got -1"),
    "n_actuated not an integer": (_edit(lambda d: d.update(n_actuated=2.5)), "system.n_actuated: expected an integer, got a number 2.5"),
    "unknown mode": (_edit(lambda d: d["contacts"][2].update(mode="roll")), "system.contacts[2].mode: expected 'stick' or 'slide', got \"roll\""),
    "negative mu": (_edit(lambda d: d["contacts"][1].update(mu=-0.3)), "system.contacts[1].mu: expected >= 0, got -0.3"),
    "non-unit slide direction": (_edit(lambda d: d["contacts"][1].update(slide_direction=[0.5])), "system.contacts[1].slide_direction: expected a unit vector (norm 1 within 1e-06), got norm 0.5"),
    "C on unactuated column": (_edit(lambda d: d["action"]["C"][0].__setitem__(2, 0.1)), "system.action.C[0][2]: acts on unactuated coordinate 2"),
    "D on unactuated column": (_edit(lambda d: d["action"]["D"][0].__setitem__(0, 1.0)), "system.action.D[0][0]: acts on unactuated coordinate 0"),
    "n_av + n_af != n_a": (_edit(lambda d: d["action"].update(D=[], b_D=[])), "system.action: expected n_av + n_af = n_a = 2 rows of C and D together, got 1 + 0 = 1"),
    "missing action": (_edit(lambda d: d.pop("action")), "system.action: missing (scoring needs an HFVC action"),
    "boolean as number": (_edit(lambda d: d["action"]["b_C"].__setitem__(0, True)), "system.action.b_C[0]: expected a number, got a boolean"),
    "unknown key": (_edit(lambda d: d.update(mus=[1])), "system: unknown key 'mus'"),
}


@pytest.mark.parametrize("case", list(BAD_JSON))
def test_bad_json_one_line_error(capsys, tmp_path, case):
    build, message = BAD_JSON[case]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(build()))
    assert_one_line_error(run_cli(capsys, "--json", path), message)
    assert_one_line_error(run_cli(capsys, path), message)  # table mode too


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"n_actuated": 2, "contacts": [', "bad.json: malformed JSON: Expecting value at line 1 column 32"),
        ("", "bad.json: malformed JSON: Expecting value at line 1 column 1"),
        ("[]", "bad.json: expected a system object or a non-empty list of them, got []"),
        ("3", "system: expected an object with keys n_actuated, contacts, got a number"),
        (json.dumps(_block()).replace("-9.81", "NaN"), "system.external_force[1]: expected a finite number, got nan"),
        (json.dumps(_block()).replace("-9.81", "-Infinity"), "system.external_force[1]: expected a finite number, got -inf"),
        (json.dumps(_block()).replace('"mu": 0.8', '"mu": 1e999'), "system.contacts[2].mu: expected a finite number, got inf"),
    ],
)
def test_malformed_and_non_finite_json(capsys, tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    assert_one_line_error(run_cli(capsys, "--json", path), message)


def test_not_utf8(capsys, tmp_path):
    path = tmp_path / "bad.json"
    path.write_bytes(b"\xff\xfe{")
    assert_one_line_error(run_cli(capsys, path), "bad.json: malformed JSON: not UTF-8 text")


def test_bad_npz_names_the_system(capsys, tmp_path):
    with np.load(EXAMPLES / "planar_block_sweep.npz") as file:
        arrays = {key: file[key] for key in file.files}
    arrays["slide_direction"] = arrays["slide_direction"].copy()
    arrays["slide_direction"][7, 1, 0] = 0.9
    np.savez(tmp_path / "bad.npz", **arrays)
    assert_one_line_error(run_cli(capsys, "--json", tmp_path / "bad.npz"), "systems[7].slide_direction[1]: expected a unit vector")
    del arrays["C"], arrays["b_C"], arrays["D"], arrays["b_D"]
    np.savez(tmp_path / "no_action.npz", **arrays | {"slide_direction": np.ones((32, 3, 1))})
    assert_one_line_error(run_cli(capsys, tmp_path / "no_action.npz"), "no_action.npz: no action (keys C, b_C, D, b_D)")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["missing.json"], "missing.json: cannot read (No such file or directory)"),
        (["systems.txt"], "systems.txt: expected a .json or .npz file"),
        (["--frobnicate"], "unrecognized arguments: --frobnicate"),
        (["--actuated", "finger"], "--actuated goes with --mjcf"),
        (["--action", "a.json"], "--action goes with --mjcf"),
        (["x.json", "--mjcf", "scene.xml"], "give either FILE or --mjcf, not both"),
    ],
)
def test_argument_errors(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert_one_line_error(run_cli(capsys, *argv), message)


def test_non_finite_result_is_an_error(capsys, monkeypatch):
    original = _cli_score._score_batch

    def poisoned(system, action):
        score, solution = original(system, action)
        return score, jax.tree.map(lambda x: x, solution).__class__(
            velocity=solution.velocity.at[:, 0].set(jnp.nan), force=solution.force, contact_force=solution.contact_force, residual=solution.residual
        )

    monkeypatch.setattr(_cli_score, "_score_batch", poisoned)
    assert_one_line_error(run_cli(capsys, "--json", EXAMPLES / "systems.json"), "systems[0]: non-finite velocity")


# --------------------------------------------------------------------------- --mjcf plumbing


@pytest.fixture
def fake_mjx(monkeypatch):
    """A stand-in jaxscore.mjx whose system_from_mjcf returns the planar block and records its arguments."""
    calls = []

    def system_from_mjcf(path, actuated, modes, default_mode="stick", qpos=None):
        calls.append(dict(path=path, actuated=actuated, modes=modes, default_mode=default_mode, qpos=qpos))
        return planar_block(alpha=0.0, p_x=0.0)[0]

    module = types.ModuleType("jaxscore.mjx")
    module.system_from_mjcf = system_from_mjcf
    monkeypatch.setitem(sys.modules, "jaxscore.mjx", module)
    return calls


@pytest.fixture
def action_file(tmp_path):
    path = tmp_path / "action.json"
    path.write_text(json.dumps(_block()["action"]))
    return path


def test_mjcf_flags_reach_system_from_mjcf(capsys, fake_mjx, action_file):
    code, out, err = run_cli(
        capsys, "--json", "--mjcf", "scene.xml", "--actuated", "finger_x,finger_y", "--modes", "left=slide,right=slide",
        "--modes", "finger=stick", "--default-mode", "slide", "--qpos", "0", "-0.5", "1e-3", "--action", action_file,
    )  # fmt: skip
    assert code == 0, err
    assert fake_mjx == [
        dict(
            path="scene.xml",
            actuated=["finger_x", "finger_y"],
            modes={"left": "slide", "right": "slide", "finger": "stick"},
            default_mode="slide",
            qpos=[0.0, -0.5, 1e-3],
        )
    ]
    assert_result_matches(parse_one_json_value(out), *planar_block(alpha=0.0, p_x=0.0))
    code, table, _ = run_cli(capsys, "--mjcf", "scene.xml", "--actuated", "finger_x", "--actuated", "finger_y", "--action", action_file, "--qpos=0,-0.5")
    assert code == 0 and "scene.xml" in table.splitlines()[0]
    assert fake_mjx[-1]["qpos"] == [0.0, -0.5] and fake_mjx[-1]["actuated"] == ["finger_x", "finger_y"] and fake_mjx[-1]["default_mode"] == "stick"
    run_cli(capsys, "--mjcf", "scene.xml", "--actuated", "finger_x,finger_y", "--action", action_file)
    assert fake_mjx[-1]["qpos"] is None and fake_mjx[-1]["modes"] == {}


def test_mjcf_errors(capsys, fake_mjx, action_file, tmp_path, monkeypatch):
    base = ["--mjcf", "scene.xml", "--actuated", "finger_x,finger_y"]
    assert_one_line_error(run_cli(capsys, *base), "--mjcf needs --action FILE.json")
    assert_one_line_error(run_cli(capsys, "--mjcf", "scene.xml", "--action", action_file), "--mjcf needs --actuated NAMES")
    assert_one_line_error(run_cli(capsys, *base, "--action", action_file, "--modes", "left"), "--modes: expected NAME=stick or NAME=slide, got 'left'")
    assert_one_line_error(run_cli(capsys, *base, "--action", action_file, "--modes", "left=slip"), "--modes: left: expected 'stick' or 'slide', got 'slip'")
    assert_one_line_error(run_cli(capsys, *base, "--action", action_file, "--qpos", "0", "x"), "--qpos: expected numbers")
    bad_action = tmp_path / "bad_action.json"
    bad_action.write_text(json.dumps(_block()["action"] | {"b_C": [1.0, 2.0]}))
    assert_one_line_error(run_cli(capsys, *base, "--action", bad_action), "action.b_C: expected shape (1,) (n_av,), got (2,)")
    bad_action.write_text("{")
    assert_one_line_error(run_cli(capsys, *base, "--action", bad_action), "bad_action.json: malformed JSON")
    assert not fake_mjx or fake_mjx[-1]["path"] == "scene.xml"
    del sys.modules["jaxscore.mjx"].system_from_mjcf
    assert_one_line_error(run_cli(capsys, *base, "--action", action_file), "does not define yet")
    monkeypatch.setitem(sys.modules, "jaxscore.mjx", None)  # import fails
    assert_one_line_error(run_cli(capsys, *base, "--action", action_file), "--mjcf needs jaxscore.mjx.system_from_mjcf, which is not available here")


def test_mjcf_system_is_validated(capsys, monkeypatch, action_file):
    module = types.ModuleType("jaxscore.mjx")
    system = planar_block(alpha=0.0, p_x=0.0)[0]
    module.system_from_mjcf = lambda *args, **kwargs: type(system)(**{**system.__dict__, "mu": system.mu.at[0].set(-1.0)})
    monkeypatch.setitem(sys.modules, "jaxscore.mjx", module)
    assert_one_line_error(run_cli(capsys, "--mjcf", "s.xml", "--actuated", "a", "--action", action_file), "system.mu[0]: expected >= 0")


# --------------------------------------------------------------------------- the real entry point


@pytest.mark.slow
def test_entry_point_subprocess(tmp_path, project_python):
    example = str(EXAMPLES / "planar_block.json")
    done = subprocess.run([project_python, "-m", "jaxscore", "score", "--json", example], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    assert_result_matches(parse_one_json_value(done.stdout), *io.load_json(example))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_list_with_bad_fourth()))
    done = subprocess.run([project_python, "-m", "jaxscore", "score", str(bad)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr == "error: systems[3].contacts[1].jacobian: expected shape (2, 5) (d, n), got (3, 5)\n"

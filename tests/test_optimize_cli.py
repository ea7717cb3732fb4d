"""``jaxscore optimize``: the bundled block, a JSON file, JSON output, one-line errors."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from jaxscore.cli import main

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "optimize_planar_block.json"


def test_json_output_on_example_file(capsys):
    assert main(["optimize", str(EXAMPLE), "--json", "--restarts", "4", "--weights", "crash=1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] in ("successful", "max_steps_reached") and out["goal_included"]
    C = np.asarray(out["action"]["C"])
    assert C.shape == (1, 5) and np.allclose(C[0, :3], 0.0)
    assert abs(abs(C[0, 3]) - 1.0) < 0.01  # pushes (nearly) horizontally
    assert out["scores"]["crash"] > 0.5
    assert all(v > 0 for v in out["scores"]["slide"][:2]) and out["scores"]["slide"][2] is None
    assert out["hint"] is None


def test_ascent_steps_option_reaches_the_search(capsys, monkeypatch):
    import importlib

    search_module = importlib.import_module("optimize.search")  # the package exports a function of that name
    seen = []
    original = search_module._ascended_lanes

    def spy(problems, starts, from_ochs, steps):
        seen.append(steps)
        return original(problems, starts, from_ochs, steps)

    monkeypatch.setattr(search_module, "_ascended_lanes", spy)
    assert main(["optimize", "--json", "--restarts", "4", "--weights", "crash=1", "--ascent-steps", "7"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert seen == [7]
    assert out["status"] in ("successful", "max_steps_reached") and out["goal_included"]


@pytest.mark.parametrize("argv, expected", [([], 16), (["--retry-restarts", "3"], 3), (["--retry-restarts", "0"], None)])
def test_retry_restarts_option_reaches_the_search(capsys, monkeypatch, argv, expected):
    """The second round's size goes to search_batch (16 by default; 0: no second round)."""
    import importlib

    search_module = importlib.import_module("optimize.search")
    seen = []
    original = search_module._retried_batch

    def spy(*args):
        seen.append(args[7])  # restarts
        return original(*args)

    monkeypatch.setattr(search_module, "_retried_batch", spy)
    assert main(["optimize", "--json", "--restarts", "4", "--weights", "crash=1", *argv]) == 0
    out = json.loads(capsys.readouterr().out)
    assert seen == ([] if expected is None else [expected])
    assert out["status"] in ("successful", "max_steps_reached") and out["goal_included"]


@pytest.mark.parametrize("argv, expected", [([], 0.1), (["--prune", "0.02"], 0.02), (["--prune", "none"], None)])
def test_prune_option_reaches_the_search(capsys, monkeypatch, argv, expected):
    """--prune goes to search_batch (0.1 by default; 'none': off)."""
    import importlib

    search_module = importlib.import_module("optimize.search")
    seen = []
    original = search_module.search_batch

    def spy(*args, **kwargs):
        seen.append(kwargs["prune"])
        return original(*args, **kwargs)

    monkeypatch.setattr(search_module, "search_batch", spy)
    assert main(["optimize", "--json", "--restarts", "4", "--weights", "crash=1", *argv]) == 0
    out = json.loads(capsys.readouterr().out)
    assert seen == [expected]
    assert out["status"] in ("successful", "max_steps_reached") and out["goal_included"]


def test_certified_infeasible_forces_are_reported(capsys, tmp_path):
    """A finger of friction 0.05 on the block that slides on a floor of friction 0.3:
    no action keeps the finger sticking (the force certificate), and the JSON says so,
    naming the failing scores."""
    data = json.loads(EXAMPLE.read_text())
    assert data["contacts"][2]["mode"] == "stick"  # the finger
    data["contacts"][2]["mu"] = 0.05
    path = tmp_path / "hopeless.json"
    path.write_text(json.dumps(data))
    assert main(["optimize", str(path), "--json", "--restarts", "2", "--weights", "crash=1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "forces_infeasible" and "non-positive: " in out["message"]
    assert out["goal_included"]
    assert out["hint"] is None  # force scores fail: more velocity commands cannot help


def _negative(contacts: int, crash: bool = False, engage=(), stick=(), slide=()) -> np.ndarray:
    """``Solution.negative``'s layout: ``[crash, engage (l), stick (l), slide (l)]``."""
    flags = np.zeros(1 + 3 * contacts, bool)
    flags[0] = crash
    for offset, indices in ((1, engage), (1 + contacts, stick), (1 + 2 * contacts, slide)):
        flags[[offset + i for i in indices]] = True
    return flags


def test_velocity_hint_only_where_velocity_scores_alone_fail():
    """The hint suggests a larger second round exactly where the failing scores are all
    velocity scores (S_crash, S_slide) and the second round was smaller than it."""
    import types

    import jax.numpy as jnp

    import jaxscore
    from jaxscore._cli_optimize import HINT_RETRY_RESTARTS, velocity_hint
    from optimize import RESULTS
    from optimize.goal import make_problem

    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
    contacts = problem.system.active.shape[-1]

    def hint(status, retry_restarts=16, **negative):  # noqa: ANN001, ANN202
        best = types.SimpleNamespace(status=jnp.asarray(int(status)), negative=jnp.asarray(_negative(contacts, **negative)))
        return velocity_hint(problem, best, retry_restarts)

    failed = RESULTS.scores_negative
    for negative in (dict(slide=[0]), dict(crash=True), dict(crash=True, slide=[0, 1])):
        text = hint(failed, **negative)
        assert text is not None and f"--retry-restarts {HINT_RETRY_RESTARTS}" in text
    assert hint(failed, HINT_RETRY_RESTARTS, slide=[0]) is None
    assert hint(failed, slide=[0], stick=[2]) is None
    assert hint(failed, engage=[1]) is None
    assert hint(failed) is None
    for status in (RESULTS.successful, RESULTS.max_steps_reached, RESULTS.forces_infeasible):
        assert hint(status, slide=[0]) is None


def test_table_output_bundled_block(capsys):
    assert main(["optimize", "--restarts", "4", "--weights", "crash=1"]) == 0
    out = capsys.readouterr().out
    assert "status: " in out and "S_crash" in out and "goal included: True" in out
    assert "scores_negative" not in out and "goal_in" not in out.split("status: ")[1].splitlines()[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["optimize", "--weights", "crush=1"], "--weights: expected name=value"),
        (["optimize", "--restarts", "0"], "--restarts: expected >= 1"),
        (["optimize", "--ascent-steps", "-1"], "--ascent-steps: expected >= 0"),
        (["optimize", "--retry-restarts", "-2"], "--retry-restarts: expected >= 0"),
        (["optimize", "--prune", "-1"], "--prune: expected a number >= 0 or 'none'"),
        (["optimize", "--prune", "fast"], "--prune: expected a number >= 0 or 'none'"),
        (["optimize", "/nonexistent.json"], "/nonexistent.json:"),
    ],
)
def test_errors_are_one_line(capsys, argv, message):
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("error: ") and message in captured.err and captured.err.count("\n") == 1


def test_goal_errors_name_the_field(tmp_path, capsys):
    value = json.loads(EXAMPLE.read_text())
    value["goal"]["G"] = [[1.0, 0.0, 0.0]]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(value))
    assert main(["optimize", str(bad)]) == 2
    assert "system.goal.G: expected shape (n_g, 5)" in capsys.readouterr().err
    value["goal"]["G"] = [[1.0, 0.0, 0.0, 0.0, 0.0]]
    value["n_av"] = 2
    bad.write_text(json.dumps(value))
    assert main(["optimize", str(bad)]) == 2
    assert "n_av: too large" in capsys.readouterr().err


@pytest.mark.parametrize(
    "change, message",
    [
        ({"goal": {"G": [[float("nan"), 0.0, 0.0, 0.0, 0.0]], "b_G": [1.0]}}, "system.goal.G[0, 0]: expected a finite number, got nan"),
        ({"goal": {"G": [[1.0, 0.0, 0.0, 0.0, 0.0]], "b_G": [1.0], "speed": 2}}, "system.goal.speed: unknown key (expected only \"G\" and \"b_G\")"),
        ({"min_normal_force": -1.0}, "system.min_normal_force: expected a finite number >= 0, got -1.0"),
    ],
)
def test_bad_goal_and_force_values_are_one_line_errors(tmp_path, capsys, change, message):
    value = json.loads(EXAMPLE.read_text())
    value.update(change)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(value))  # NaN as the JSON extension Python reads back
    assert main(["optimize", str(bad)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == f"error: {message}\n"


def test_reads_the_system_from_standard_input(capsys, monkeypatch):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO(EXAMPLE.read_text()))
    assert main(["optimize", "-", "--json", "--restarts", "4", "--weights", "crash=1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] in ("successful", "max_steps_reached") and out["goal_included"]


def test_a_goal_without_velocity_control_reports_a_status(tmp_path, capsys):
    """A zero goal row needs no velocity-controlled direction (n_av = 0): the command
    reports the search's status instead of failing inside it."""
    value = json.loads(EXAMPLE.read_text())
    value["goal"] = {"G": [[0.0, 0.0, 0.0, 0.0, 0.0]], "b_G": [0.0]}
    path = tmp_path / "still.json"
    path.write_text(json.dumps(value))
    assert main(["optimize", str(path), "--json", "--restarts", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["action"]["C"] == [] and out["status"] in ("successful", "max_steps_reached", "scores_negative", "forces_infeasible")

"""``jaxscore optimize [FILE.json]``: the most robust HFVC action for a system and goal.

Input: the core JSON system format (:mod:`jaxscore.io`) plus::

    "goal": {"G": [[...], ...], "b_G": [...]},   # required: the motion G v = b_G
    "force_limit": 50.0,                          # optional: |b_D|_inf budget (default none)
    "min_normal_force": 1.0,                      # optional (default 0)
    "n_av": 1                                     # optional (default rank([N; G]) - rank(N))

(an ``"action"`` in the file is ignored; ``-`` reads it from standard input). Without FILE: the paper's planar block
(``jaxscore.builders.planar_block(alpha=0, p_x=0)``) with the goal "the block moves
right at 1 m/s" (``G`` selects the block's ``v_x``, ``b_G = 1``), a 50 N budget and
1 N minimum normal force.

Output: the action and its exact scores as a table, or with ``--json`` one object:
the input format's ``"action"`` plus ``"scores"``, ``"status"`` and details.
Everything is computed before anything is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .cli import CliError

WEIGHT_NAMES = ("crash", "engage", "stick", "slide", "barrier", "temperature")
EXTRA_KEYS = ("goal", "force_limit", "min_normal_force", "n_av")
DEFAULT_WEIGHTS = "crash=1,engage=0,stick=0,slide=0.1"


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "optimize", help="optimize an HFVC action (robustness scores) for a system and goal", description=__doc__.splitlines()[0]
    )
    parser.add_argument("file", nargs="?", help="JSON system with a \"goal\" (- reads standard input; default: the planar block)")
    parser.add_argument("--restarts", type=int, default=4, help="restarts: the OCHS start and K - 1 random ones (default 4)")
    parser.add_argument("--weights", default=DEFAULT_WEIGHTS, help=f"objective weights, e.g. {DEFAULT_WEIGHTS}")
    parser.add_argument("--method", choices=("lbfgs", "adam"), default="lbfgs",
                        help="optimizer: lbfgs (default: 100 steps, no line search) or adam (50 steps, learning rate 0.1)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the restarts")
    parser.add_argument("--ascent-steps", type=int, default=0,
                        help="move each random start this many steps up its velocity scores first (default 0: off; 100 finds"
                             " more actions with every score positive; planar benchmark: 1.05x a batch's time, about 2x one problem's)")
    parser.add_argument("--retry-restarts", type=int, default=None,
                        help="random starts of the second round, for a problem whose best action fails on its velocity scores"
                             " alone (default 16; 0: off)")
    parser.add_argument("--prune", default=None,
                        help="stop a restart whose every score is positive once its loss is this far (relative) behind the"
                             " best restart's (default 0.1; 'none': every restart runs to its own stopping rule)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)


def parse_prune(text: str | None) -> Any:
    """``--prune``: ``None`` (the search's default), ``"none"`` (off) or a number >= 0."""
    from optimize._solve import PRUNE

    if text is None:
        return PRUNE
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:
        raise CliError(f"--prune: expected a number >= 0 or 'none', got {text!r}")
    return value


def parse_weights(text: str) -> Any:
    """``"crash=1,engage=0.1"`` -> :class:`optimize._objective.Weights` (others default)."""
    from optimize._objective import Weights

    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, number = item.partition("=")
        name = name.strip()
        if not sep or name not in WEIGHT_NAMES:
            raise CliError(f"--weights: expected name=value with name in {', '.join(WEIGHT_NAMES)}, got {item!r}")
        try:
            values[name] = float(number)
        except ValueError:
            raise CliError(f"--weights: {name}: expected a number, got {number!r}") from None
        if not math.isfinite(values[name]) or values[name] < 0:
            raise CliError(f"--weights: {name}: expected a finite number >= 0, got {number!r}")
    for name in ("barrier", "temperature"):
        if name in values and values[name] <= 0:
            raise CliError(f"--weights: {name}: expected > 0, got {values[name]}")
    return Weights(**values)


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CliError(f"{name}: expected a number, got {json.dumps(value)}")
    return float(value)


def load_problem(path: str | None) -> tuple[Any, dict[str, Any]]:
    """``(ActionProblem, info)`` from a JSON file, or the bundled planar block."""
    import jaxscore
    from jaxscore import io
    from optimize.goal import make_problem

    if path is None:
        system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0, dtype=jnp.float64)
        G = jnp.array([[1.0, 0.0, 0.0, 0.0, 0.0]])
        return make_problem(system, G, jnp.array([1.0]), force_limit=50.0, min_normal_force=1.0), {"source": "planar_block"}
    if path == "-":
        text = sys.stdin.read()
    else:
        try:
            with open(path, encoding="utf-8") as handle:
                text = handle.read()
        except OSError as error:
            raise CliError(f"{path}: {error.strerror or error}") from None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise CliError(f"{path}: invalid JSON at line {error.lineno} column {error.colno}: {error.msg}") from None
    if not isinstance(value, dict):
        raise CliError(f"{path}: expected one JSON system object with a \"goal\"")
    system, _ = io.system_from_dict(value, "system", extra_keys=EXTRA_KEYS)
    system = jax.tree.map(jnp.asarray, system)
    n = system.n
    goal = value.get("goal")
    if not isinstance(goal, dict) or "G" not in goal or "b_G" not in goal:
        raise CliError("system.goal: expected an object {\"G\": [[...]], \"b_G\": [...]}")
    unknown = sorted(set(goal) - {"G", "b_G"})
    if unknown:
        raise CliError(f"system.goal.{unknown[0]}: unknown key (expected only \"G\" and \"b_G\")")
    try:
        G = np.asarray(goal["G"], dtype=float)
        b_G = np.asarray(goal["b_G"], dtype=float)
    except (TypeError, ValueError):
        raise CliError("system.goal: G and b_G must be numbers (a matrix and a vector)") from None
    if G.ndim != 2 or G.shape[1] != n:
        raise CliError(f"system.goal.G: expected shape (n_g, {n}) (n = {n} coordinates), got {G.shape}")
    # Their values (a budget > 0, n_min finite and >= 0, n_av an integer) are checked by make_problem.
    force_limit = _number(value.get("force_limit", math.inf), "system.force_limit")
    min_normal = _number(value.get("min_normal_force", 0.0), "system.min_normal_force")
    n_av = value.get("n_av")
    try:
        problem = make_problem(system, G, b_G, n_av=n_av, force_limit=force_limit, min_normal_force=min_normal)
    except ValueError as error:
        raise CliError(f"system.{error}") from None
    return problem, {"source": path}


def _scores_dict(scores: Any) -> dict[str, Any]:
    def masked(values: Any, mask: Any) -> list[float | None]:
        return [float(v) if m else None for v, m in zip(np.asarray(values), np.asarray(mask))]

    return {
        "crash": float(scores.crash),
        "engage": masked(scores.engage, scores.engage_mask),
        "stick": masked(scores.stick, scores.stick_mask),
        "slide": masked(scores.slide, scores.slide_mask),
    }


def _negative_names(negative: np.ndarray, l: int) -> list[str]:
    from optimize._solve import negative_groups

    groups = negative_groups(negative, l)
    names = ["crash"] if groups.crash else []
    for field in ("engage", "stick", "slide"):
        names += [f"{field}[{i}]" for i, bad in enumerate(getattr(groups, field)) if bad]
    return names


HINT_RETRY_RESTARTS = 1024
"""The second round's size the hint suggests: on the planar benchmark's guard misses
681 and 697 it found all-positive actions the default 16 did not, in 4-7 s alone
(``benchmarks/results/retry_misses_d2.txt``)."""


def velocity_hint(problem: Any, best: Any, retry_restarts: int) -> str | None:
    """A next step for a search whose failing scores are all velocity scores, else ``None``.

    ``S_crash`` and ``S_slide`` depend on the velocity command alone, and the commands
    that make them positive can be a sliver of the chart that the second round's
    starts rarely reach (docs/optimize.md, "Where the targets stand"). The criterion is the
    second round's own (:func:`optimize.search._needs_retry`); the hint is given only
    where that round was smaller than :data:`HINT_RETRY_RESTARTS`.
    """
    from optimize.search import _needs_retry

    if retry_restarts >= HINT_RETRY_RESTARTS or not bool(_needs_retry(problem, best)):
        return None
    return (f"only velocity scores are non-positive; --retry-restarts {HINT_RETRY_RESTARTS} searches many more "
            "velocity commands (seconds) and may find an action with every score positive")


def run(args: argparse.Namespace) -> int:
    jax.config.update("jax_enable_x64", True)
    from jaxscore import io
    from optimize._solve import MESSAGES, default_solver, make_solver
    from optimize.search import search_batch

    if args.restarts < 1:
        raise CliError(f"--restarts: expected >= 1, got {args.restarts}")
    if args.ascent_steps < 0:
        raise CliError(f"--ascent-steps: expected >= 0, got {args.ascent_steps}")
    from optimize.search import RETRY_RESTARTS

    retry_restarts = RETRY_RESTARTS if args.retry_restarts is None else args.retry_restarts
    if retry_restarts < 0:
        raise CliError(f"--retry-restarts: expected >= 0, got {retry_restarts}")
    weights = parse_weights(args.weights)
    prune = parse_prune(args.prune)
    problem, info = load_problem(args.file)
    solver = default_solver() if args.method == "lbfgs" else make_solver("adam", max_steps=50, learning_rate=0.1)
    batch = jax.tree.map(lambda x: jnp.asarray(x)[None], problem)
    best = search_batch(batch, jax.random.key(args.seed), restarts=args.restarts, weights=weights, solver=solver, chunk_size=1, progress=False,
                        ascent_steps=args.ascent_steps, retry_restarts=retry_restarts, prune=prune)
    best = jax.tree.map(lambda x: x[0], best)
    l = problem.system.n_contacts
    status = int(best.status)
    negative = _negative_names(np.asarray(best.negative), l)
    message = MESSAGES[status] + (f" (non-positive: {', '.join(negative)})" if negative and status != 0 else "")
    result = {
        "action": io.action_to_dict(best.action),
        "scores": _scores_dict(best.scores),
        "status": message.split(":")[0],
        "message": message,
        "goal_included": bool(best.goal_included),
        "objective": float(best.objective) if np.isfinite(float(best.objective)) else None,
        "steps": int(best.steps),
        "at_force_limit": [bool(x) for x in np.asarray(best.at_force_limit)],
        "at_min_normal_force": [bool(x) for x in np.asarray(best.at_min_normal_force)],
        "hint": velocity_hint(problem, best, retry_restarts),
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    lines = [f"jaxscore optimize: {info['source']}", f"status: {message}"]
    lines += [f"hint: {result['hint']}", ""] if result["hint"] else [""]
    action = best.action
    for name, matrix, rhs in (("C", action.C, action.b_C), ("D", action.D, action.b_D)):
        rhs_name = "b_" + name
        for row, value in zip(np.asarray(matrix), np.asarray(rhs)):
            lines.append(f"  {name}: [{', '.join(f'{x:+.4f}' for x in row)}]   {rhs_name} = {value:+.4f}")
    lines.append("")
    scores = result["scores"]
    lines.append(f"  S_crash  {scores['crash']:.4f}")
    for key in ("engage", "stick", "slide"):
        cells = ["—" if v is None else f"{v:.4f}" for v in scores[key]]
        lines.append(f"  S_{key:<7} {'  '.join(cells)}")
    lines.append("")
    lines.append(f"goal included: {result['goal_included']}   objective: {result['objective']}   steps: {result['steps']}")
    print("\n".join(lines))
    return 0

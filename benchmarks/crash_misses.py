"""Why ours misses "S_crash >= OCHS's - 1e-3" on some benchmark problems.

Every such miss of ``bench_optimize.py`` is a problem where our action has every
score positive and OCHS's has not (a sliding score negative). This script asks,
independently of our optimizer, how large S_crash can be on those problems once
every sliding score is kept non-negative:

* starts: our action (``search`` with key 0, 4 restarts, the benchmark's weights),
  OCHS's action, and ``--ascents`` random frames moved ``--ascent-steps`` Adam steps
  up ``min(S_crash, S_slide)`` (``optimize_misses.velocity_ascent``);
* from each, scipy's SLSQP maximizes the core's exact ``S_crash`` over the chart's
  skew entries subject to ``S_slide_i >= 0`` for every sliding contact (the core's
  exact scores, gradients by JAX);
* the best such command's force margin: ``optimize_misses.force_bound`` (scipy's
  ``linprog`` on the reference forces; planar cones exact);
* where that best command meets the target but its force margin is not positive,
  SLSQP again from ours and OCHS with the margin LP's margin
  (:func:`optimize.force.margin_force_command`) as one more constraint, and the
  exact scores (``jaxscore.scores``) of what it returns.

Dropping the force scores makes the problem a relaxation: where the constrained
maximum stays below ``OCHS - 1e-3``, no action with every score positive meets the
target, as far as local searches from these starts find (evidence, not proof).

Usage::

    .venv/bin/python benchmarks/crash_misses.py --dims 2 --results benchmarks/results/optimize_cpu_d2 \\
        --out benchmarks/results/crash_misses_d2
"""

from __future__ import annotations

import dataclasses

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.optimize  # noqa: E402

from _results import write_results  # noqa: E402
from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, WEIGHTS, _summary  # noqa: E402
from optimize_misses import force_bound, load_results, misses_parser, velocity_ascent  # noqa: E402

import jaxscore  # noqa: E402
import optimize  # noqa: E402
from jaxscore._scores import crash_score, slide_score  # noqa: E402
from optimize._frames import ActionParams, params_from_action, params_to_action  # noqa: E402
from optimize.baselines import ochs  # noqa: E402
from optimize.force import margin_force_command  # noqa: E402
from optimize.random_problems import to_problem  # noqa: E402

TARGET_GAP = 1e-3


def summary(scores: jaxscore.Scores) -> dict[str, float | bool]:
    """One action's ``S_crash``, smallest engaging / sticking / sliding score (nan where
    none applies) and whether every score is positive: ``bench_optimize``'s summary,
    so "all positive" means what it means in the benchmark."""
    return {name: value[0].item() for name, value in _summary(jax.tree.map(lambda x: x[None], scores)).items()}


def _action(x: jax.Array, start: ActionParams, problem):  # noqa: ANN001, ANN202
    n_a = problem.system.n_actuated
    return params_to_action(start._replace(skew=x.reshape(n_a, n_a)), problem)


@jax.jit
def _negative_crash(x: jax.Array, start: ActionParams, problem) -> jax.Array:  # noqa: ANN001
    return -crash_score(problem.system, _action(x, start, problem))


_negative_crash_grad = jax.jit(jax.grad(_negative_crash))


@jax.jit
def _slides(x: jax.Array, start: ActionParams, problem) -> jax.Array:  # noqa: ANN001
    """Every sliding score; 1 for the other contacts (constant, so never active)."""
    system = problem.system
    return jnp.where(system.sliding & system.active, slide_score(system, _action(x, start, problem)), 1.0)


_slides_jacobian = jax.jit(jax.jacfwd(_slides))


@jax.jit
def _force_margin(x: jax.Array, start: ActionParams, problem):  # noqa: ANN001, ANN202
    """The margin LP's best smallest engaging / sticking margin and its command."""
    best = margin_force_command(problem.system, _action(x, start, problem), problem.min_normal_force,
                                max_force=problem.force_limit)
    return jnp.where(best.in_equilibrium, best.margin, -jnp.inf), best.b_D


def constrained_max_crash(problem, starts: list[ActionParams], with_forces: bool = False):  # noqa: ANN001, ANN201
    """The largest ``S_crash`` SLSQP reaches with every ``S_slide >= -1e-9`` (and, with
    ``with_forces``, the margin LP's margin ``>= 0``; its Jacobian by finite differences),
    the action there (with ``with_forces``, ``b_D`` is the margin LP's), and how many
    starts ended feasible."""
    constraints = [dict(type="ineq", fun=lambda x, s: np.asarray(_slides(x, s, problem)),
                        jac=lambda x, s: np.asarray(_slides_jacobian(x, s, problem)))]
    if with_forces:
        constraints.append(dict(type="ineq", fun=lambda x, s: np.atleast_1d(float(_force_margin(x, s, problem)[0]))))
    best, best_action, feasible = -np.inf, None, 0
    for start in starts:
        x0 = np.zeros(problem.system.n_actuated ** 2)
        if not np.isfinite(float(_negative_crash(x0, start, problem))):
            continue
        result = scipy.optimize.minimize(
            lambda x: float(_negative_crash(x, start, problem)), x0,
            jac=lambda x: np.asarray(_negative_crash_grad(x, start, problem)), method="SLSQP",
            constraints=[dict(c, args=(start,)) for c in constraints], options=dict(maxiter=300, ftol=1e-12),
        )
        crash = -float(_negative_crash(result.x, start, problem))
        ok = float(np.min(_slides(result.x, start, problem))) >= -1e-9
        if with_forces:
            margin, b_D = _force_margin(result.x, start, problem)
            ok = ok and float(margin) >= 0
        if ok and np.isfinite(crash):
            feasible += 1
            if crash > best:
                action = _action(jnp.asarray(result.x), start, problem)
                best, best_action = crash, dataclasses.replace(action, b_D=b_D) if with_forces else action
    return best, best_action, feasible


def main(argv: list[str] | None = None) -> int:
    parser = misses_parser(__doc__.splitlines()[0], 64, "random frames ascended on min(S_crash, S_slide), then SLSQP")
    args = parser.parse_args(argv)
    d = args.dims
    data, problems = load_results(args.results, d, args.seed)
    misses = np.where(data["ours_crash"] < data["ochs_crash"] - TARGET_GAP)[0]
    lines = [f"d={d}: {misses.size} problems with ours' S_crash < OCHS's - {TARGET_GAP:g}",
             f"starts per problem: ours (search, key 0), OCHS, {args.ascents} random frames ascended {args.ascent_steps} steps;"
             " SLSQP: max S_crash subject to every S_slide >= 0",
             "problem | ours crash | OCHS crash, min slide | constrained max crash (feasible starts) | force margin there"
             " | constrained max - (OCHS - 1e-3) | verdict"]
    rows = []
    solver = optimize.default_solver()
    for i in misses:
        problem = to_problem(problems[i], FORCE_LIMIT, MIN_NORMAL_FORCE)
        baseline = ochs(problem).action
        ours = optimize.search(problem, jax.random.key(0), 4, WEIGHTS, solver).action
        ascended = velocity_ascent(problem, jax.random.split(jax.random.key(args.seed + 1), args.ascents), args.ascent_steps)
        starts = [params_from_action(problem, ours), params_from_action(problem, baseline)]
        starts += [params_from_action(problem, jax.tree.map(lambda x, k=k: x[k], ascended)) for k in range(args.ascents)]
        best, action, feasible = constrained_max_crash(problem, starts)
        margin = float(force_bound(problem.system, action)) if action is not None else float("-inf")
        target = float(data["ochs_crash"][i]) - TARGET_GAP
        row = dict(problem=int(i), ours_crash=float(data["ours_crash"][i]), ochs_crash=float(data["ochs_crash"][i]),
                   ochs_slide=float(data["ochs_slide"][i]), constrained_max=best, feasible_starts=feasible,
                   starts=len(starts), force_margin=margin, gap=best - target)
        if best < target:
            verdict = "conflict: no slide-feasible command found meets the target"
        elif margin > 0:
            verdict = "reachable: a slide-feasible command meets it, with positive force margin"
        else:
            # The relaxation's best needs forces it cannot have: add the margin LP as a
            # constraint (slow: its Jacobian by finite differences), from ours and OCHS.
            forced, forced_action, _ = constrained_max_crash(problem, starts[:2], with_forces=True)
            positive = forced_action is not None and summary(jaxscore.scores(problem.system, forced_action))["positive"]
            row.update(with_forces_max=forced, with_forces_all_positive=positive, gap_with_forces=forced - target)
            met = positive and forced >= target
            verdict = ("reachable: an all-positive action meets it" if met else
                       "conflict: slide-feasible commands meet it, but none found with positive force margin")
        row["verdict"] = verdict
        extra = f" | with forces {row['with_forces_max']:.5f} ({row['gap_with_forces']:+.5f})" if "with_forces_max" in row else ""
        lines.append(f"{i:4d} | {row['ours_crash']:.5f} | {row['ochs_crash']:.5f}, {row['ochs_slide']:+.4f} | {best:.5f} ({feasible}/{len(starts)})"
                     f" | {margin:+.4g} | {row['gap']:+.5f}{extra} | {verdict}")
        rows.append(row)
        print(lines[-1], flush=True)
        # Each problem's shapes compile every function anew; without this the JIT's
        # code mappings pile up until LLVM cannot map more (vm.max_map_count).
        jax.clear_caches()
    verdicts = [r["verdict"].split(":")[0] for r in rows]
    lines.append("verdicts: " + ", ".join(f"{v} {verdicts.count(v)}" for v in sorted(set(verdicts))))
    print(lines[-1])
    if args.out:
        write_results(args.out, {"dims": d, "ascents": args.ascents, "ascent_steps": args.ascent_steps, "misses": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: cost of one objective evaluation, and of its force and sliding solves, per instance.

The force solve of the optimizer (:mod:`optimize._equilibrium`, the action-independent
part done once per problem, then an ``eigh`` of the small Gram ``M M^T``) against the
core's full pseudo-inverse (:func:`jaxscore._nominal.nominal_forces`) and against the
same reduced solve by an SVD of ``M`` (the optimizer's before the seventh session); the sliding scores from the problem's
``N^+`` (:mod:`optimize._velocity`) against the core's SVD of ``Lambda``
(:func:`jaxscore.slide_score`); value and gradient, side by side in one process on the
same batch of random Table-I problems (one shape group); and the whole objective's
value and ``value_and_grad``.

Usage::

    .venv/bin/python benchmarks/bench_objective.py --out benchmarks/results/objective_cpu
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxscore._nominal import nominal_forces  # noqa: E402
from jaxscore._scores import slide_score  # noqa: E402
from optimize._equilibrium import least_norm_contact_forces  # noqa: E402
from optimize._frames import params_to_action, random_params  # noqa: E402
from optimize._velocity import slide_scores  # noqa: E402
from optimize._objective import Weights, feasibility_penalty, feasible, objective_from_terms, terms_at  # noqa: E402
from optimize.random_problems import batch_problems, random_problem  # noqa: E402
from jaxscore import _linalg  # noqa: E402
from _results import write_results  # noqa: E402  (benchmarks/_results.py, beside this script)

WEIGHTS = Weights(crash=1.0, barrier=1e-5)


def _loss(params, problem):  # noqa: ANN001, ANN202
    terms = terms_at(params, problem, WEIGHTS)
    return jnp.where(feasible(terms), -objective_from_terms(terms, WEIGHTS), feasibility_penalty(terms))


def _full_forces(params, problem):  # noqa: ANN001, ANN202
    return nominal_forces(problem.system, params_to_action(params, problem))[0]


def _reduced_forces(params, problem):  # noqa: ANN001, ANN202
    action = params_to_action(params, problem)
    return least_norm_contact_forces(
        problem.system, action, problem.force_particular, problem.force_null_projector, problem.force_cutoff
    )


def svd_forces(system, action, particular, null_projector, cutoff):  # noqa: ANN001, ANN201
    """The reduced force solve before the seventh session: ``x_0 + P M^+ r``, ``M^+`` by an SVD of ``M``."""
    l, d, n = system.jacobian.shape
    contacts = l * d
    direction = action.D[:, n - system.n_actuated :]
    free = direction @ null_projector[contacts:, :]
    rhs = action.b_D - direction @ particular[contacts:]
    solution = particular + null_projector @ (_linalg.pinv_with_cutoff(free, cutoff) @ rhs)
    return solution[:contacts].reshape(l, d)


def _reduced_svd_forces(params, problem):  # noqa: ANN001, ANN202
    action = params_to_action(params, problem)
    return svd_forces(problem.system, action, problem.force_particular, problem.force_null_projector, problem.force_cutoff)


def _core_slide(params, problem):  # noqa: ANN001, ANN202
    return slide_score(problem.system, params_to_action(params, problem))


def _natural_pinv_slide(params, problem):  # noqa: ANN001, ANN202
    return slide_scores(problem.system, params_to_action(params, problem), problem.natural_pinv, problem.natural_projector)


def _squared(fn):  # noqa: ANN001, ANN202
    return lambda p, q: jnp.sum(fn(p, q) ** 2)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--cases", default="2:2,3:1,3:3", help="d:n_fingers pairs")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    report: dict = {"machine": f"{platform.machine()} cpus={os.cpu_count()} load1_start={os.getloadavg()[0]:.1f}",
                    "jax": jax.__version__, "count": args.count, "cases": {}}
    lines = [report["machine"]]
    for case in args.cases.split(","):
        d, fingers = (int(x) for x in case.split(":"))
        rng = np.random.default_rng(0)
        problems: list = []
        while len(problems) < args.count:  # one shape group: the first (n_a, n_av) drawn
            p = random_problem(rng, d, fingers)
            if not problems or (p.n_actuated, p.n_av) == (problems[0].n_actuated, problems[0].n_av):
                problems.append(p)
        batch = batch_problems(problems, force_limit=100.0, min_normal_force=0.1)
        params = jax.vmap(random_params)(batch, jax.random.split(jax.random.key(0), args.count))
        fns = {
            "forces_full_pinv": jax.vmap(_full_forces),
            "forces_reduced_svd": jax.vmap(_reduced_svd_forces),
            "forces_reduced": jax.vmap(_reduced_forces),
            "forces_full_pinv_grad": jax.vmap(jax.grad(_squared(_full_forces))),
            "forces_reduced_svd_grad": jax.vmap(jax.grad(_squared(_reduced_svd_forces))),
            "forces_reduced_grad": jax.vmap(jax.grad(_squared(_reduced_forces))),
            "slide_core_svd": jax.vmap(_core_slide),
            "slide_natural_pinv": jax.vmap(_natural_pinv_slide),
            "slide_core_svd_grad": jax.vmap(jax.grad(_squared(_core_slide))),
            "slide_natural_pinv_grad": jax.vmap(jax.grad(_squared(_natural_pinv_slide))),
            "objective": jax.vmap(_loss),
            "objective_value_and_grad": jax.vmap(jax.value_and_grad(_loss)),
        }
        rows = {}
        for name, fn in fns.items():
            compiled = jax.jit(fn).lower(params, batch).compile()
            jax.block_until_ready(compiled(params, batch))
            times = []
            for _ in range(5):
                start = time.perf_counter()
                jax.block_until_ready(compiled(params, batch))
                times.append(time.perf_counter() - start)
            rows[name] = {"us_per_instance_median": 1e6 * float(np.median(times)) / args.count, "load1": os.getloadavg()[0]}
        shape = f"d={d} fingers={fingers} jacobian {tuple(batch.system.jacobian.shape[1:])} n_av={problems[0].n_av}"
        report["cases"][shape] = rows
        lines.append(shape)
        for name, row in rows.items():
            lines.append(f"  {name:26s} {row['us_per_instance_median']:8.1f} us/instance  load {row['load1']:.1f}")
        lines.append(f"  ratio full/reduced: value {rows['forces_full_pinv']['us_per_instance_median'] / rows['forces_reduced']['us_per_instance_median']:.1f}x, "
                     f"gradient {rows['forces_full_pinv_grad']['us_per_instance_median'] / rows['forces_reduced_grad']['us_per_instance_median']:.1f}x")
        lines.append(f"  ratio reduced svd/eigh: value {rows['forces_reduced_svd']['us_per_instance_median'] / rows['forces_reduced']['us_per_instance_median']:.1f}x, "
                     f"gradient {rows['forces_reduced_svd_grad']['us_per_instance_median'] / rows['forces_reduced_grad']['us_per_instance_median']:.1f}x")
        lines.append(f"  ratio slide svd/natural_pinv: value {rows['slide_core_svd']['us_per_instance_median'] / rows['slide_natural_pinv']['us_per_instance_median']:.1f}x, "
                     f"gradient {rows['slide_core_svd_grad']['us_per_instance_median'] / rows['slide_natural_pinv_grad']['us_per_instance_median']:.1f}x")
        print("\n".join(lines[-(len(rows) + 4):]), flush=True)
    if args.out:
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

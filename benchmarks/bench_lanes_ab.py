"""Benchmark: the lane solves of one shape group before and after this commit's two speed-ups, interleaved in one process.

This machine's speed drifts by tens of percent within minutes, so two whole
benchmark runs one after another do not compare. Here the three variants solve the
same lanes (the same starts, computed once) and are timed in turn, three times each:

* before: the core's sliding score (an SVD of ``Lambda`` per evaluation) and the
  feasibility phase limited only by ``max_steps`` (100);
* ``N^+`` slide: :mod:`optimize._velocity`'s ``Lambda^+`` from the problem's ``N^+``;
* new default: that, and ``feasibility_steps = 40`` (:func:`optimize.default_solver`).

The "before" objective is traced with :func:`optimize._objective.slide_scores`
patched to the core's :func:`jaxscore.slide_score`, so one process holds both.

Usage::

    .venv/bin/python benchmarks/bench_lanes_ab.py | tee benchmarks/results/lanes_ab_cpu.txt
"""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import optimize._objective as objective_module  # noqa: E402
from bench_search_parts import as_lanes, shape_group  # noqa: E402  (beside this script)
from jaxscore._scores import slide_score  # noqa: E402
from optimize._lanes import solve_lanes  # noqa: E402
from optimize._solve import _DEFAULT_STOPPING, make_solver  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function
RESTARTS = 4
GROUPS = [(2, (9, 1)), (3, (6, 1)), (3, (18, 1))]  # (d, (n_a, n_av)) of bench_optimize's draw


def _core_slide(system, action, natural_pinv, natural_projector):  # noqa: ANN001, ANN202, ARG001
    return slide_score(system, action)


def main() -> int:
    weights = bench_optimize.WEIGHTS
    before_stopping = dict(_DEFAULT_STOPPING, feasibility_steps=100)
    # Distinct make_solver calls (keyword vs positional max_steps: separate cache
    # entries), so each variant compiles its own step.
    variants = {
        "before (core slide, feasibility 100)": (make_solver("lbfgs", max_steps=100, **before_stopping), True),
        "N+ slide, feasibility 100": (make_solver("lbfgs", 100, **before_stopping), False),
        "N+ slide, feasibility 40 (new default)": (make_solver("lbfgs", 100, **_DEFAULT_STOPPING), False),
    }
    for d, key in GROUPS:
        problems, batch = shape_group(d, key)
        count = len(problems)
        starts = search_module._batch_starts(batch, jax.random.split(jax.random.key(0), count), RESTARTS, True)
        lanes, lane_problem = as_lanes(starts, count, RESTARTS)

        def run(solver):  # noqa: ANN001, ANN202
            return jax.block_until_ready(solve_lanes(batch, lane_problem, lanes, weights, solver, width=count * RESTARTS))

        finals = {}
        for name, (solver, core) in variants.items():  # the first call compiles
            original = objective_module.slide_scores
            if core:
                objective_module.slide_scores = _core_slide
            try:
                finals[name] = run(solver)
            finally:
                objective_module.slide_scores = original
        times: dict = {name: [] for name in variants}
        for _ in range(3):
            for name, (solver, _) in variants.items():
                start = time.perf_counter()
                run(solver)
                times[name].append(time.perf_counter() - start)
        print(f"d={d} n_a,n_av={key}, {count} problems x {RESTARTS} restarts, lanes only (starts shared), median of 3 interleaved:", flush=True)
        base = np.median(times[next(iter(variants))])
        for name in variants:
            steps = np.asarray(finals[name].step)
            median = np.median(times[name])
            print(f"   {name:40s} {1e3 * median / count:6.1f} ms/problem  x{base / median:.2f}  mean lane steps {steps.mean():.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: the lane solves of one shape group before and after a speed-up, interleaved in one process.

This machine's speed drifts by tens of percent within minutes, so two whole
benchmark runs one after another do not compare. Here the variants solve the
same lanes (the same starts, computed once) and are timed in turn, ``--rounds`` times
each (3 by default); each variant's ratio to the first is also taken within each
round (the rounds' ratios, then their median).

``--compare slide`` (the sixth session's two speed-ups):

* before: the core's sliding score (an SVD of ``Lambda`` per evaluation) and the
  feasibility phase limited only by ``max_steps`` (100);
* ``N^+`` slide: :mod:`optimize._velocity`'s ``Lambda^+`` from the problem's ``N^+``;
* new default: that, and ``feasibility_steps = 40`` (:func:`optimize.default_solver`).

``--compare forces`` (the seventh session's): the force solve of
:mod:`optimize._equilibrium` by an SVD of ``M = D_a P_a`` (before) and by an
``eigh`` of ``M M^T`` (now), both with :func:`optimize.default_solver`.

``--compare free`` (the nineteenth session's): the optimizer state over all of
``ActionParams`` (before: the chart's constant ``base`` too, whose gradient is
zero) and over ``(skew, force)`` alone (the nineteenth session's ``_free``, patched
in since the twenty-first's). The two give bitwise the same lanes; the script
checks that.

``--compare upper`` (twentieth session's candidate, in the library since the
twenty-first): L-BFGS on all of ``skew`` (before, patched in) and on its strict
upper triangle (now, ``optimize._solve._free``: ``v = (X_ij - X_ji) / sqrt(2)``,
``i < j``). ``X`` stays antisymmetric from ``X = 0`` (its gradient is), and
``X -> v`` is an isometry of the antisymmetric matrices, which L-BFGS commutes
with: the same iterates in exact arithmetic, with half the memory. The script
reports how far the lanes moved by rounding.

``--compare closed`` (twenty-third session): the LAPACK calls of the smallest
shapes (the singular value and pseudo-inverse of a one-row ``C``-sized matrix, the
``2 x 2`` and ``3 x 3`` Grams of a planar or spatial contact's ``K K^T`` and of a
small force Gram) before (``jnp.linalg.svd`` / ``eigh``, patched in) and now
(``jaxscore._linalg``'s closed forms and ``3 x 3`` Jacobi). The script reports how far the lanes moved by rounding.
``--groups`` replaces the default shape groups (``d:n_a,n_av`` each).

A "before" objective or step is traced with the function it replaces patched into
:mod:`optimize._objective` or :mod:`optimize._solve`, so one process holds both.

Usage::

    .venv/bin/python benchmarks/bench_lanes_ab.py --compare forces | tee -a benchmarks/results/lanes_ab_cpu.txt
"""

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import optimize._objective as objective_module  # noqa: E402
from jaxscore import _linalg  # noqa: E402
import optimize._solve as solve_module  # noqa: E402
from bench_objective import svd_forces  # noqa: E402  (beside this script)
from bench_search_parts import as_lanes, shape_group  # noqa: E402  (beside this script)
from jaxscore._scores import slide_score  # noqa: E402
from optimize._lanes import solve_lanes  # noqa: E402
from optimize._solve import _DEFAULT_STOPPING, make_solver  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function
RESTARTS = 4
GROUPS = [(2, (9, 1)), (3, (6, 1)), (3, (18, 1))]  # (d, (n_a, n_av)) of bench_optimize's draw


def _core_slide(system, action, natural_pinv, natural_projector):  # noqa: ANN001, ANN202, ARG001
    return slide_score(system, action)


def _with_all(params, free):  # noqa: ANN001, ANN202
    return free._replace(base=params.base)  # as the step kept base before


def _whole_free(params):  # noqa: ANN001, ANN202
    return params.skew, params.force  # the nineteenth session's _free: all of skew


def _whole_with_free(params, free):  # noqa: ANN001, ANN202
    return params._replace(skew=free[0], force=free[1])


def _lapack_pinv_with_cutoff(a, cutoff):  # noqa: ANN001, ANN202  (every shape through the SVD, as before)
    m, n = a.shape
    return jax.numpy.zeros((n, m), a.dtype) if m == 0 or n == 0 else _linalg._pinv_with_cutoff_svd(a, cutoff)


def _lapack_singular_values(a):  # noqa: ANN001, ANN202
    return jax.numpy.zeros((0,), a.dtype) if 0 in a.shape else _linalg._singular_values_svd(a)


LAPACK = {
    (_linalg, "singular_values"): _lapack_singular_values,
    (_linalg, "_pinv_with_cutoff"): _lapack_pinv_with_cutoff,
    (_linalg, "_psd_range_projector_and_pinv"): _linalg._psd_range_projector_and_pinv_eigh,
}

WHOLE_SKEW = {(solve_module, "_free"): _whole_free, (solve_module, "_with_free"): _whole_with_free}


def _variants(compare: str) -> dict:
    """name -> (solver, {(module, attribute): replacement while tracing})."""
    # Distinct make_solver calls (keyword vs positional max_steps: separate cache
    # entries), so each variant compiles its own step.
    if compare == "slide":
        before_stopping = dict(_DEFAULT_STOPPING, feasibility_steps=100)
        return {
            "before (core slide, feasibility 100)": (
                make_solver("lbfgs", max_steps=100, **before_stopping), {(objective_module, "slide_scores"): _core_slide}
            ),
            "N+ slide, feasibility 100": (make_solver("lbfgs", 100, **before_stopping), {}),
            "N+ slide, feasibility 40 (new default)": (make_solver("lbfgs", 100, **_DEFAULT_STOPPING), {}),
        }
    if compare == "free":
        return {
            "before (optimizer state over base too)": (
                make_solver("lbfgs", max_steps=100, **_DEFAULT_STOPPING),
                {(solve_module, "_free"): lambda params: params, (solve_module, "_with_free"): _with_all},
            ),
            "skew and force only": (make_solver("lbfgs", 100, **_DEFAULT_STOPPING), WHOLE_SKEW),
        }
    if compare == "closed":
        return {
            "before (LAPACK for vectors, 2x2, 3x3 Grams)": (make_solver("lbfgs", max_steps=100, **_DEFAULT_STOPPING), LAPACK),
            "closed forms, Jacobi (new)": (make_solver("lbfgs", 100, **_DEFAULT_STOPPING), {}),
        }
    if compare == "upper":
        return {
            "before (L-BFGS on all of skew)": (make_solver("lbfgs", max_steps=100, **_DEFAULT_STOPPING), WHOLE_SKEW),
            "strict upper triangle (new)": (make_solver("lbfgs", 100, **_DEFAULT_STOPPING), {}),
        }
    return {
        "before (SVD of M)": (
            make_solver("lbfgs", max_steps=100, **_DEFAULT_STOPPING), {(objective_module, "least_norm_contact_forces"): svd_forces}
        ),
        "eigh of M M^T (new)": (make_solver("lbfgs", 100, **_DEFAULT_STOPPING), {}),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", choices=("slide", "forces", "free", "upper", "closed"), default="forces")
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds (each variant once per round)")
    parser.add_argument("--groups", default=None, help="shape groups, e.g. '2:6,1 3:18,1' (default: %s)" % GROUPS)
    args = parser.parse_args(argv)
    groups = GROUPS if args.groups is None else [
        (int(d), tuple(int(x) for x in key.split(","))) for d, key in (item.split(":") for item in args.groups.split())
    ]
    weights = bench_optimize.WEIGHTS
    variants = _variants(args.compare)
    print(f"# {' '.join(sys.argv)}, {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}, load1 {_load():.2f} at start", flush=True)
    for d, key in groups:
        problems, batch = shape_group(d, key)
        count = len(problems)
        starts = search_module._batch_starts(batch, jax.random.split(jax.random.key(0), count), RESTARTS, True)
        lanes, lane_problem = as_lanes(starts, count, RESTARTS)

        def run(solver):  # noqa: ANN001, ANN202
            return jax.block_until_ready(solve_lanes(batch, lane_problem, lanes, weights, solver, width=count * RESTARTS))

        finals = {}
        for name, (solver, patches) in variants.items():  # the first call compiles
            originals = {(module, attr): getattr(module, attr) for module, attr in patches}
            for (module, attr), replacement in patches.items():
                setattr(module, attr, replacement)
            try:
                finals[name] = run(solver)
            finally:
                for (module, attr), original in originals.items():
                    setattr(module, attr, original)
        times: dict = {name: [] for name in variants}
        for _ in range(args.rounds):
            for name, (solver, _) in variants.items():
                start = time.perf_counter()
                run(solver)
                times[name].append(time.perf_counter() - start)
        print(f"d={d} n_a,n_av={key}, {count} problems x {RESTARTS} restarts, lanes only (starts shared), median of {args.rounds} interleaved:",
              flush=True)
        first = np.asarray(times[next(iter(variants))])
        for name in variants:
            steps = np.asarray(finals[name].step)
            median = np.median(times[name])
            ratios = first / np.asarray(times[name])  # within each round
            print(f"   {name:40s} {1e3 * median / count:6.1f} ms/problem  x{np.median(first) / median:.2f}  mean lane steps {steps.mean():.1f}"
                  f"  rounds x{' '.join(f'{r:.2f}' for r in ratios)} (median x{np.median(ratios):.2f})", flush=True)
        names = list(variants)
        a, b = finals[names[0]], finals[names[1]]
        same_phase = np.asarray(a.best_phase) == np.asarray(b.best_phase)  # lane by lane
        if args.compare in ("upper", "closed"):  # how far rounding moved the lanes
            both = same_phase & (np.asarray(a.best_phase) == 1)
            gap = np.abs(np.asarray(a.best_value) - np.asarray(b.best_value))[both]
            same_steps = np.mean(np.asarray(a.step) == np.asarray(b.step))
            print(f"   lanes ending in the same phase: {100 * np.mean(same_phase):.1f} %, same steps {100 * same_steps:.1f} %;"
                  f" barrier-phase loss gap median {np.median(gap) if gap.size else 0:.1e}, max {np.max(gap) if gap.size else 0:.1e}"
                  f" ({gap.size} lanes); load1 {_load():.2f}", flush=True)
        if args.compare == "forces":  # same results? (the best phase of each lane)
            print(f"   lanes ending in the same phase: {100 * np.mean(same_phase):.1f} %; load1 {_load():.2f}", flush=True)
        if args.compare == "free":  # bitwise the same lanes?
            fields = ("best_params", "best_value", "best_phase", "step", "params", "value", "done")
            same = all(
                np.array_equal(np.asarray(x), np.asarray(y))
                for other in names[1:]
                for field in fields
                for x, y in zip(
                    jax.tree.leaves(getattr(finals[names[0]], field)), jax.tree.leaves(getattr(finals[other], field)), strict=True
                )
            )
            print(f"   bitwise the same lanes ({', '.join(fields)}): {same}; load1 {_load():.2f}", flush=True)
    return 0


def _load() -> float:
    with open("/proc/loadavg") as f:
        return float(f.read().split()[0])


if __name__ == "__main__":
    sys.exit(main())

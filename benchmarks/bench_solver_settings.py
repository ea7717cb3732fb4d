"""Solver settings side by side: L-BFGS (old and new defaults) and Adam on one batch.

Not a test. One process, one batch of random planar problems after ICRA 2021 Table I
(:mod:`optimize.random_problems`, one shape group), ``optimize.search`` with the same
restarts and weights as ``bench_optimize.py``; each setting is compiled (ahead of
time, or by a first call for ``search_batch``'s lane schedule) and timed on the
whole batch (amortized) and on one problem. Quality is compared
per problem with the first setting's S_crash.

Usage::

    .venv/bin/python benchmarks/bench_solver_settings.py --out benchmarks/results/solver_settings_cpu
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optimize._objective import Weights  # noqa: E402
from optimize._solve import RESULTS, default_solver, fast_solver, make_solver  # noqa: E402
from optimize.random_problems import batch_problems, random_problem  # noqa: E402
from optimize.search import search, search_batch  # noqa: E402
from _results import write_results  # noqa: E402  (benchmarks/_results.py, beside this script)

WEIGHTS = Weights(crash=1.0, engage=0.0, stick=0.0, slide=0.0, barrier=1e-5)
SETTINGS = {
    # optax.lbfgs() defaults (zoom line search of up to 20 evaluations), 100 steps:
    # the default before this benchmark existed.
    "lbfgs_100_ls20": dict(method="lbfgs", max_steps=100, linesearch_steps=20),
    "lbfgs_40_ls5 (previous default)": dict(method="lbfgs", max_steps=40, linesearch_steps=5),
    # No line search: whole L-BFGS steps, accepted only if they lower the loss.
    "lbfgs_40_ls0": dict(method="lbfgs", max_steps=40, linesearch_steps=0),
    "lbfgs_100_ls0 (default)": dict(method="lbfgs", max_steps=100, linesearch_steps=0),
    # No step at all: the fixed cost (starts, force QPs, OCHS, final exact scoring).
    "no_steps": dict(method="lbfgs", max_steps=0, linesearch_steps=0),
    "adam_100_lr0.1": dict(method="adam", max_steps=100, learning_rate=0.1),
    "adam_50_lr0.1": dict(method="adam", max_steps=50, learning_rate=0.1),
    "adam_25_lr0.1": dict(method="adam", max_steps=25, learning_rate=0.1),
    # Fewer restarts (OCHS plus one random start; OCHS alone) and steps: toward the 1 ms target.
    "adam_25_lr0.1_restarts2": dict(method="adam", max_steps=25, learning_rate=0.1, restarts=2),
    "adam_15_lr0.1_restarts1": dict(method="adam", max_steps=15, learning_rate=0.1, restarts=1),
    # The lane schedule (optimize.search_batch) and the stopping rules, side by side:
    # the solver of the row above "(default)" before the stopping rules, by chunks and
    # by lanes, then the new default and fast_solver() by lanes.
    "lbfgs_100_ls0_rtol1e-8 (chunks)": dict(method="lbfgs", max_steps=100, linesearch_steps=0, rtol=1e-8),
    "lbfgs_100_ls0_rtol1e-8 (lanes)": dict(method="lbfgs", max_steps=100, linesearch_steps=0, rtol=1e-8, schedule="lanes"),
    "default_solver() (lanes)": dict(solver="default", schedule="lanes"),
    "default_solver() (chunks)": dict(solver="default"),
    "fast_solver() (lanes)": dict(solver="fast", schedule="lanes"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=32)
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--settings", default=",".join(SETTINGS), help="comma-separated names; the first is the reference")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    problems: list = []
    while len(problems) < args.count:  # one shape group: d = 2, one finger, the first n_av drawn
        p = random_problem(rng, 2, 1)
        if not problems or p.n_av == problems[0].n_av:
            problems.append(p)
    batch = batch_problems(problems, force_limit=100.0, min_normal_force=0.1)
    keys = jax.random.split(jax.random.key(0), args.count)
    report: dict = {
        "machine": f"{platform.machine()} cpus={os.cpu_count()} load1_start={os.getloadavg()[0]:.1f}",
        "jax": jax.__version__, "count": args.count, "restarts": args.restarts, "settings": {},
    }
    reference = None
    lines = [report["machine"]]
    for name in args.settings.split(","):
        setting = dict(SETTINGS[name])
        restarts = setting.pop("restarts", args.restarts)
        schedule = setting.pop("schedule", "chunks")
        named = setting.pop("solver", None)
        solver = {"default": default_solver, "fast": fast_solver}[named]() if named else make_solver(**setting)

        def run(p, k, solver=solver, restarts=restarts):  # noqa: ANN001, ANN202
            best = jax.vmap(lambda q, kk: search(q, kk, restarts, WEIGHTS, solver))(p, k)
            return best.scores.crash, best.status, best.steps

        start = time.perf_counter()
        one = jax.tree.map(lambda x: x[:1], batch)
        compiled_one = jax.jit(run).lower(one, keys[:1]).compile()
        if schedule == "lanes":  # search_batch: not one jitted function; the first call compiles
            def compiled(p, k, solver=solver, restarts=restarts):  # noqa: ANN001, ANN202
                best = search_batch(p, jax.random.key(0), restarts, WEIGHTS, solver, chunk_size=args.count, progress=False)
                return best.scores.crash, best.status, best.steps
        else:
            compiled = jax.jit(run).lower(batch, keys).compile()
        jax.block_until_ready(compiled(batch, keys))
        compile_s = time.perf_counter() - start
        batch_s = []
        for _ in range(2):
            start = time.perf_counter()
            crash, status, steps = jax.block_until_ready(compiled(batch, keys))
            batch_s.append(time.perf_counter() - start)
        jax.block_until_ready(compiled_one(one, keys[:1]))
        single_s = []
        for _ in range(3):
            start = time.perf_counter()
            jax.block_until_ready(compiled_one(one, keys[:1]))
            single_s.append(time.perf_counter() - start)
        crash, status = np.asarray(crash), np.asarray(status)
        ok = np.isin(status, [RESULTS.successful, RESULTS.max_steps_reached])
        if reference is None:
            reference = (crash, ok)
        row = {
            "amortized_ms_per_problem": 1e3 * min(batch_s) / args.count,
            "single_problem_ms": 1e3 * min(single_s),
            "compile_s": compile_s,
            "feasible_count": int(ok.sum()),
            "converged_count": int(np.sum(status == RESULTS.successful)),
            "median_crash": float(np.median(crash)),
            "crash_ge_first_minus_1e-3_share": float(np.mean(crash >= reference[0] - 1e-3)),
            "crash_ge_first_minus_1e-3_share_where_first_feasible": float(np.mean((crash >= reference[0] - 1e-3)[reference[1]])),
            "mean_steps": float(np.mean(np.asarray(steps))),
            "restarts": restarts,
            "load1": os.getloadavg()[0],
        }
        report["settings"][name] = row
        lines.append(f"{name:24s} {row['amortized_ms_per_problem']:8.1f} ms/problem (batch of {args.count})  "
                     f"{row['single_problem_ms']:7.1f} ms single  compile {compile_s:5.1f} s  feasible {row['feasible_count']}"
                     f"/{args.count}  converged {row['converged_count']}  crash>=first-1e-3 {row['crash_ge_first_minus_1e-3_share']:.2f}"
                     f"  load {row['load1']:.1f}")
        print(lines[-1], flush=True)
    if args.out:
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

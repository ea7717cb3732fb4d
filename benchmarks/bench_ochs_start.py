"""Benchmark: the OCHS start computing only the force command it keeps.

The search's first start is OCHS's velocity command with either the margin LP's
force command or OCHS's own (its force QP). ``optimize.search._ochs_start`` chooses
by two ``lax.cond``s: a problem certified infeasible skips the LP, one that takes
the LP's command skips the QP. This compares it with computing both and choosing
(``_both``, what the search did before), interleaved in one process on
``bench_optimize.py``'s problems (same draw, budget and weights):

* the start alone (one problem, jitted), median over the group's first ``--single``
  certified problems, and over its first ``--single`` others;
* the start over the whole group (``vmap`` of the lazy start, conds and all: both
  branches run; ``search_batch`` uses ``lazy=False`` since this measurement);
* ``search`` alone, both ways, each compiled on its own: median times, and whether
  status and S_crash agree on every timed problem.

Usage::

    .venv/bin/python benchmarks/bench_ochs_start.py --dims 2 --groups all --out benchmarks/results/ochs_start_cpu_d2
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import unittest.mock

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, WEIGHTS, _draw_groups  # noqa: E402
from _results import write_results  # noqa: E402
from optimize._frames import params_from_action  # noqa: E402
from optimize._solve import default_solver  # noqa: E402
from optimize.baselines import ochs  # noqa: E402
from optimize.goal import forces_infeasible  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function


def _both(problem, key):  # noqa: ANN001, ANN202
    """The OCHS start as before: OCHS with its QP forces, then the margin LP's command where positive."""
    own = ochs(problem).action
    own = dataclasses.replace(own, b_D=search_module._inside_budget(own.b_D, problem))
    return search_module._with_margin_force(problem, params_from_action(problem, own, key))


def _ms(call, repeats: int = 5) -> float:  # noqa: ANN001
    jax.block_until_ready(call())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def run_group(problems: list, args: argparse.Namespace) -> dict:
    batch = batch_problems(problems, force_limit=FORCE_LIMIT, min_normal_force=MIN_NORMAL_FORCE)
    count = len(problems)
    keys = jax.random.split(jax.random.key(args.seed), count)
    first = jax.tree.map(lambda x: x[0], batch)
    solver = default_solver()
    starts = {"new": search_module._ochs_start, "old": _both}
    start_alone = {name: jax.jit(fn) for name, fn in starts.items()}
    start_group = {name: jax.jit(jax.vmap(fn)) for name, fn in starts.items()}
    searches = {}
    for name, fn in starts.items():
        # search is traced whole by this jit, so patching the start during lowering fixes it in the program.
        with unittest.mock.patch.object(search_module, "_ochs_start", fn):
            searches[name] = jax.jit(
                lambda p, k: search_module.search(p, k, args.restarts, WEIGHTS, solver)
            ).lower(first, keys[0]).compile()
    certified = np.asarray(jax.vmap(forces_infeasible)(batch))
    row: dict = {"count": count, "certified": int(certified.sum())}
    for name in starts:
        row[f"group_start_ms_per_problem_{name}"] = _ms(lambda name=name: start_group[name](batch, keys)) / count
    agree = True
    # The first --single certified problems and the first --single others, apart:
    # the certified ones skip the LP, the others (where the LP's command is taken) the QP.
    for kind, chosen in (("certified", np.flatnonzero(certified)), ("other", np.flatnonzero(~certified))):
        alone: dict = {f"{part}_{name}": [] for part in ("start", "search") for name in starts}
        for index in chosen[: args.single]:
            problem = jax.tree.map(lambda x: x[index], batch)
            bests = {}
            for name in starts:
                alone[f"start_{name}"].append(_ms(lambda name=name: start_alone[name](problem, keys[index])))
                alone[f"search_{name}"].append(_ms(lambda name=name: searches[name](problem, keys[index]), repeats=3))
                bests[name] = searches[name](problem, keys[index])
            agree &= int(bests["new"].status) == int(bests["old"].status)
            agree &= abs(float(bests["new"].scores.crash) - float(bests["old"].scores.crash)) <= 1e-9
        row[f"timed_{kind}"] = len(chosen[: args.single])
        for key, values in alone.items():
            row[f"alone_{kind}_{key}_ms_median"] = float(np.median(values)) if values else float("nan")
    row["agree"] = bool(agree)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--count", type=int, default=1000, help="problems drawn (as bench_optimize.py)")
    parser.add_argument("--groups", default="0,2,4", help="comma-separated shape group indices, or all")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--single", type=int, default=4, help="problems timed alone, of each kind")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    groups = _draw_groups(np.random.default_rng(args.seed), args.dims, args.count, [1, 2, 3])
    lines = [f"d={args.dims}, {args.restarts} restarts; new: _ochs_start (lax.cond), old: both force commands computed;"
             f" interleaved in one process; load1 {os.getloadavg()[0]:.2f} at start",
             "n_a n_av problems certified | start over the group, ms per problem new / old (ratio)"
             " | alone, medians over the first --single certified problems, then over the first others: start ms new / old (ratio),"
             " search ms new / old (ratio) | same status and S_crash (1e-9) on every timed problem"]
    rows = []
    indices = range(len(groups)) if args.groups == "all" else [int(i) for i in args.groups.split(",")]
    for index in indices:
        (n_a, n_av), problems = groups[index]
        row = dict(n_a=n_a, n_av=n_av, **run_group(problems, args), load1_after=os.getloadavg()[0])
        rows.append(row)
        g_new, g_old = row["group_start_ms_per_problem_new"], row["group_start_ms_per_problem_old"]
        cells = []
        for kind in ("certified", "other"):
            s_new, s_old = row[f"alone_{kind}_start_new_ms_median"], row[f"alone_{kind}_start_old_ms_median"]
            q_new, q_old = row[f"alone_{kind}_search_new_ms_median"], row[f"alone_{kind}_search_old_ms_median"]
            cells.append(f"{kind} ({row[f'timed_{kind}']}): start {s_new:.2f} / {s_old:.2f} ({s_new / s_old:.2f}x),"
                         f" search {q_new:.1f} / {q_old:.1f} ({q_new / q_old:.2f}x)")
        lines.append(f"{n_a:3d} {n_av:4d} {row['count']:8d} {row['certified']:9d} | {g_new:.3f} / {g_old:.3f} ({g_new / g_old:.2f}x)"
                     f" | {' | '.join(cells)} | {row['agree']}")
        print(lines[-1], flush=True)
    if args.out:
        write_results(args.out, {"dims": args.dims, "args": vars(args), "groups": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

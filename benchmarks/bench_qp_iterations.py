"""Benchmark: the force solves' interior-point iterations, per site, against 60 for all.

Twenty-ninth session. qpax never reports convergence at our tolerance (it floors
``s`` and ``z`` at ``sqrt(eps)``), so every solve runs its ``max_iter``. Phase 1 of
``force_command`` keeps ``_MAX_ITER = 60`` (its least-violation point on infeasible
guards still moves after 40); phase 2 and OCHS's force QP now run ``_QP_MAX_ITER``
and the margin LP of a force command ``_LP_MAX_ITER`` (``optimize/force.py``).

For each shape group of ``bench_optimize.py``'s draw (same budget and minimum
normal force), at OCHS's velocity command: the force command (``force_command`` on
the baselines' guards), OCHS's forces (``with_qp_forces``) and the margin LP's force
parameter of the OCHS start (``search._margin_force``), once with every site at 60
iterations ("before") and once with the module's counts ("after"). Reported: the
largest difference relative to ``1 + |before|`` of each (and of the margin LP's
value), and how many statuses, guard flags and margin choices differ. Where the
margin reaches its cap the LP's maximizers form a set, and the force parameter may
move along it from one iteration count to the next while the margin stays. Timed: OCHS's forces over every problem plus
the margin LP over the problems not certified infeasible (what ``search_batch``'s
starts solve), each version compiled ahead of time, 5 rounds in alternating order,
the median.

With ``--single COUNT``: also one problem's ``search`` (4 restarts, the benchmark's
weights, ``default_solver()``) alone, for the first ``COUNT`` problems of the group
not certified infeasible (the certified ones skip the solves changed here), both
versions compiled ahead of time, 5 alternating rounds; per problem the median, then
the median of the per-problem ratios.

Usage::

    .venv/bin/python benchmarks/bench_qp_iterations.py --dims 2 [--groups 9,1 6,1] [--single 12] [--out FILE]
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from optimize import force  # noqa: E402
from optimize._frames import params_from_action, params_to_action  # noqa: E402
from optimize.baselines import FRICTION_FACETS, _guard_command, ochs_velocity_command, with_qp_forces  # noqa: E402

search_module = importlib.import_module("optimize.search")
ROUNDS = 5


def _ochs_forces(problem, key):  # noqa: ANN001, ANN202
    velocity = ochs_velocity_command(problem)
    command = _guard_command(problem, velocity, FRICTION_FACETS)
    ochs = with_qp_forces(problem, velocity)
    return {"status": command.status, "command": command.b_D, "ochs": ochs.action.b_D, "guards_met": ochs.guards_met}


def _margin(problem, key):  # noqa: ANN001, ANN202
    velocity = ochs_velocity_command(problem)
    chart = params_to_action(params_from_action(problem, velocity, key), problem)
    # The LP _margin_force solves, solved once; its value is unique where its maximizer is not.
    best = search_module._start_margin_command(problem, chart)
    take, margin_force = search_module._usable_margin_force(problem, best)
    margin = best.margin
    return {"take": take, "margin": margin, "margin_force": margin_force}


def _compiled_pair(batch, keys, wanted):  # noqa: ANN001, ANN202
    jax.clear_caches()  # retrace with the module's current iteration counts
    ochs = jax.jit(jax.vmap(_ochs_forces)).lower(batch, keys).compile()
    sub = jax.tree.map(lambda x: x[wanted], (batch, keys))
    margin = jax.jit(jax.vmap(_margin)).lower(*sub).compile() if wanted.size else None
    return ochs, margin, sub


def _run(pair, batch, keys):  # noqa: ANN001, ANN202
    ochs, margin, sub = pair
    out = dict(ochs(batch, keys))
    if margin is not None:
        out.update(margin(*sub))
    return jax.block_until_ready(out)


def alternating_times(calls: dict, rounds: int = ROUNDS) -> dict:
    """Seconds per call of each of the two ``calls`` (label: a function of no
    arguments that blocks until its result is ready), ``rounds`` rounds in
    alternating order."""
    labels = tuple(calls)
    times: dict = {label: [] for label in labels}
    for r in range(rounds):
        for label in labels if r % 2 == 0 else labels[::-1]:
            start = time.perf_counter()
            calls[label]()
            times[label].append(time.perf_counter() - start)
    return times


def differences(before: dict, after: dict) -> list[str]:
    """Per output: the largest difference relative to ``1 + |before|`` (floats), or
    how many entries differ (flags)."""
    parts = []
    for name in before:
        if before[name].dtype.kind == "f":
            gap = np.max(np.abs(after[name] - before[name]) / (1.0 + np.abs(before[name])), initial=0.0)
            parts.append(f"{name} {gap:.1e}")
        else:
            parts.append(f"{name} {int(np.sum(after[name] != before[name]))} differ")
    return parts


def _single_lines(batch, keys, wanted: np.ndarray, count: int, after_counts: tuple) -> list[str]:  # noqa: ANN001
    from optimize import search
    from optimize._solve import default_solver

    rows = wanted[:count]
    take = lambda i: jax.tree.map(lambda x: x[i], batch)  # noqa: E731
    solver = default_solver()

    def one(problem, key):  # noqa: ANN001, ANN202
        best = search(problem, key, 4, bench_optimize.WEIGHTS, solver)
        return best.scores.crash, best.status

    compiled = {}
    for label, counts in (("before", (60, 60)), ("after", after_counts)):
        force._QP_MAX_ITER, force._LP_MAX_ITER = counts
        jax.clear_caches()
        compiled[label] = jax.jit(one).lower(take(rows[0]), keys[rows[0]]).compile()
    force._QP_MAX_ITER, force._LP_MAX_ITER = after_counts
    times: dict = {label: [[] for _ in rows] for label in compiled}
    for r in range(ROUNDS):
        for label in ("before", "after") if r % 2 == 0 else ("after", "before"):
            for j, i in enumerate(rows):
                problem = take(i)
                start = time.perf_counter()
                jax.block_until_ready(compiled[label](problem, keys[i]))
                times[label][j].append(time.perf_counter() - start)
    median = {label: np.array([1e3 * np.median(t) for t in times[label]]) for label in times}
    ratio = np.median(median["after"] / median["before"])
    return [
        f"    one problem's search alone, {rows.size} not certified: before {np.median(median['before']):.2f} ms, "
        f"after {np.median(median['after']):.2f} ms (median); per-problem ratio, median {ratio:.2f}"
    ]


def run_group(d: int, key: tuple[int, int], single: int = 0) -> list[str]:
    _, batch = bench_search_parts.shape_group(d, key)
    count = jax.tree.leaves(batch)[0].shape[0]
    keys = jax.random.split(jax.random.key(0), count)
    wanted = np.flatnonzero(~np.asarray(search_module._batch_forces_infeasible(batch)))
    after_counts = (force._QP_MAX_ITER, force._LP_MAX_ITER)
    pairs, outs = {}, {}
    for label, counts in (("before", (60, 60)), ("after", after_counts)):
        force._QP_MAX_ITER, force._LP_MAX_ITER = counts
        pairs[label] = _compiled_pair(batch, keys, wanted)
        outs[label] = jax.tree.map(np.asarray, _run(pairs[label], batch, keys))
    force._QP_MAX_ITER, force._LP_MAX_ITER = after_counts
    times = alternating_times({label: functools.partial(_run, pairs[label], batch, keys) for label in ("before", "after")})
    parts = differences(outs["before"], outs["after"])
    ms = {label: 1e3 * np.median(t) / count for label, t in times.items()}
    single_lines = _single_lines(batch, keys, wanted, single, after_counts) if single and wanted.size else []
    return [
        f"  group {key}: {count} problems ({count - wanted.size} certified); " + ", ".join(parts),
        f"    OCHS forces + margin LP: before {ms['before']:.3f} ms/problem, after {ms['after']:.3f} "
        f"({ms['after'] / ms['before']:.2f}x), load1={os.getloadavg()[0]:.1f}",
        *single_lines,
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--groups", nargs="*", default=None, help="n_a,n_av of the shape groups (default: all)")
    parser.add_argument("--single", type=int, default=0, help="problems timed alone per group (0: none)")
    parser.add_argument("--out", default=None, help="append the report to this file")
    args = parser.parse_args(argv)
    _, groups = bench_search_parts.shape_group(args.dims, (-1, -1))
    if args.groups:
        groups = [tuple(int(x) for x in g.split(",")) for g in args.groups]
    lines = [
        f"d={args.dims}: phase 1 {force._MAX_ITER}, phase 2 and OCHS QP {force._QP_MAX_ITER}, margin LP "
        f"{force._LP_MAX_ITER} iterations (after) against 60 everywhere (before); jax {jax.__version__}, "
        f"load1={os.getloadavg()[0]:.1f} at {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}"
    ]
    print(lines[0], flush=True)
    for key in groups:
        group_lines = run_group(args.dims, key, args.single)
        print("\n".join(group_lines), flush=True)
        lines += group_lines
    if args.out:
        with open(args.out, "a") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

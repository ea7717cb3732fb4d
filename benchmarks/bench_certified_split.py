"""Benchmark: ``search_batch`` with its certified problems split off, against the batch as one, side by side.

Thirty-seventh session. About three in four benchmark problems are certified
infeasible (``optimize.goal.forces_infeasible``): their solves were already skipped,
but they still paid every start (the screened random frames too), the scoring of
every start, and two finalists scored exactly. ``search_batch``'s lanes schedule now
splits them off on the host and scores their OCHS start alone
(``optimize.search._certified_best``); the others run as a batch of their own.

"before" is the previous first round, rebuilt here from the same functions: every
problem's starts (``_batch_starts``), the lane pool skipping the certified lanes,
the best-of over all, then the second round (``_retried_batch``). "after" is
``_search_batch_keys``, which ``search_batch`` calls, with the same keys. Both with
4 restarts and ``bench_optimize.py``'s weights and solver, one device, on one
shape group of its draw; compiled by a first call each, then ``--rounds`` rounds
in alternating order, the median in ms per problem. Reported: every field of the
returned solutions compared problem by problem (certified and not), and the times.

Usage::

    .venv/bin/python benchmarks/bench_certified_split.py --groups 2:6,1 2:9,1 3:18,5 --rounds 3 --out FILE
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_qp_iterations  # noqa: E402
import bench_search_parts  # noqa: E402
from optimize._solve import default_solver  # noqa: E402
from optimize.goal import with_slide_contacts  # noqa: E402

search_module = sys.modules["optimize.search"]
RESTARTS = 4


def _options(solver) -> dict:  # noqa: ANN001
    return dict(
        restarts=RESTARTS, weights=bench_optimize.WEIGHTS, solver=solver, from_ochs=True, infeasible_rank="weighted",
        rescore=True, finalists=search_module.FINALISTS, prune=search_module.PRUNE,
    )


def _before(problems, keys, solver):  # noqa: ANN001, ANN202
    o = _options(solver)
    count = int(jax.tree.leaves(problems)[0].shape[0])
    starts = search_module._batch_starts(problems, keys, o["restarts"], True)
    best = search_module._search_lanes(
        problems, starts, o["weights"], solver, True, o["infeasible_rank"], True, count, False, True, o["finalists"], o["prune"]
    )
    return search_module._retried_batch(
        problems, keys, best, o["weights"], solver, o["infeasible_rank"], True, search_module.RETRY_RESTARTS,
        search_module.RETRY_ASCENT_STEPS, count, o["finalists"], o["prune"],
    )


def _after(problems, keys, solver):  # noqa: ANN001, ANN202
    count = int(jax.tree.leaves(problems)[0].shape[0])
    return search_module._search_batch_keys(
        problems, keys, chunk_size=count, progress=False, mesh=None, schedule="lanes", ascent_steps=0,
        retry_restarts=search_module.RETRY_RESTARTS, retry_ascent_steps=search_module.RETRY_ASCENT_STEPS,
        skip_forces_infeasible=True, **_options(solver),
    )


def _blocking(run, *args):  # noqa: ANN001, ANN002, ANN202
    return jax.block_until_ready(run(*args))


def _compare(before, after, rows: np.ndarray) -> str:  # noqa: ANN001
    differ = []
    flat_before = jax.tree_util.tree_flatten_with_path(before)[0]
    flat_after = jax.tree.leaves(after)
    for (path, x), y in zip(flat_before, flat_after):
        x, y = np.asarray(x)[rows], np.asarray(y)[rows]
        if x.dtype.kind == "f":
            same = np.array_equal(x, y, equal_nan=True)
            if not same:
                gap = np.nanmax(np.abs(x - y) / (1.0 + np.abs(x)), initial=0.0)
                differ.append(f"{jax.tree_util.keystr(path)} {gap:.1e}")
        elif not np.array_equal(x, y):
            differ.append(f"{jax.tree_util.keystr(path)} ({int(np.sum(np.any((x != y).reshape(x.shape[0], -1), axis=1)))} problems)")
    if not differ:
        return "bit for bit"
    moved = np.zeros(rows.size, bool)
    for x, y in zip(jax.tree.leaves(before), jax.tree.leaves(after)):
        x, y = np.asarray(x)[rows].reshape(rows.size, -1), np.asarray(y)[rows].reshape(rows.size, -1)
        if x.dtype.kind == "f":
            moved |= np.any(np.abs(x - y) > 1e-9 * (1.0 + np.abs(x)), axis=1) & ~np.all(np.isnan(x) & np.isnan(y), axis=1)
        else:
            moved |= np.any(x != y, axis=1)
    crash = np.asarray(after.scores.crash)[rows] - np.asarray(before.scores.crash)[rows]
    return (
        f"{int(moved.sum())} of {rows.size} moved by more than 1e-9 (relative) in some field; S_crash higher by more than "
        f"1e-3 on {int(np.sum(crash > 1e-3))}, lower on {int(np.sum(crash < -1e-3))}; largest differences: " + ", ".join(differ)
    )


def run_group(spec: str, rounds: int) -> list[str]:
    found = bench_search_parts.group_from_spec(spec)
    if found is None:
        return [f"  {spec}: no such shape group"]
    d, key, _, batch = found
    problems = with_slide_contacts(batch)  # as search_batch narrows its batch
    count = int(jax.tree.leaves(problems)[0].shape[0])
    keys = jax.random.split(jax.random.key(0), count)
    solver = default_solver()
    certified = np.asarray(search_module._batch_forces_infeasible(problems))
    outs, compile_s = {}, {}
    for label, run in (("before", _before), ("after", _after)):
        start = time.perf_counter()
        outs[label] = jax.block_until_ready(run(problems, keys, solver))
        compile_s[label] = time.perf_counter() - start
        print(f"  d={d} {key}: {label} first call {compile_s[label]:.1f} s", flush=True)
    calls = {label: functools.partial(_blocking, run, problems, keys, solver) for label, run in (("before", _before), ("after", _after))}
    times = bench_qp_iterations.alternating_times(calls, rounds)
    ms = {label: 1e3 * np.median(t) / count for label, t in times.items()}
    status = {label: np.asarray(outs[label].status) for label in outs}
    return [
        f"  d={d} group {key}: {count} problems, {int(certified.sum())} certified; first calls (compile included) "
        f"{compile_s['before']:.1f} / {compile_s['after']:.1f} s",
        f"    certified: {_compare(outs['before'], outs['after'], np.flatnonzero(certified))}",
        f"    the others: {_compare(outs['before'], outs['after'], np.flatnonzero(~certified))}",
        f"    statuses before {np.bincount(status['before'], minlength=6).tolist()}, after {np.bincount(status['after'], minlength=6).tolist()}",
        f"    search_batch: before {ms['before']:.2f} ms/problem, after {ms['after']:.2f} ({ms['after'] / ms['before']:.2f}x), "
        f"{rounds} rounds, load1={os.getloadavg()[0]:.1f}",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", nargs="+", default=["2:6,1", "2:9,1", "3:18,5"], help="d:n_a,n_av shape groups")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=None, help="append the report to this file")
    args = parser.parse_args(argv)
    lines = [
        f"search_batch, certified problems split off (after) against one batch (before), 4 restarts, one device; "
        f"jax {jax.__version__}, load1={os.getloadavg()[0]:.1f} at {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}"
    ]
    print(lines[0], flush=True)
    for spec in args.groups:
        group_lines = run_group(spec, args.rounds)
        print("\n".join(group_lines), flush=True)
        lines += group_lines
    if args.out:
        with open(args.out, "a") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: ``search_batch``'s host-side glue compiled, and its margin LP solved for
the uncertified problems only (twenty-second session).

Three variants of the default lane schedule, interleaved round by round in one
process on one shape group of ``bench_optimize.py``'s problems (same draw, budget,
weights, 4 restarts):

* ``before``: the starts solve the OCHS start's margin LP for every problem
  (``vmap`` of ``initial_params(lazy_forces=False)``, the previous ``_batch_starts``),
  and the gathers, scatters and reshapes between compiled calls run eagerly (one
  dispatch per leaf, as before);
* ``starts``: the new ``_batch_starts`` (the LP for the problems not certified
  infeasible, chosen on the host), the glue still eager;
* ``after``: the code as it is.

The lane pool's host bookkeeping (numpy instead of a Python loop over the slots) is
in all three. Each round times the starts alone and ``search_batch`` whole for each
variant; ratios are against ``before`` in the same round. The variants' results are
compared too: the glue changes nothing, the LP in a smaller batch may round
differently (so the uncertified problems' results may differ; the certified ones'
may not).

Usage::

    .venv/bin/python benchmarks/bench_batch_glue.py --dims 2 --group 6,1 --rounds 6 --out benchmarks/results/batch_glue_cpu_d2
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402
from optimize._solve import default_solver  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function
RESTARTS = 4
VARIANTS = ("before", "starts", "after")


def _eager_take(tree, index):  # noqa: ANN001, ANN202
    return jax.tree.map(lambda x: x[index], tree)


def _eager_scatter(tree, index, values):  # noqa: ANN001, ANN202
    return jax.tree.map(lambda x, v: x.at[index].set(v), tree, values)


def _eager_as_lanes(tree):  # noqa: ANN001, ANN202
    return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), tree)


def _eager_as_problems(tree, restarts):  # noqa: ANN001, ANN202
    return jax.tree.map(lambda x: x.reshape((x.shape[0] // restarts, restarts) + x.shape[1:]), tree)


def _eager_with_restart_axis(tree):  # noqa: ANN001, ANN202
    return jax.tree.map(lambda x: x[:, None], tree)


_EAGER_GLUE = {
    "_gather": _eager_take, "_scatter": _eager_scatter, "_as_lanes": _eager_as_lanes,
    "_as_problems": _eager_as_problems, "_with_restart_axis": _eager_with_restart_axis,
}
_ALL_STARTS = jax.jit(
    lambda problems, keys, restarts, from_ochs: jax.vmap(
        lambda p, k: search_module.initial_params(p, k, restarts, from_ochs, lazy_forces=False)
    )(problems, keys),
    static_argnums=(2, 3),
)


@contextlib.contextmanager
def variant(name: str):  # noqa: ANN201
    """``optimize.search`` with ``name``'s starts and glue installed."""
    patches = dict(_EAGER_GLUE) if name in ("before", "starts") else {}
    if name == "before":
        patches["_batch_starts"] = _ALL_STARTS
    saved = {attr: getattr(search_module, attr) for attr in patches}
    for attr, value in patches.items():
        setattr(search_module, attr, value)
    try:
        yield
    finally:
        for attr, value in saved.items():
            setattr(search_module, attr, value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench_search_parts.add_group_arguments(parser)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    group = bench_search_parts.group_from_args(args)
    if group is None:
        return 2
    key, problems, batch = group
    count = len(problems)
    weights, solver = bench_optimize.WEIGHTS, default_solver()
    keys = jax.random.split(jax.random.key(0), count)
    certified = np.asarray(search_module._batch_forces_infeasible(batch))

    def starts():  # noqa: ANN202
        return jax.block_until_ready(search_module._batch_starts(batch, keys, RESTARTS, True))

    def whole():  # noqa: ANN202
        return jax.block_until_ready(
            search_module.search_batch(batch, jax.random.key(0), RESTARTS, weights, solver, chunk_size=count, progress=False)
        )

    results = {}
    for name in VARIANTS:  # compile every variant's parts
        with variant(name):
            starts()
            results[name] = whole()
    seconds = {name: {"starts": [], "whole": []} for name in VARIANTS}
    for _ in range(args.rounds):
        for name in VARIANTS:
            with variant(name):
                for part, fn in (("starts", starts), ("whole", whole)):
                    start = time.perf_counter()
                    fn()
                    seconds[name][part].append(time.perf_counter() - start)
    lines = [f"{platform.machine()} cpus={os.cpu_count()} load1={os.getloadavg()[0]:.1f} jax {jax.__version__}",
             f"d={args.dims} group n_a={key[0]} n_av={key[1]}: {count} problems x {RESTARTS} restarts, {int(certified.sum())} "
             f"certified; {args.rounds} rounds, variants interleaved",
             "variant  part    ms/problem min  median   ratio to before (median of rounds)"]
    summary = {}
    for name in VARIANTS:
        for part in ("starts", "whole"):
            times = np.asarray(seconds[name][part])
            ratio = times / np.asarray(seconds["before"][part])
            summary[f"{name} {part}"] = {"ms_per_problem": (1e3 * times / count).tolist(), "ratio": ratio.tolist()}
            lines.append(f"{name:8s} {part:7s} {1e3 * times.min() / count:14.3f} {1e3 * np.median(times) / count:7.3f}"
                         f"   {np.median(ratio):.3f} ({', '.join(f'{r:.2f}' for r in ratio)})")
    base = results["before"]
    differ = {}
    for name in ("starts", "after"):
        rows = np.zeros(count, bool)
        for got, want in zip(jax.tree.leaves(results[name]), jax.tree.leaves(base)):
            got, want = np.asarray(got), np.asarray(want)
            rows |= ~((got == want) | (np.isnan(got) & np.isnan(want))).reshape(count, -1).all(axis=1)
        crash = np.abs(np.asarray(results[name].scores.crash) - np.asarray(base.scores.crash))
        same_status = np.array_equal(np.asarray(results[name].status), np.asarray(base.status))
        differ[name] = {"rows": np.flatnonzero(rows).tolist(), "certified_rows": int(np.sum(rows & certified)),
                        "max_crash_change": float(crash.max()), "same_status": same_status}
        lines.append(f"{name} vs before: {int(rows.sum())} problems differ in some output ({int(np.sum(rows & certified))} "
                     f"certified), max |dS_crash| {crash.max():.2e}, same status everywhere: {same_status}")
    lines.append(f"load1 at the end {os.getloadavg()[0]:.1f}")
    print("\n".join(lines))
    if args.out:
        write_results(args.out, {"dims": args.dims, "group": list(key), "count": count, "rounds": args.rounds,
                                 "certified": int(certified.sum()), "timings": summary, "differ": differ}, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Would solving fewer of the second round's starts keep its successes? (thirty-first session)

The second round (``search._retried_batch``) gives each problem that fails on its
velocity scores alone 16 random starts, ascends each 100 Adam steps up
``min(S_crash, S_slide)`` and solves all 16. This script runs the first round of
``bench_optimize.py``'s draw per shape group (``search_batch`` with
``retry_restarts=0``, one device), picks the problems the second round would retry,
and runs that round on them three ways:

* ``all``: the default round (every ascended start solved);
* ``top4``: the same ascent, then only the 4 starts of largest velocity margin solved;
* ``staged``: 30 ascent steps for all 16, the 4 of largest margin ascended 70 more
  (100 in all, the Adam state restarted) and solved.

For each: whether each retried problem ends all positive (the better of its two
rounds' bests, as ``_retried_batch`` keeps), its ``S_crash``, and the round's seconds
(the smallest of 3 calls after a compiling one; the ascent and the lane pool).
Problems are numbered as in ``bench_optimize.py``'s per-problem files.

Usage (the run in docs/optimize.md, "Retry")::

    .venv/bin/python benchmarks/retry_selection.py --dims 2 --out benchmarks/results/retry_selection_d2
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402
from optimize._solve import all_positive_status, default_solver  # noqa: E402

S = sys.modules["optimize.search"]  # `import optimize.search` gives the function
RESTARTS = 4
KEEP = 4
FIRST_STEPS = 30


def _where(mask, a, b):  # noqa: ANN001, ANN202
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)


def _selected_starts(problem, key, first_steps: int):  # noqa: ANN001, ANN202
    """The round's 16 starts (as ``_retry_starts`` draws them), ascended ``first_steps``
    where needed (``search._ascended_chart``: no margin LP yet), the ``KEEP`` of
    largest velocity margin ascended to 100 steps, with the margin LP's force command
    where their ascent ran (as ``search._ascended_frame``)."""
    starts = S.initial_params(problem, jax.random.fold_in(key, 1), S.RETRY_RESTARTS, from_ochs=False)
    needed = jax.vmap(lambda s: S._needs_ascent(problem, s))(starts)
    first = _where(needed, jax.vmap(lambda s: S._ascended_chart(problem, s, first_steps, S.RETRY_ASCENT_RATE))(starts), starts)
    margins = jax.vmap(lambda s: S._velocity_margin(problem, s))(first)
    top = jnp.argsort(-jnp.where(jnp.isnan(margins), -jnp.inf, margins))[:KEEP]
    kept = jax.tree.map(lambda x: x[top], first)
    rest = S.RETRY_ASCENT_STEPS - first_steps
    more = jax.vmap(lambda s: S._ascended_chart(problem, s, rest, S.RETRY_ASCENT_RATE))(kept) if rest > 0 else kept
    more = jax.vmap(lambda s: S._with_margin_force(problem, s))(more)
    return _where(needed[top], more, kept)


@functools.partial(jax.jit, static_argnames="first_steps")
def _batch_selected(problems, keys, first_steps: int):  # noqa: ANN001, ANN202
    return jax.vmap(lambda p, k: _selected_starts(p, k, first_steps))(problems, keys)


VARIANTS = {"all": None, "top4": S.RETRY_ASCENT_STEPS, "staged": FIRST_STEPS}


def _round(variant: str, subset, keys, best, size: int):  # noqa: ANN001, ANN202
    weights, solver = bench_optimize.WEIGHTS, default_solver()
    if VARIANTS[variant] is None:
        starts = S._batch_retry_starts(subset, keys, S.RETRY_RESTARTS, S.RETRY_ASCENT_STEPS)
    else:
        starts = _batch_selected(subset, keys, VARIANTS[variant])
    again = S._search_lanes(subset, starts, weights, solver, False, "weighted", True, size, False, False)
    return S._batch_better(subset, best, again, weights, "weighted")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    weights, solver = bench_optimize.WEIGHTS, default_solver()
    next_number = 0  # problems are numbered as in bench_optimize.py's per-problem files
    lines = [f"{platform.machine()} cpus={os.cpu_count()} load1={os.getloadavg()[0]:.1f} jax {jax.__version__}",
             f"d={args.dims}, bench_optimize.py's draw, first round: search_batch(restarts={RESTARTS}, retry_restarts=0), one device",
             f"variants: all = {S.RETRY_RESTARTS} starts x {S.RETRY_ASCENT_STEPS} ascent steps, all solved; "
             f"top4 = the same, {KEEP} of largest velocity margin solved; staged = {FIRST_STEPS} steps for all, {KEEP} best to "
             f"{S.RETRY_ASCENT_STEPS}, solved"]
    report: dict = {"dims": args.dims, "groups": {}}
    totals = {v: [0, 0.0] for v in VARIANTS}
    for key, problems, batch in bench_search_parts.shape_groups(args.dims):
        count, first_number = len(problems), next_number
        next_number += count
        best = S.search_batch(batch, jax.random.key(0), RESTARTS, weights, solver, chunk_size=count, progress=False, retry_restarts=0)
        keys = jax.random.split(jax.random.key(0), count)
        wanted = np.flatnonzero(np.asarray(S._batch_needs_retry(batch, best)))
        if not wanted.size:
            lines.append(f"group {key}: none retried")
            continue
        index = jnp.asarray(S._padded_rows(wanted))
        subset, first = S._gather(batch, index), S._gather(best, index)
        numbers = (first_number + wanted).tolist()
        entry = {"retried": numbers}
        lines.append(f"group {key}: retried problems {numbers} (padded to {int(index.size)})")
        for variant in VARIANTS:
            out = jax.block_until_ready(_round(variant, subset, keys[index], first, int(index.size)))
            seconds = []
            for _ in range(3):
                start = time.perf_counter()
                jax.block_until_ready(_round(variant, subset, keys[index], first, int(index.size)))
                seconds.append(time.perf_counter() - start)
            positive = np.asarray(all_positive_status(out.status))[: wanted.size]
            crash = np.asarray(out.scores.crash)[: wanted.size]
            entry[variant] = {"all_positive": positive.tolist(), "crash": crash.tolist(), "seconds": min(seconds)}
            totals[variant][0] += int(positive.sum())
            totals[variant][1] += min(seconds)
            lines.append(f"  {variant:7s} all positive {positive.astype(int).tolist()}  S_crash {np.round(crash, 4).tolist()}  "
                         f"{1e3 * min(seconds):6.1f} ms")
            jax.clear_caches()  # many compiled programs in one process reach vm.max_map_count (docs/optimize.md, Limits)
        report["groups"][str(key)] = entry
    lines.append("all groups: " + ", ".join(f"{v} {n} all positive in {1e3 * s:.0f} ms" for v, (n, s) in totals.items()))
    lines.append(f"load1 at the end {os.getloadavg()[0]:.1f}")
    report["totals"] = {v: {"all_positive": n, "seconds": s} for v, (n, s) in totals.items()}
    print("\n".join(lines))
    if args.out:
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

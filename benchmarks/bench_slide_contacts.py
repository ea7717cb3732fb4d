"""Benchmark: the solver's loss with every contact's sliding score against the sliding contacts' only.

``optimize.with_slide_contacts`` narrows a batch's ``ActionProblem.slide_contacts``
to its active sliding contacts (``search_batch`` does it), so each evaluation runs
eq. (28)'s per-contact part (:func:`jaxscore.local_velocity_commands`) on ``k`` of
the ``l`` contacts. This times ``jit(vmap(value_and_grad))`` of the solver's loss
(``bench_objective.py``'s) on 1000 (problem, random start) pairs of each shape group
of ``bench_optimize.py``'s draw, the full and the narrowed problems alternating in
one process (``--rounds`` each, the median kept), and the velocity ascent's margin
gradient (``search._velocity_margin``) the same way. It also reports the largest
difference of the two losses.

Usage::

    .venv/bin/python benchmarks/bench_slide_contacts.py --groups 2:6,1 2:9,1 3:6,1 3:18,1 --out benchmarks/results/slide_contacts_cpu
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_objective  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from optimize.goal import with_slide_contacts  # noqa: E402
from _results import write_results  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function


def _seconds(fn, args: tuple) -> float:  # noqa: ANN001
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - start


def time_group(spec: str, rounds: int, evaluations: int = 1000) -> dict:
    """Microseconds per evaluation (medians of ``rounds`` alternating calls) of the
    loss's and the ascent margin's ``value_and_grad``, full and narrowed."""
    group = bench_search_parts.group_from_spec(spec)
    if group is None:
        raise SystemExit(2)
    d, key, problems, batch = group
    narrow = with_slide_contacts(batch)
    full_problems, params = bench_search_parts.loss_pairs(batch, len(problems), evaluations)
    narrow_problems, _ = bench_search_parts.loss_pairs(narrow, len(problems), evaluations)
    loss = jax.jit(jax.vmap(jax.value_and_grad(bench_objective._loss)))
    margin = jax.jit(jax.vmap(jax.value_and_grad(lambda skew, p, start: search_module._velocity_margin(p, start._replace(skew=skew)))))
    cases = {
        "loss full": (loss, (params, full_problems)),
        "loss narrowed": (loss, (params, narrow_problems)),
        "margin full": (margin, (params.skew, full_problems, params)),
        "margin narrowed": (margin, (params.skew, narrow_problems, params)),
    }
    for fn, args in cases.values():
        jax.block_until_ready(fn(*args))  # compile
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (fn, args) in cases.items():
            times[name].append(_seconds(fn, args))
    value_full, _ = loss(params, full_problems)
    value_narrow, _ = loss(params, narrow_problems)
    return {
        "d": d, "group": list(key), "count": len(problems), "l": int(batch.system.sliding.shape[-1]),
        "k": int(narrow.slide_contacts.shape[-1]),
        "us": {name: 1e6 * float(np.median(ts)) / evaluations for name, ts in times.items()},
        "loss_max_abs_difference": float(np.max(np.abs(np.asarray(value_full) - np.asarray(value_narrow)))),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", nargs="+", default=["2:6,1", "2:9,1", "3:6,1", "3:18,1"], help="d:n_a,n_av shape groups")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    lines = [f"{platform.machine()} cpus={os.cpu_count()} load1={os.getloadavg()[0]:.1f} jax {jax.__version__}",
             "us per evaluation, jit(vmap(value_and_grad)) of 1000 pairs, medians of alternating rounds",
             f"{'group':>10s} {'l':>3s} {'k':>3s} | {'loss full':>9s} {'narrowed':>9s} {'ratio':>6s} | {'margin full':>11s} {'narrowed':>9s} {'ratio':>6s} | max |loss diff|"]
    results = []
    for spec in args.groups:
        r = time_group(spec, args.rounds)
        results.append(r)
        us = r["us"]
        lines.append(f"{spec:>10s} {r['l']:3d} {r['k']:3d} | {us['loss full']:9.1f} {us['loss narrowed']:9.1f} {us['loss narrowed'] / us['loss full']:5.2f}x |"
                     f" {us['margin full']:11.1f} {us['margin narrowed']:9.1f} {us['margin narrowed'] / us['margin full']:5.2f}x | {r['loss_max_abs_difference']:.1e}")
        print(lines[-1], flush=True)
    lines.append(f"load1 at the end {os.getloadavg()[0]:.1f}")
    print("\n".join(lines))
    if args.out:
        write_results(args.out, {"rounds": args.rounds, "groups": results}, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What an option of ``optimize.search`` costs and gains: two settings side by side.

``search_batch`` (lanes schedule) and one ``search`` alone, with the option on and
off, interleaved in one process on the same problems (``bench_optimize.py``'s draw,
weights and solver), so the ratio holds on a machine whose speed drifts.
``--compare``:

* ``rescore``: the re-scored candidate, ``rescore=True`` against ``False``;
* ``ascent``: the velocity ascent of the random starts, ``ascent_steps=--ascent-steps``
  against 0;
* ``retry``: the second round of the problems that fail on velocity alone, the
  defaults (``retry_restarts=RETRY_RESTARTS``) against ``retry_restarts=0``. Also
  counts the problems retried;
* ``skip``: skipping the solves of problems whose forces are certified infeasible,
  ``skip_forces_infeasible=True`` against ``False``. Also counts the certified
  problems, and compares the best S_crash on them (the ranking's score with
  ``w_crash`` dominant) with and without their solves;
* ``margin``: not an option but a code path, the velocity margin ``min(S_crash,
  S_slide)`` of the screening and the ascents with ``S_crash`` from the principal
  angles (``optimize._objective.crash_from_angles``, the code) against the core's
  ``jaxscore.crash_score`` (the code before the eighteenth session), swapped in by
  :func:`_margin_variant`. Also compares the best S_crash of every problem;
* ``widths``: not an option but a code path, the lane counts the host chooses
  (``optimize._lanes``: the pool's widths, and the padded sizes of the margin LPs,
  the re-scored candidates and the second round) from a power-of-two ladder (the
  code) against the code of ``--before`` (default ``8be96ba``, the twenty-third
  session's: the pool starting at the count of lanes that need steps and halving,
  the other sizes 25 % apart), read from git and swapped in by
  :func:`_widths_variant`. Also compares the best S_crash of every problem;
* ``devices``: the batch split over every local device, one lane pool and host thread
  each (``devices=jax.local_devices()``), against one pool on the default device.
  Needs ``--host-devices N`` on a CPU (XLA's host device count, set before JAX
  starts); both variants run in that process. The alone times are the same call
  twice (one problem is one program). Also compares the best S_crash and the status
  of every problem.
* ``finalists``: the two-stage scoring of the candidates, every candidate ranked by
  its quick scores and the ``FINALISTS`` best scored exactly (the default) against
  ``finalists=0``, every candidate also scored exactly (the ranking of the code
  before the twenty-seventh session, which scored each candidate exactly only; off
  pays the quick scores on top, about a fifth of an exact scoring, so on / off
  overstates the saving a little). Also compares the best S_crash and the status of
  every problem.

For each listed shape group: the batch time (median of ``--repeats``), the alone
time of its first ``--single`` problems (median of 3 calls each, then the median
over problems), how many problems end with every score positive either way and,
with ``--guards`` (a ``bench_optimize.py --out`` prefix whose run drew the same
problems), how many of those where HS3 or OCHS met its guards in that run.

Usage::

    .venv/bin/python benchmarks/bench_search_options.py --compare rescore --dims 2 --groups 0,2,4 --out benchmarks/results/rescore_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare ascent --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/ascent_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare retry --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/retry_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare skip --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/skip_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare margin --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/margin_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare widths --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/widths_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare devices --host-devices 2 --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/devices_cpu_d2
    .venv/bin/python benchmarks/bench_search_options.py --compare finalists --dims 2 --groups all \
        --guards benchmarks/results/optimize_cpu_d2 --out benchmarks/results/finalists_cpu_d2
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import _host_devices  # beside this script

_host_devices.from_argv(sys.argv)  # before JAX starts

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, WEIGHTS, _draw_groups, _summary  # noqa: E402
from optimize._solve import default_solver  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402
from optimize.search import FINALISTS, RETRY_RESTARTS, _batch_forces_infeasible, _batch_needs_retry, search, search_batch  # noqa: E402
from _results import write_results  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxscore._scores import crash_score  # noqa: E402
from optimize._frames import params_to_action  # noqa: E402
from optimize._velocity import slide_scores  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function
ROOT = Path(__file__).resolve().parent.parent


def _seconds(fn) -> float:  # noqa: ANN001
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - start


def _core_velocity_margin(problem, params):  # noqa: ANN001, ANN202
    """``optimize.search._velocity_margin`` as it was: ``S_crash`` from :func:`jaxscore.crash_score`."""
    system = problem.system
    action = params_to_action(params, problem)
    sliding = system.sliding & system.active
    slide = jnp.min(jnp.where(sliding, slide_scores(system, action, problem.natural_pinv, problem.natural_projector), jnp.inf))
    return jnp.minimum(crash_score(system, action), slide)


# The jitted entry points of optimize.search whose traces reach _velocity_margin, with
# their static arguments: each variant gets its own jit of each (its own compile
# cache), installed with the margin function while the variant runs.
_MARGIN_ENTRIES = {
    "_batch_frames": ("restarts", "from_ochs"),
    "_batch_retry_starts": ("restarts", "ascent_steps"),
    "_lane_needs_ascent": (),
    "_ascend_lanes": ("steps",),
}
_MARGIN_FUNCTIONS = {True: search_module._velocity_margin, False: _core_velocity_margin}
_MARGIN_JITS = {
    on: {name: jax.jit(getattr(search_module, name).__wrapped__, static_argnames=static) for name, static in _MARGIN_ENTRIES.items()}
    for on in (True, False)
}


@contextlib.contextmanager
def _margin_variant(on: bool):  # noqa: ANN201
    """Run ``optimize.search`` with the code's velocity margin (``on``) or the core's."""
    saved = {name: getattr(search_module, name) for name in ("_velocity_margin", *_MARGIN_ENTRIES)}
    search_module._velocity_margin = _MARGIN_FUNCTIONS[on]
    for name, jitted in _MARGIN_JITS[on].items():
        setattr(search_module, name, jitted)
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(search_module, name, value)


def _quarter_ladder(count: int) -> int:
    """The padded size before the power-of-two ladder: 1, 2, 4, 8, then ``2^k * (1,
    1.25, 1.5 or 1.75)``."""
    size = 1
    while size < count:
        size += size if size < 8 else (1 << (size.bit_length() - 1)) // 4
    return size


@functools.cache
def _lanes_before(commit: str):  # noqa: ANN202
    """``optimize/_lanes.py`` as it was at ``commit`` (from git), as a module of the package."""
    source = subprocess.run(
        ["git", "show", f"{commit}:optimize/_lanes.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    module = types.ModuleType("optimize._lanes_before")
    module.__package__ = "optimize"
    exec(compile(source, f"{commit}:optimize/_lanes.py", "exec"), module.__dict__)  # noqa: S102
    return module


@contextlib.contextmanager
def _widths_variant(on: bool, before: str):  # noqa: ANN201
    """Run ``optimize.search`` with the code's lane counts (``on``) or those of ``before``."""
    saved = {name: getattr(search_module, name) for name in ("solve_lanes", "_padded_size")}
    if not on:
        search_module.solve_lanes = _lanes_before(before).solve_lanes
        search_module._padded_size = _quarter_ladder
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(search_module, name, value)


def _variant(args: argparse.Namespace, on: bool):  # noqa: ANN202
    if args.compare == "margin":
        return _margin_variant(on)
    if args.compare == "widths":
        return _widths_variant(on, args.before)
    return contextlib.nullcontext()


def settings(args: argparse.Namespace) -> dict[bool, dict]:
    """The option's keyword arguments, on (``True``) and off."""
    if args.compare == "devices":
        return {True: dict(devices=jax.local_devices()), False: {}}
    if args.compare in ("margin", "widths"):
        return {True: {}, False: {}}
    if args.compare == "rescore":
        return {True: dict(rescore=True), False: dict(rescore=False)}
    if args.compare == "retry":
        return {True: dict(retry_restarts=RETRY_RESTARTS), False: dict(retry_restarts=0)}
    if args.compare == "finalists":
        return {True: dict(finalists=FINALISTS), False: dict(finalists=0)}
    if args.compare == "skip":
        return {True: dict(skip_forces_infeasible=True), False: dict(skip_forces_infeasible=False)}
    return {True: dict(ascent_steps=args.ascent_steps), False: dict(ascent_steps=0)}


def run_group(problems: list, args: argparse.Namespace, guards: np.ndarray | None = None) -> dict:
    batch = batch_problems(problems, force_limit=FORCE_LIMIT, min_normal_force=MIN_NORMAL_FORCE)
    count, restarts, solver = len(problems), args.restarts, default_solver()
    keys = jax.random.split(jax.random.key(args.seed), count)
    first = jax.tree.map(lambda x: x[0], batch)
    result: dict = {"count": count}
    batches, alone, crash, status = {}, {}, {}, {}
    for on, options in settings(args).items():
        def run_batch(options=options, on=on):  # noqa: ANN001, ANN202
            with _variant(args, on):
                return search_batch(
                    batch, jax.random.key(args.seed), restarts, WEIGHTS, solver, chunk_size=count, progress=False, **options
                )

        batches[on] = run_batch

        def one(p, k, options=options):  # noqa: ANN001, ANN202
            options = {name: value for name, value in options.items() if name != "devices"}  # search_batch's only
            best = search(p, k, restarts, WEIGHTS, solver, **options)
            return best.scores, best.status

        if args.single:
            with _variant(args, on):  # traced (and compiled) here
                alone[on] = jax.jit(one).lower(first, keys[0]).compile()
        best = jax.block_until_ready(batches[on]())  # compiles the batch's parts
        positive = np.asarray(_summary(best.scores)["positive"])
        result[f"positive_{on}"] = int(positive.sum())
        crash[on] = np.asarray(best.scores.crash)
        status[on] = np.asarray(best.status)
        if not on and args.compare == "retry":  # the first round's best: which problems the second round takes
            result["retried"] = int(np.asarray(_batch_needs_retry(batch, best)).sum())
        if guards is not None:
            result[f"guards_positive_{on}"] = int((positive & guards).sum())
    if guards is not None:
        result["guards"] = int(guards.sum())
    if args.compare in ("margin", "widths", "devices", "finalists"):
        gap = crash[True] - crash[False]
        result["crash_moved"] = int(np.sum(np.abs(gap) > 1e-9))
        result["crash_gap_min"], result["crash_gap_max"] = float(gap.min()), float(gap.max())
        result["status_moved"] = int(np.sum(status[True] != status[False]))
    if args.compare == "skip":
        certified = np.asarray(_batch_forces_infeasible(batch))
        result["certified"] = int(certified.sum())
        gap = (crash[True] - crash[False])[certified]  # on - off, S_crash of the certified problems
        result["certified_crash_gap_min"] = float(gap.min()) if gap.size else 0.0
        result["certified_crash_gap_median"] = float(np.median(gap)) if gap.size else 0.0
        result["certified_crash_below_1e-3"] = int(np.sum(gap < -1e-3))
    batch_s = {True: [], False: []}
    for _ in range(args.repeats):
        for on in (True, False):
            batch_s[on].append(_seconds(batches[on]))
    alone_s = {True: [], False: []}
    for index in range(min(args.single, count)):
        problem = jax.tree.map(lambda x: x[index], batch)
        for on in (True, False):
            call = lambda on=on: alone[on](problem, keys[index])  # noqa: E731
            call()
            alone_s[on].append(float(np.median([_seconds(call) for _ in range(3)])))
    for on in (True, False):
        result[f"batch_ms_per_problem_{on}"] = 1e3 * float(np.median(batch_s[on])) / count
        result[f"alone_ms_median_{on}"] = 1e3 * float(np.median(alone_s[on])) if alone_s[on] else float("nan")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", choices=("rescore", "ascent", "retry", "skip", "margin", "widths", "devices", "finalists"), default="rescore")
    parser.add_argument("--host-devices", type=int, default=None, help="XLA host devices (read before JAX starts)")
    parser.add_argument("--before", default="8be96ba", help="--compare widths: the commit whose optimize/_lanes.py is off")
    parser.add_argument("--ascent-steps", type=int, default=100, help="--compare ascent: the steps when on")
    parser.add_argument("--guards", default=None, help="bench_optimize.py --out prefix: count problems where a baseline met its guards")
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--count", type=int, default=1000, help="problems drawn (as bench_optimize.py)")
    parser.add_argument("--groups", default="0,2,4", help="comma-separated shape group indices, or all")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--single", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    groups = _draw_groups(np.random.default_rng(args.seed), args.dims, args.count, [1, 2, 3])
    # Each group's slice of the per-problem arrays (bench_optimize.py saves them in this order).
    offsets = np.cumsum([0] + [len(problems) for _, problems in groups])
    guards = None
    if args.guards:
        data = np.load(f"{args.guards}_d{args.dims}_per_problem.npz")
        guards = np.asarray(data["hs3_guards_met"] | data["ochs_guards_met"])
        assert guards.shape == (offsets[-1],), (guards.shape, offsets[-1])
    option = {True: settings(args)[True], False: settings(args)[False]}
    if args.compare == "margin":
        option = {True: "S_crash of the velocity margin from crash_from_angles", False: "from jaxscore.crash_score"}
    if args.compare == "widths":
        option = {True: "power-of-two lane counts", False: f"optimize/_lanes.py of {args.before}, sizes 25 % apart"}
    if args.compare == "devices":
        option = {True: f"devices={jax.local_devices()}", False: f"one lane pool on {jax.devices()[0]}"}
    lines = [f"d={args.dims}, {args.restarts} restarts; on: {option[True]}, off: {option[False]}, interleaved in one process;"
             f" load1 {os.getloadavg()[0]:.2f} at start",
             "n_a n_av problems | all positive on / off | where a baseline meets its guards: positive on / off of count"
             " | batch ms per problem on / off (ratio) | alone median ms on / off (ratio)"]
    rows = []
    indices = range(len(groups)) if args.groups == "all" else [int(i) for i in args.groups.split(",")]
    for index in indices:
        (n_a, n_av), problems = groups[index]
        group_guards = None if guards is None else guards[offsets[index] : offsets[index + 1]]
        row = dict(n_a=n_a, n_av=n_av, **run_group(problems, args, group_guards), load1_after=os.getloadavg()[0])
        rows.append(row)
        on, off = row["batch_ms_per_problem_True"], row["batch_ms_per_problem_False"]
        a_on, a_off = row["alone_ms_median_True"], row["alone_ms_median_False"]
        guarded = (f"{row['guards_positive_True']} / {row['guards_positive_False']} of {row['guards']}" if guards is not None else "-")
        lines.append(f"{n_a:3d} {n_av:4d} {row['count']:8d} | {row['positive_True']} / {row['positive_False']} | {guarded}"
                     f" | {on:.2f} / {off:.2f} ({on / off:.2f}x) | {a_on:.1f} / {a_off:.1f} ({a_on / a_off:.2f}x)"
                     + (f" | retried {row['retried']}" if "retried" in row else "")
                     + (f" | S_crash on - off: moved on {row['crash_moved']}, {row['crash_gap_min']:.1e} to {row['crash_gap_max']:.1e},"
                        f" status moved on {row['status_moved']}" if "crash_moved" in row else "")
                     + (f" | certified {row['certified']}, S_crash on - off there: min {row['certified_crash_gap_min']:.2e},"
                        f" median {row['certified_crash_gap_median']:.2e}, {row['certified_crash_below_1e-3']} below -1e-3"
                        if "certified" in row else ""))
        print(lines[-1], flush=True)
        # Another group has other shapes: drop this group's executables. Each holds
        # memory maps, and at Linux's vm.max_map_count (65530) XLA:CPU's LLVM fails
        # with "Cannot allocate memory": the widths compare (both variants' widths
        # compiled) did at the fifth planar group before this line.
        jax.clear_caches()
    if len(rows) > 1:
        total = {k: sum(r[k] for r in rows) for k in rows[0]
                 if k.startswith(("positive", "guards", "count", "retried")) or k in ("certified", "certified_crash_below_1e-3", "crash_moved", "status_moved")}
        weighted = {on: sum(r[f"batch_ms_per_problem_{on}"] * r["count"] for r in rows) / total["count"] for on in (True, False)}
        guarded = (f"{total['guards_positive_True']} / {total['guards_positive_False']} of {total['guards']}" if guards is not None else "-")
        lines.append(f"all  {total['count']:13d} | {total['positive_True']} / {total['positive_False']} | {guarded}"
                     f" | {weighted[True]:.2f} / {weighted[False]:.2f} ({weighted[True] / weighted[False]:.2f}x) | -"
                     + (f" | retried {total['retried']}" if "retried" in total else "")
                     + (f" | S_crash moved on {total['crash_moved']}, status on {total['status_moved']}" if "crash_moved" in total else "")
                     + (f" | certified {total['certified']}, {total['certified_crash_below_1e-3']} with S_crash lower by"
                        " more than 1e-3" if "certified" in total else ""))
        print(lines[-1], flush=True)
    if args.out:
        write_results(args.out, {"dims": args.dims, "args": vars(args), "groups": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

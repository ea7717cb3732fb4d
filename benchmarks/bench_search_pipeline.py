"""Benchmark: where the default ``search_batch`` spends its time, piece by piece, and
what the objective's small matrix factorizations cost in one step.

Part 1 (the pipeline): one shape group of ``bench_optimize.py``'s problems (same draw,
budget, weights, 4 restarts) through the pieces of the default lane schedule, each
timed after a first call that compiles it: the starts (OCHS with its margin LP, the
screened random frames), the force certificate, the lanes (certified problems'
lanes skipped), the exact scoring of every lane, the re-scored candidates, the
best-of and the second round (then its two parts: its starts with their velocity
ascent, and its lanes with their scoring and best-of; not added into the sum); then
``search_batch`` whole.

Part 1b (eighteenth session): the starts' pieces, each its own compiled ``vmap`` over
the group: OCHS's velocity command, its two force QPs (``with_qp_forces``: the
guards' least-norm command, then OCHS's ``|[lambda; f_a]|^2`` QP), the margin LP of
the OCHS start (``_margin_force``, with its chart) and the screening (``SCREEN``
frames per random start, ``min(S_crash, S_slide)`` each). Then the lane pool of the
uncertified problems segment by segment: time per segment at each pool width, and
how many of the stepped slots did a step (the rest are lanes already done, or
fillers), and the per-slot cost of ``segment`` plain solver steps without the pool
(``vmap`` of a ``fori_loop``).

Part 2 (the step): ``value_and_grad`` of the solver's loss, vmapped over 1000
(problem, random start) pairs of the same group, with the four small factorizations
of an evaluation in turn replaced by cheap stand-ins that are *not* equivalent
(timing only): the crash surrogate's singular values (by a norm where ``C`` has one
row), the force solve's ``eigh`` pseudo-inverse and the sliding score's SVD
pseudo-inverse (by a regularized inverse), the chart's Cayley solve (by a
second-order series). What is left with all four replaced is the cost of everything
else in the step.

``--prune`` (thirty-fifth session): the lanes', the second round's and the whole
``search_batch``'s ``prune``; by default the library's, so the runs before it
(unpruned) are ``--prune none``. ``--no-step-costs`` skips Part 2.

Usage::

    .venv/bin/python benchmarks/bench_search_pipeline.py --dims 2 --group 6,1 --out benchmarks/results/search_pipeline_cpu_d2
    .venv/bin/python benchmarks/bench_search_pipeline.py --dims 2 --group 9,1 --out benchmarks/results/search_pipeline_cpu_d2_g91
    .venv/bin/python benchmarks/bench_search_pipeline.py --dims 2 --group 9,1 --prune none --no-step-costs --out benchmarks/results/search_pipeline_cpu_d2_g91_noprune_s35
"""

from __future__ import annotations

import argparse
import inspect
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bench_objective  # noqa: E402  (beside this script)
import bench_optimize  # noqa: E402
import bench_search_parts  # noqa: E402
import optimize._frames as frames  # noqa: E402
from _results import write_results  # noqa: E402
from jaxscore import _linalg  # noqa: E402
from optimize._lanes import solve_lanes  # noqa: E402
from optimize._solve import PRUNE, default_solver  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function

RESTARTS = 4


def _best_time(fn, repeats: int = 3) -> tuple[object, float]:  # noqa: ANN001
    """``fn()`` after one untimed call; the smallest of ``repeats`` timed calls."""
    out = jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return out, min(times)


def pipeline(batch, count: int, prune: float | None = PRUNE) -> tuple[dict, dict, tuple]:  # noqa: ANN001
    """Seconds per piece of the default lane schedule (``prune`` in the lanes, the
    second round and the whole); counts (certified, re-scored, retried); and the lane
    pool's inputs ``(lane_problem, lanes, skip)`` for :func:`lane_segments`."""
    S, weights, solver = search_module, bench_optimize.WEIGHTS, default_solver()
    keys = jax.random.split(jax.random.key(0), count)
    times: dict[str, float] = {}
    starts, times["starts"] = _best_time(lambda: S._batch_starts(batch, keys, RESTARTS, True))
    certified, times["certificate"] = _best_time(lambda: S._batch_forces_infeasible(batch))
    skip = np.repeat(np.asarray(certified), RESTARTS)
    lanes, lane_problem = bench_search_parts.as_lanes(starts, count, RESTARTS)
    states, times["lanes"] = _best_time(lambda: solve_lanes(batch, lane_problem, lanes, weights, solver, width=count * RESTARTS, skip=skip, prune=prune))
    solutions, times["lane scoring"] = _best_time(lambda: S._lane_solutions(batch, lane_problem, states, weights))
    rescored, times["re-score"] = _best_time(lambda: S._rescored_lanes(batch, RESTARTS, solutions, weights))
    best, times["best-of"] = _best_time(lambda: S._best_of_lanes(batch, starts, solutions, rescored, weights, True, "weighted"))
    retry = (batch, keys, best, weights, solver, "weighted", True, S.RETRY_RESTARTS, S.RETRY_ASCENT_STEPS, count)
    _, times["second round"] = _best_time(lambda: S._retried_batch(*retry, prune=prune))
    retry_lane_steps = second_round_pieces(batch, keys, best, prune, times)
    _, times["search_batch (whole)"] = _best_time(
        lambda: S.search_batch(batch, jax.random.key(0), RESTARTS, weights, solver, chunk_size=count, progress=False, prune=prune)
    )
    priority = np.asarray(S._lane_priorities(batch, solutions, RESTARTS)).reshape(count, RESTARTS)
    counts = {
        "certified": int(np.sum(certified)),
        "lane_steps": int(np.asarray(states.step).sum()),
        "rescored": int(np.sum(priority.max(axis=1) > -np.inf)),
        "retried": int(np.sum(np.asarray(S._batch_needs_retry(batch, best)))),
        "second_round_lane_steps": retry_lane_steps,
    }
    return times, counts, (lane_problem, lanes, skip)


def second_round_pieces(batch, keys, best, prune: float | None, times: dict) -> int:  # noqa: ANN001
    """Times the second round's two parts into ``times`` (its starts with their
    velocity ascent; its lanes with their scoring and best-of), as
    ``_retried_batch`` runs them; returns its lane steps (0: no problem retried)."""
    S, weights, solver = search_module, bench_optimize.WEIGHTS, default_solver()
    wanted = np.flatnonzero(np.asarray(S._batch_needs_retry(batch, best)))
    if not wanted.size:
        return 0
    index = jnp.asarray(S._padded_rows(wanted))
    subset = S._gather(batch, index)
    starts, times["  its starts (ascent)"] = _best_time(lambda: S._batch_retry_starts(subset, keys[index], S.RETRY_RESTARTS, S.RETRY_ASCENT_STEPS))
    _, times["  its lanes, best-of"] = _best_time(
        lambda: S._search_lanes(subset, starts, weights, solver, False, "weighted", True, int(index.size), False, False, S.FINALISTS, prune)
    )
    lanes = S._as_lanes(starts)
    lane_problem = jnp.asarray(np.repeat(np.arange(int(index.size), dtype=np.int32), S.RETRY_RESTARTS))
    states = solve_lanes(subset, lane_problem, lanes, weights, solver, width=int(lane_problem.shape[0]), prune=prune)
    return int(np.asarray(states.step).sum())


def start_pieces(batch, count: int) -> dict[str, float]:  # noqa: ANN001
    """Seconds of each piece of the starts over the group (Part 1b)."""
    S = search_module
    keys = jax.random.split(jax.random.key(0), count)
    velocity_fn = jax.jit(jax.vmap(S.ochs_velocity_command))
    velocity, velocity_s = _best_time(lambda: velocity_fn(batch))
    qp = jax.jit(jax.vmap(lambda p, v: S.with_qp_forces(p, v).action.b_D))
    margin = jax.jit(jax.vmap(lambda p, v, k: S._margin_force(p, frames.params_to_action(frames.params_from_action(p, v, k), p))))
    screen = jax.jit(jax.vmap(lambda p, k: jax.vmap(lambda kk: S._screened_frame(p, kk, S.SCREEN))(jax.random.split(k, RESTARTS - 1))))
    return {
        "starts (all)": _best_time(lambda: S._batch_starts(batch, keys, RESTARTS, True))[1],
        "OCHS velocity command": velocity_s,
        "OCHS force QPs": _best_time(lambda: qp(batch, velocity))[1],
        "margin LP (OCHS start)": _best_time(lambda: margin(batch, velocity, keys))[1],
        f"screening ({RESTARTS - 1} x {S.SCREEN} frames)": _best_time(lambda: screen(batch, keys))[1],
    }


def lane_segments(batch, lane_inputs: tuple, prune: float | None = PRUNE) -> tuple[dict, float, int]:  # noqa: ANN001
    """Part 1b's lane pool, on :func:`pipeline`'s ``lane_inputs``: per width, (segments,
    seconds, slot-steps stepped, lane steps done); the plain steps' seconds per
    slot-step; the uncertified lanes."""
    import optimize._lanes as lanes_module

    weights, solver = bench_optimize.WEIGHTS, default_solver()
    lane_problem, lanes, skip = lane_inputs
    segment = inspect.signature(solve_lanes).parameters["segment"].default  # the pool's steps per segment
    original = lanes_module._advance
    log: list[tuple[int, float, int]] = []

    def timed(states, slots, *rest, **options):  # noqa: ANN001, ANN202
        before = np.asarray(states.step)[np.asarray(slots)]
        start = time.perf_counter()
        states, finished, *values = original(states, slots, *rest, **options)
        finished = np.asarray(finished)  # the host waits for the segment here, as solve_lanes does
        seconds = time.perf_counter() - start
        log.append((int(slots.shape[0]), seconds, int((np.asarray(states.step)[np.asarray(slots)] - before).sum())))
        return states, finished, *values

    run = lambda: solve_lanes(batch, lane_problem, lanes, weights, solver, width=int(lane_problem.shape[0]), skip=skip, prune=prune)  # noqa: E731
    jax.block_until_ready(run())  # compiles every width
    lanes_module._advance = timed
    try:
        jax.block_until_ready(run())
    finally:
        lanes_module._advance = original
    by_width: dict[int, list] = {}
    for width, seconds, stepped in log:
        entry = by_width.setdefault(width, [0, 0.0, 0, 0])
        entry[0] += 1
        entry[1] += seconds
        entry[2] += width * segment
        entry[3] += stepped
    live = np.flatnonzero(~skip)
    states = lanes_module._init_lanes(batch, lane_problem[live], jax.tree.map(lambda x: x[live], lanes), weights, solver)
    problems = jax.tree.map(lambda x: x[lane_problem[live]], batch)

    @jax.jit
    def plain(states, problems):  # noqa: ANN001, ANN202
        return jax.vmap(lambda st, p: jax.lax.fori_loop(0, segment, lambda _, c: solver.step(c, p, weights), st))(states, problems)

    _, plain_s = _best_time(lambda: plain(states, problems))
    return by_width, plain_s / (live.size * segment), int(live.size)


STAND_INS = ("singular values", "force eigh", "slide pinv", "cayley")


def _patched(names: tuple[str, ...]) -> dict:
    """Install the stand-ins ``names``; returns the originals to restore."""
    originals = {
        "singular_values": _linalg.singular_values,
        "psd_pinv": _linalg.psd_pinv,
        "pinv_with_cutoff": _linalg.pinv_with_cutoff,
        "cayley": frames.cayley,
    }
    if "singular values" in names:
        _linalg.singular_values = lambda a: _linalg.safe_norm(a)[None] if a.shape[0] == 1 else originals["singular_values"](a)
    if "force eigh" in names:
        _linalg.psd_pinv = lambda gram, cutoff: jnp.linalg.inv(gram + 1e-9 * jnp.eye(gram.shape[0], dtype=gram.dtype))
    if "slide pinv" in names:
        _linalg.pinv_with_cutoff = lambda a, cutoff: a.T @ jnp.linalg.inv(a @ a.T + 1e-9 * jnp.eye(a.shape[0], dtype=a.dtype))
    if "cayley" in names:
        frames.cayley = lambda A: jnp.eye(A.shape[0], dtype=A.dtype) + A + A @ A / 2
    return originals


def _restore(originals: dict) -> None:
    _linalg.singular_values = originals["singular_values"]
    _linalg.psd_pinv = originals["psd_pinv"]
    _linalg.pinv_with_cutoff = originals["pinv_with_cutoff"]
    frames.cayley = originals["cayley"]


def step_costs(batch, count: int, evaluations: int = 1000) -> dict[str, float]:  # noqa: ANN001
    """Microseconds per ``value_and_grad`` of the loss, plain and with each stand-in (and all)."""
    problems, params = bench_search_parts.loss_pairs(batch, count, evaluations)
    costs = {}
    for names in [()] + [(name,) for name in STAND_INS] + [STAND_INS]:
        originals = _patched(names)
        try:
            step = jax.jit(jax.vmap(jax.value_and_grad(bench_objective._loss)))  # a new trace per patch
            _, seconds = _best_time(lambda: step(params, problems), repeats=7)
        finally:
            _restore(originals)
        costs[" + ".join(names) if names else "as is"] = 1e6 * seconds / evaluations
    return costs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench_search_parts.add_group_arguments(parser)
    parser.add_argument("--prune", default="default", help="the lanes' and search_batch's prune: a number, 'none', or 'default' (the library's)")
    parser.add_argument("--no-step-costs", action="store_true", help="skip Part 2")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    prune = bench_optimize.prune_from_args(args).get("prune", PRUNE)
    group = bench_search_parts.group_from_args(args)
    if group is None:
        return 2
    key, problems, batch = group
    count = len(problems)
    lines = [f"{platform.machine()} cpus={os.cpu_count()} load1={os.getloadavg()[0]:.1f} jax {jax.__version__}",
             f"d={args.dims} group n_a={key[0]} n_av={key[1]}: {count} problems x {RESTARTS} restarts (bench_optimize.py's draw), prune {prune}"]
    times, counts, lane_inputs = pipeline(batch, count, prune)
    parts = sum(seconds for name, seconds in times.items() if "whole" not in name and not name.startswith("  "))
    for name, seconds in times.items():
        lines.append(f"  {name:22s} {1e3 * seconds / count:6.2f} ms/problem")
    lines.append(f"  {'sum of the pieces':22s} {1e3 * parts / count:6.2f} ms/problem")
    lines.append(f"  certified {counts['certified']}, lane steps {counts['lane_steps']}, re-scored {counts['rescored']}, "
                 f"retried {counts['retried']} (second-round lane steps {counts['second_round_lane_steps']})")
    pieces = start_pieces(batch, count)
    lines.append("the starts' pieces over the group (Part 1b):")
    for name, seconds in pieces.items():
        lines.append(f"  {name:34s} {1e3 * seconds:7.1f} ms ({1e3 * seconds / count:5.2f} ms/problem)")
    by_width, plain_slot_s, live = lane_segments(batch, lane_inputs, prune)
    total = sum(entry[1] for entry in by_width.values())
    lines.append(f"the lane pool ({live} uncertified lanes), {1e3 * total:.0f} ms in all:")
    for width in sorted(by_width, reverse=True):
        segments, seconds, slot_steps, stepped = by_width[width]
        lines.append(f"  width {width:4d}: {segments:3d} segments, {1e3 * seconds:7.1f} ms, {1e6 * seconds / slot_steps:5.1f} us per slot-step,"
                     f" {stepped} of {slot_steps} slot-steps stepped")
    lines.append(f"  plain solver steps (vmap of fori_loop, no pool): {1e6 * plain_slot_s:.1f} us per slot-step")
    costs = {} if args.no_step_costs else step_costs(batch, count)
    if costs:
        lines.append("value_and_grad of the solver's loss, 1000 vmapped, us each (stand-ins are for timing only):")
    for name, micros in costs.items():
        lines.append(f"  {name:60s} {micros:6.1f} us")
    lines.append(f"load1 at the end {os.getloadavg()[0]:.1f}")
    print("\n".join(lines))
    if args.out:
        report = {"dims": args.dims, "group": list(key), "count": count, "prune": prune, "seconds": times, "counts": counts, "step_us": costs,
                  "start_pieces_s": pieces, "lane_widths": {str(w): v for w, v in by_width.items()},
                  "plain_step_us_per_slot": 1e6 * plain_slot_s}
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

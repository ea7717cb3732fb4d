"""Benchmark: our optimizer vs HS3 and OCHS on random problems after ICRA 2021 Table I.

Problems: :mod:`optimize.random_problems` (one object; 1-3 environment contacts,
sticking or sliding; 1-3 fingers with 1-3 sticking contacts each; planar and spatial;
a random feasible goal; weight along -y / -z), fixed seed. Every method gets the
same force budget and minimum normal force. Problems are grouped by shape ``(d,
n_fingers, n_av)``; per group, the baselines are one compiled ``jit(vmap(...))``
each (compiled ahead of time) and ours is ``optimize.search_batch`` (its lane
schedule, or ``--schedule chunks``), called once to compile and then timed; timings
exclude compilation.

Reported per method and dimension: S_crash, min S_slide, min S_engage, min S_stick
of the returned action (medians), the share of problems with every score positive,
and for ours the share with S_crash >= OCHS's - 1e-3; time per problem amortized
over each batch, and one problem alone (after compilation): the first ``--single``
problems of every shape group, each the median of 3 calls, summarized by the
median, 90th percentile and maximum over all of them.

Usage::

    .venv/bin/python benchmarks/bench_optimize.py --count 1000 --out benchmarks/results/optimize

Shape groups can run in separate processes (``--only-groups 0,3 --out PREFIX`` writes
``PREFIX_d{d}_g{index}.npz`` per group) and be summarized together afterwards
(``--merge --out PREFIX``); the problems are the same, drawn from ``--seed``.

``--host-devices N`` (a CPU: XLA's host device count, set before JAX starts) runs
every method on all N devices at once: ours with ``search_batch(devices=...)`` (one
lane pool and host thread per device), the baselines with
:func:`jaxscore.sharded_map` over a mesh of them (compiled by their first call). On
the 2-core CPU, ``--host-devices 2`` gives each core a device: XLA runs one device's
batched linear algebra on one thread. One problem alone runs on the first device.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import platform
import sys
import time

import _host_devices  # noqa: E402  (beside this script)

_host_devices.from_argv(sys.argv)  # before JAX starts

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxscore  # noqa: E402
from jaxscore._batch import default_mesh  # noqa: E402
from optimize._objective import Weights  # noqa: E402
from optimize._solve import RESULTS, default_solver, fast_solver, make_solver  # noqa: E402
from optimize.baselines import hs, ochs  # noqa: E402
from optimize.goal import with_slide_contacts  # noqa: E402
from optimize.random_problems import batch_problems, random_problem  # noqa: E402
from optimize.search import search, search_batch  # noqa: E402
from _results import write_results  # noqa: E402  (benchmarks/_results.py, beside this script)

FORCE_LIMIT = 100.0
MIN_NORMAL_FORCE = 0.1
WEIGHTS = Weights(crash=1.0, engage=0.0, stick=0.0, slide=0.0, barrier=1e-5)  # w_crash dominates


def _summary(scores: jaxscore.Scores) -> dict[str, np.ndarray]:
    def masked_min(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return np.where(mask.any(axis=1), np.where(mask, values, np.inf).min(axis=1), np.nan)

    engage = masked_min(np.asarray(scores.engage), np.asarray(scores.engage_mask))
    stick = masked_min(np.asarray(scores.stick), np.asarray(scores.stick_mask))
    slide = masked_min(np.asarray(scores.slide), np.asarray(scores.slide_mask))
    crash = np.asarray(scores.crash)
    positive = (crash > 0) & (np.nan_to_num(engage, nan=1.0) > 0)
    positive = positive & (np.nan_to_num(stick, nan=1.0) > 0) & (np.nan_to_num(slide, nan=1.0) > 0)
    return dict(crash=crash, engage=engage, stick=stick, slide=slide, positive=positive)


def _compiled(fn, *args):  # noqa: ANN001, ANN202
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - start


def _timed(compiled, *args):  # noqa: ANN001, ANN202
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - start


def solver_from_args(args: argparse.Namespace):  # noqa: ANN201
    if args.solver == "default":
        return default_solver()
    if args.solver == "fast":
        return fast_solver()
    if args.solver == "lbfgs":
        return make_solver("lbfgs", max_steps=args.lbfgs_steps, linesearch_steps=args.linesearch_steps)
    return make_solver("adam", max_steps=args.adam_steps, learning_rate=args.adam_lr)


def prune_from_args(args: argparse.Namespace) -> dict:
    """``search_batch``'s ``prune`` keyword for ``--prune`` (none given: the library's default)."""
    if args.prune == "default":
        return {}
    return {"prune": None if args.prune == "none" else float(args.prune)}


def run_group(problems: list, args: argparse.Namespace, single: int) -> dict:
    batch = batch_problems(problems, force_limit=FORCE_LIMIT, min_normal_force=MIN_NORMAL_FORCE)
    count = len(problems)
    keys = jax.random.split(jax.random.key(args.seed), count)
    solver = solver_from_args(args)
    restarts, rank, schedule = args.restarts, args.infeasible_rank, args.schedule
    prune = prune_from_args(args)

    devices = jax.local_devices() if (args.host_devices or 1) > 1 else None

    def ours_batch(p, key):  # noqa: ANN001, ANN202  (the batch: search_batch, --schedule)
        best = search_batch(p, key, restarts, WEIGHTS, solver, infeasible_rank=rank, chunk_size=count, progress=False,
                            schedule=schedule, devices=devices, **prune)
        return jax.block_until_ready((best.scores, best.status, best.goal_included))

    def hs3_one(q, kk):  # noqa: ANN001, ANN202
        out = hs(q, kk, starts=3)
        return jaxscore.scores(q.system, out.action), out.guards_met

    def ochs_one(q):  # noqa: ANN001, ANN202
        out = ochs(q)
        return jaxscore.scores(q.system, out.action), out.guards_met

    result: dict = {"count": count}
    methods = (("ours", ours_batch, (batch, jax.random.key(args.seed))), ("hs3", hs3_one, (batch, keys)), ("ochs", ochs_one, (batch,)))
    for name, fn, fn_args in methods:
        if name == "ours":  # not one jitted function: the first call compiles its parts
            _, compile_s = _timed(fn, *fn_args)
            out, run_s = _timed(fn, *fn_args)
        else:
            compiled, compile_s = _compiled(jax.vmap(fn), *fn_args)
            out, run_s = _timed(compiled, *fn_args)
        extra = {}
        if name != "ours" and devices:
            # The scores stay the one-device program's (rounding can differ between
            # programs); the time is that of every device at once, as ours.
            sharded = functools.partial(jaxscore.sharded_map, fn, mesh=default_mesh())
            _, sharded_compile_s = _timed(sharded, *fn_args)
            _, sharded_run_s = _timed(sharded, *fn_args)
            extra = {"run_s_one_device": run_s, "compile_s_one_device": compile_s}
            run_s, compile_s = sharded_run_s, sharded_compile_s
        summary = _summary(out[0])
        if name == "ours":
            summary["ok"] = np.isin(np.asarray(out[1]), [RESULTS.successful, RESULTS.max_steps_reached]) & np.asarray(out[2])
        else:
            summary["guards_met"] = np.asarray(out[1])
        summary["run_s"] = run_s
        summary["compile_s"] = compile_s
        summary.update(extra)
        print(f"  {name}: compile {compile_s:.1f} s, run {run_s:.3f} s", file=sys.stderr, flush=True)
        result[name] = summary
    if not single:
        return result
    # Problems alone, after compilation (ours: all restarts of one search, not under
    # vmap): the first `single` of the group, each the median of 3 calls. One
    # compilation per group. The group's problems narrowed to their sliding contacts,
    # as search_batch (and so the CLI) narrows its batch.
    batch = with_slide_contacts(batch)
    def ours_alone(p, k):  # noqa: ANN001, ANN202
        best = search(p, k, restarts, WEIGHTS, solver, infeasible_rank=rank)
        return best.scores, best.status, best.goal_included

    first = jax.tree.map(lambda x: x[0], batch)
    compiled, _ = _compiled(ours_alone, first, keys[0])
    times = []
    for index in range(min(single, count)):
        one = jax.tree.map(lambda x: x[index], batch)
        _timed(compiled, one, keys[index])
        times.append(float(np.median([_timed(compiled, one, keys[index])[1] for _ in range(3)])))
    result["ours"]["single_s"] = np.asarray(times)
    return result

def _draw_groups(rng: np.random.Generator, d: int, count: int, fingers: list[int]) -> list:
    groups: dict = collections.defaultdict(list)
    for _ in range(count):
        p = random_problem(rng, d, int(rng.choice(fingers)))
        groups[(p.n_actuated, p.n_av)].append(p)
    return sorted(groups.items())


def _save_group(path: str, key: tuple, result: dict) -> None:
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    flat = {f"{m}__{k}": np.asarray(v) for m in ("ours", "hs3", "ochs") for k, v in result[m].items()}
    np.savez_compressed(path, n_a=key[0], n_av=key[1], count=result["count"], load1_after=os.getloadavg()[0], **flat)


def _load_group(path: str) -> tuple[tuple, dict]:
    data = np.load(path)
    result: dict = {"count": int(data["count"]), "load1_after": float(data["load1_after"])}
    for name in data.files:
        if "__" in name:
            method, key = name.split("__")
            value = data[name]
            result.setdefault(method, {})[key] = float(value) if value.ndim == 0 else value
    return (int(data["n_a"]), int(data["n_av"])), result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="problems per dimension")
    parser.add_argument("--dims", default="2,3")
    parser.add_argument("--fingers", default="1,2,3", help="finger counts drawn from (uniformly)")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver", choices=("default", "fast", "adam", "lbfgs"), default="default",
                        help="default_solver(), fast_solver() (the same rules, 40 steps), or --lbfgs-steps / --adam-* ones")
    parser.add_argument("--lbfgs-steps", type=int, default=40)
    parser.add_argument("--linesearch-steps", type=int, default=5, help="lbfgs: 0 = no line search")
    parser.add_argument("--adam-steps", type=int, default=100)
    parser.add_argument("--adam-lr", type=float, default=0.1)
    parser.add_argument("--infeasible-rank", choices=("weighted", "fewest_negative"), default="weighted")
    parser.add_argument("--schedule", choices=("lanes", "chunks"), default="lanes", help="search_batch's schedule")
    parser.add_argument("--prune", default="default", help="search_batch's prune: a number, 'none', or 'default' (the library's)")
    parser.add_argument("--single", type=int, default=5, help="problems per shape group timed alone (0: none)")
    parser.add_argument("--only-groups", default=None, help="comma-separated group indices: run these, save each")
    parser.add_argument("--merge", action="store_true", help="summarize the saved groups of --out")
    parser.add_argument("--out", default=None, help="write OUT.json and OUT.txt")
    parser.add_argument("--host-devices", type=int, default=None, help="XLA host devices, every method on all of them (read before JAX starts)")
    args = parser.parse_args(argv)
    if (args.only_groups is not None or args.merge) and not args.out:
        parser.error("--only-groups and --merge need --out")
    rng = np.random.default_rng(args.seed)
    fingers = [int(f) for f in args.fingers.split(",")]
    report: dict = {
        "machine": f"{platform.node()} {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()} load1={os.getloadavg()[0]:.1f}",
        "jax": jax.__version__,
        "device": str(jax.devices()[0]) + (f" (and {len(jax.devices()) - 1} more)" if len(jax.devices()) > 1 else ""),
        "args": vars(args),
        "force_limit": FORCE_LIMIT,
        "min_normal_force": MIN_NORMAL_FORCE,
        "weights": WEIGHTS._asdict(),
        "solver": (" ".join(default_solver.__doc__.split()[:40]) if args.solver == "default" else args.solver),
        "dims": {},
    }
    lines = []
    for d in (int(x) for x in args.dims.split(",")):
        groups = _draw_groups(rng, d, args.count, fingers)
        results = []
        for index, (key, problems) in enumerate(groups):
            path = f"{args.out}_d{d}_g{index}.npz" if args.out else ""
            if args.merge:
                loaded_key, result = _load_group(path)
                assert loaded_key == key, (loaded_key, key)
                results.append((key, result))
                continue
            if args.only_groups is not None and index not in {int(i) for i in args.only_groups.split(",")}:
                continue
            print(f"d={d} n_a={key[0]} n_av={key[1]}: {len(problems)} problems", file=sys.stderr, flush=True)
            result = run_group(problems, args, single=args.single)
            result["load1_after"] = os.getloadavg()[0]
            if args.only_groups is not None:
                _save_group(path, key, result)
            results.append((key, result))
            # No later group has these shapes. Every executable holds memory maps, and
            # at Linux's vm.max_map_count XLA:CPU fails ("Cannot allocate memory"):
            # with --host-devices 2 (each device compiles its own) at the fourth
            # planar group.
            jax.clear_caches()
        if args.only_groups is not None:
            continue
        stats, data = summarize(results)
        report["dims"][str(d)] = stats
        if args.out:  # per-problem values, in the order of the sorted shape groups
            np.savez_compressed(args.out + f"_d{d}_per_problem.npz",
                                **{f"{m}_{k}": v for (m, k), v in data.items() if np.asarray(v).dtype != object})
        lines.append(f"d={d}: {stats['count']} problems in {stats['groups']} shape groups")
        for method in ("ours", "hs3", "ochs"):
            s = stats[method]
            lines.append(
                f"  {method:5s} crash {s['median_crash']:.4f}  min slide {s['median_min_slide']:.4f}  "
                f"min engage {s['median_min_engage']:.3f}  min stick {s['median_min_stick']:.3f}  "
                f"all>0 {100 * s['all_positive_share']:.1f}%  {s['amortized_ms_per_problem']:.2f} ms/problem (batch)"
                + (f", {s['amortized_ms_per_problem_one_device']:.2f} on one device" if "amortized_ms_per_problem_one_device" in s else "")
            )
        o = stats["ours"]
        lines.append(f"  ours single problem (after compile), {o['single_problems_timed']} problems: median "
                     f"{o['single_problem_ms_median']:.1f} ms, 90th percentile {o['single_problem_ms_p90']:.1f} ms, "
                     f"max {o['single_problem_ms_max']:.1f} ms")
        lines.append("  targets: " + json.dumps(stats["targets"]))
        _write(args.out, report, lines)
    return 0


def summarize(results: list) -> tuple[dict, dict]:
    """Statistics over the groups' results (``[(shape key, run_group result)]``)."""
    merged: dict = collections.defaultdict(list)
    run_s = collections.Counter()
    compile_s = collections.Counter()
    singles = []
    detail = []
    for (n_a, n_av), result in results:
        detail.append({"n_a": n_a, "n_av": n_av, "count": result["count"], "load1_after": result["load1_after"],
                       **{f"{m}_{k}": result[m][k] for m in ("ours", "hs3", "ochs") for k in ("run_s", "compile_s")}})
        if "single_s" in result["ours"]:
            detail[-1]["ours_single_ms"] = [1e3 * float(t) for t in np.atleast_1d(result["ours"]["single_s"])]
        for method in ("ours", "hs3", "ochs"):
            for key, value in result[method].items():
                if key in ("run_s", "compile_s", "single_s", "run_s_one_device", "compile_s_one_device"):
                    continue
                merged[(method, key)].append(np.asarray(value))
            run_s[method] += result[method]["run_s"]
            compile_s[method] += result[method]["compile_s"]
            if "run_s_one_device" in result[method]:
                run_s[method + "_one_device"] += result[method]["run_s_one_device"]
        if "single_s" in result["ours"]:
            singles.append(np.atleast_1d(result["ours"]["single_s"]))
    data = {k: np.concatenate(v) for k, v in merged.items()}
    count = len(data[("ours", "crash")])
    stats: dict = {"count": count, "groups": len(results), "group_detail": detail}
    for method in ("ours", "hs3", "ochs"):
        stats[method] = {
            "median_crash": float(np.nanmedian(data[(method, "crash")])),
            "median_min_slide": float(np.nanmedian(data[(method, "slide")])),
            "median_min_engage": float(np.nanmedian(data[(method, "engage")])),
            "median_min_stick": float(np.nanmedian(data[(method, "stick")])),
            "all_positive_share": float(np.mean(data[(method, "positive")])),
            "amortized_ms_per_problem": 1e3 * run_s[method] / count,
            "compile_s_total": compile_s[method],
        }
        if method + "_one_device" in run_s:  # --host-devices: the baselines' one-device program too
            stats[method]["amortized_ms_per_problem_one_device"] = 1e3 * run_s[method + "_one_device"] / count
    singles = 1e3 * np.concatenate(singles) if singles else np.full(1, np.nan)
    stats["ours"]["single_problem_ms_median"] = float(np.median(singles))
    stats["ours"]["single_problem_ms_p90"] = float(np.percentile(singles, 90))
    stats["ours"]["single_problem_ms_max"] = float(np.max(singles))
    stats["ours"]["single_problems_timed"] = int(np.sum(np.isfinite(singles)))
    guards = data[("hs3", "guards_met")] | data[("ochs", "guards_met")]
    ours_pos = data[("ours", "positive")]
    baseline_pos = data[("hs3", "positive")] | data[("ochs", "positive")]
    crash_gap = data[("ours", "crash")] - data[("ochs", "crash")]
    ochs_pos = data[("ochs", "positive")]

    def share(values: np.ndarray, where: np.ndarray):  # noqa: ANN202
        return float(np.mean(values[where])) if where.any() else None

    stats["targets"] = {
        "crash_ge_ochs_minus_1e-3_share": float(np.mean(crash_gap >= -1e-3)),
        "ours_positive_where_a_baseline_meets_guards_share": share(ours_pos, guards),
        "baseline_guards_met_count": int(guards.sum()),
        "ours_positive_count": int(ours_pos.sum()),
        "best_baseline_positive_count": int(max(data[("hs3", "positive")].sum(), ochs_pos.sum())),
        "ours_ok_status_share": float(np.mean(data[("ours", "ok")])),
        "baseline_all_positive_count": int(baseline_pos.sum()),
        "ours_positive_where_a_baseline_all_positive_share": share(ours_pos, baseline_pos),
        # Where OCHS's own action has every score positive, ours must keep S_crash.
        "ochs_all_positive_count": int(ochs_pos.sum()),
        "crash_ge_ochs_minus_1e-3_share_where_ochs_all_positive": share(crash_gap >= -1e-3, ochs_pos),
        "crash_ge_ochs_minus_1e-3_share_where_ours_all_positive": share(crash_gap >= -1e-3, ours_pos),
    }
    return stats, data


def _write(out: str | None, report: dict, lines: list) -> None:
    report["machine_end"] = f"load1={os.getloadavg()[0]:.1f} at {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}"
    text = "\n".join([report["machine"], report["machine_end"], f"jax {report['jax']} on {report['device']}", *lines])
    print(text)
    if out:  # OUT.json and OUT.txt
        write_results(out, report, [text])


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: XLA CPU flags against the default, on one shape group's searches.

``XLA_FLAGS`` is read once per process, when JAX starts its CPU backend, so each
setting runs in its own child process; the settings alternate, round after round,
so a drifting machine load hits them alike. Each child times, after a first call
that compiles it:

- ``search_batch`` on every problem of one shape group of ``bench_optimize.py``'s
  draw (4 restarts, the default solver; the smallest of 3 calls), per problem;
- ``jax.jit(search)`` alone on the group's first 8 problems that are not certified
  infeasible (those run the solves; the smallest of 5 calls each; their median).

It also keeps the batch's best S_crash per problem, so the report can say how far
each setting's results are from the default's (a flag that reorders a sum moves
them by rounding).

``--workload cli`` times the command line's subcommands in-process instead (the
process's flags apply to all of them): ``score --json`` on 5000 mixed systems of 4
shape groups and on 20000 planar blocks (an NPZ), ``sweep all`` (the README's main
job) and ``optimize`` on its default example. Each runs once cold (no persistent
cache: every program compiles) and then twice warm (the smaller time is kept).

Usage::

    .venv/bin/python benchmarks/bench_xla_flags.py --rounds 2 --out benchmarks/results/xla_flags_cpu_d2
    .venv/bin/python benchmarks/bench_xla_flags.py --workload cli --rounds 3 --out benchmarks/results/xla_flags_cpu_cli
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

RESTARTS = 4
SETTINGS = ("", "--xla_cpu_multi_thread_eigen=false")
"""The default, and Eigen's dot and linear-algebra kernels on the calling thread only
(XLA's CPU default runs them on a thread pool, whose hand-offs cost more than the
small matrices here take)."""


def child(dims: int, group: tuple[int, int], crash_file: str) -> dict:
    """One setting's timings (the process's own ``XLA_FLAGS``)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import jax

    jax.config.update("jax_enable_x64", True)
    import bench_optimize
    import bench_search_parts
    import bench_search_pipeline
    from optimize._solve import default_solver
    from optimize.goal import forces_infeasible

    search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function
    problems, batch = bench_search_parts.shape_group(dims, group)
    count = len(problems)
    solver = default_solver()

    def run_batch():  # noqa: ANN202
        return search_module.search_batch(
            batch, jax.random.key(0), RESTARTS, bench_optimize.WEIGHTS, solver, chunk_size=count, progress=False
        )

    start = time.perf_counter()
    best = jax.block_until_ready(run_batch())
    first = time.perf_counter() - start
    batch_times = []
    for _ in range(3):
        start = time.perf_counter()
        best = jax.block_until_ready(run_batch())
        batch_times.append(time.perf_counter() - start)
    np.save(crash_file, np.asarray(best.scores.crash))

    certified = np.asarray(jax.vmap(forces_infeasible)(batch))
    single = jax.jit(search_module.search, static_argnames=("restarts", "weights", "solver"))
    alone = []
    for index in np.flatnonzero(~certified)[:8]:
        problem = jax.tree.map(lambda x: x[index], batch)  # noqa: B023

        def run_one():  # noqa: ANN202
            return single(problem, jax.random.key(0), restarts=RESTARTS, weights=bench_optimize.WEIGHTS, solver=solver)  # noqa: B023

        alone.append(bench_search_pipeline._best_time(run_one, repeats=5)[1])
    return {
        "count": count,
        "batch_ms_per_problem": 1e3 * min(batch_times) / count,
        "first_call_s": first,
        "alone_ms": [1e3 * t for t in alone],
        "alone_median_ms": float(1e3 * np.median(alone)),
        "all_positive": int(np.sum(np.asarray(best.status) == 0)),
        "load1": os.getloadavg()[0],
    }


def _run_child(arguments: list[str], flags: str) -> dict:
    """This script as a child process with ``XLA_FLAGS=flags``; its last line of output, parsed."""
    command = [sys.executable, os.path.abspath(__file__), *arguments]
    done = subprocess.run(command, env=dict(os.environ, XLA_FLAGS=flags), capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


CLI_NPZ_BLOCKS = 20_000


def child_cli(scratch: str) -> dict:
    """The command line's subcommands, cold then warm, under the process's own ``XLA_FLAGS``."""
    import contextlib
    import io as std_io

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path.insert(0, os.path.join(root, "tests"))
    import jax
    from test_cli_score import _mixed_systems

    from jaxscore import io
    from jaxscore.cli import main as cli_main

    json_path = os.path.join(scratch, "mixed.json")
    with open(json_path, "w", encoding="utf-8") as handle:
        json.dump(_mixed_systems(5000), handle)
    npz_path = os.path.join(scratch, "blocks.npz")
    jax.config.update("jax_enable_x64", True)  # the example's float64, as the CLI reads it
    system, action = io.load_npz(os.path.join(root, "examples", "planar_block_sweep.npz"))
    repeat = -(-CLI_NPZ_BLOCKS // len(np.asarray(system.mu)))
    tile = lambda leaf: np.concatenate([np.asarray(leaf)] * repeat)[:CLI_NPZ_BLOCKS]  # noqa: E731
    io.save_npz(npz_path, jax.tree.map(tile, system), jax.tree.map(tile, action))
    tasks = {
        "score_json_5000_mixed": ["score", "--json", json_path],
        f"score_npz_{CLI_NPZ_BLOCKS}_blocks": ["score", "--json", npz_path],
        "sweep_all": ["sweep", "all", "--out", os.path.join(scratch, "sweeps")],
        "optimize_default": ["optimize", "--json"],
    }
    times = {}
    for name, argv in tasks.items():
        runs = []
        for _ in range(3):
            start = time.perf_counter()
            with contextlib.redirect_stdout(std_io.StringIO()):
                code = cli_main(argv)
            runs.append(time.perf_counter() - start)
            if code != 0:
                raise SystemExit(f"jaxscore {' '.join(argv)}: exit {code}")
        times[name] = {"cold_s": runs[0], "warm_s": min(runs[1:])}
    return {"times": times, "load1": os.getloadavg()[0]}


def main_cli(rounds: int, out: str | None) -> int:
    """``--workload cli``: alternate the settings' child processes, then report warm ratios."""
    runs = []
    with tempfile.TemporaryDirectory() as scratch:
        for round_index in range(rounds):
            for flags in SETTINGS:
                run = _run_child(["--workload", "cli", "--child", scratch], flags)
                run.update(round=round_index, flags=flags or "(default)")
                runs.append(run)
                summary = ", ".join(f"{name} {t['warm_s']:.2f} s" for name, t in run["times"].items())
                print(f"round {round_index} {run['flags']}: warm {summary}", flush=True)
    names = list(runs[0]["times"])
    lines = [f"{platform.machine()} cpus={os.cpu_count()}: jaxscore subcommands in-process, cold (no persistent cache) then "
             "the smaller of 2 warm runs; each setting in its own process, settings alternating",
             f"{'round':>5} {'XLA_FLAGS':36s} {'task':28s} {'cold s':>7} {'warm s':>7} {'warm ratio':>10} {'load1':>5}"]
    for run in runs:
        base = next(r for r in runs if r["round"] == run["round"] and r["flags"] == "(default)")
        for name in names:
            t = run["times"][name]
            lines.append(f"{run['round']:>5} {run['flags']:36s} {name:28s} {t['cold_s']:7.2f} {t['warm_s']:7.2f} "
                         f"{t['warm_s'] / base['times'][name]['warm_s']:10.2f} {run['load1']:5.1f}")
    print("\n".join(lines))
    if out:
        from _results import write_results

        write_results(out, {"workload": "cli", "runs": runs}, lines)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--group", default="6,1", help="n_a,n_av of the shape group")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", default=None)
    parser.add_argument("--workload", choices=("search", "cli"), default="search")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)  # a file for the child's S_crash (cli: a folder)
    args = parser.parse_args(argv)
    if args.workload == "cli":
        if args.child:
            print(json.dumps(child_cli(args.child)))
            return 0
        return main_cli(args.rounds, args.out)
    group = tuple(int(x) for x in args.group.split(","))
    if args.child:
        print(json.dumps(child(args.dims, group, args.child)))
        return 0

    runs = []
    with tempfile.TemporaryDirectory() as scratch:
        for round_index in range(args.rounds):
            for setting_index, flags in enumerate(SETTINGS):
                crash_file = os.path.join(scratch, f"crash_{round_index}_{setting_index}.npy")
                run = _run_child(["--dims", str(args.dims), "--group", args.group, "--child", crash_file], flags)
                run.update(round=round_index, flags=flags or "(default)", crash=np.load(crash_file).tolist())
                runs.append(run)
                print(f"round {round_index} {run['flags']}: batch {run['batch_ms_per_problem']:.2f} ms/problem, "
                      f"alone {run['alone_median_ms']:.1f} ms", flush=True)

    default_crash = np.asarray(runs[0]["crash"])
    lines = [f"{platform.machine()} cpus={os.cpu_count()} d={args.dims} group n_a={group[0]} n_av={group[1]}: "
             f"{runs[0]['count']} problems x {RESTARTS} restarts (bench_optimize.py's draw)",
             "each setting in its own process, settings alternating; ratios against the default of the same round",
             f"{'round':>5} {'XLA_FLAGS':36s} {'batch ms/pb':>11} {'ratio':>6} {'alone median ms':>15} {'ratio':>6} "
             f"{'all +':>5} {'max |dS_crash|':>14} {'load1':>5}"]
    for run in runs:
        base = next(r for r in runs if r["round"] == run["round"] and r["flags"] == "(default)")
        gap = float(np.max(np.abs(np.asarray(run["crash"]) - default_crash)))
        lines.append(f"{run['round']:>5} {run['flags']:36s} {run['batch_ms_per_problem']:11.2f} "
                     f"{run['batch_ms_per_problem'] / base['batch_ms_per_problem']:6.2f} {run['alone_median_ms']:15.1f} "
                     f"{run['alone_median_ms'] / base['alone_median_ms']:6.2f} {run['all_positive']:5d} {gap:14.2e} "
                     f"{run['load1']:5.1f}")
    print("\n".join(lines))
    if args.out:
        from _results import write_results

        write_results(args.out, {"dims": args.dims, "group": list(group), "runs": runs}, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

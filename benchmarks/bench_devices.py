"""Benchmark: ``search_batch`` on one CPU device against ``devices=`` over several, each in its own process.

``bench_search_options.py --compare devices`` runs both variants in one process
with several host devices, where one pool may not run as it would in a process of
one device. Here every round starts two processes, one per setting, in turn
(alternating which goes first): ``--host-devices 1`` with the default one pool, and
``--host-devices N`` with ``devices=jax.local_devices()``. Each process times
``search_batch`` on one shape group of ``bench_optimize.py``'s draw ``--repeats``
times after a first call and prints the median. A persistent compilation cache
(``--cache``) makes every process after a setting's first load its programs instead
of compiling them. The two settings' results are compared problem by problem (best
S_crash, status).

Usage::

    .venv/bin/python benchmarks/bench_devices.py --dims 2 --group 9,1 --rounds 4 --repeats 3 --out benchmarks/results/devices_processes_cpu_d2_g91
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _host_devices  # beside this script

HERE = Path(__file__).resolve().parent


def child(args: argparse.Namespace) -> int:
    """One process: time search_batch on the group, print JSON (times, per-problem results)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import bench_optimize
    from bench_search_parts import shape_group
    from optimize.search import search_batch

    key = tuple(int(x) for x in args.group.split(","))
    problems, batch = shape_group(args.dims, key, args.count)
    devices = jax.local_devices() if args.host_devices > 1 else None

    def call():  # noqa: ANN202
        best = search_batch(batch, jax.random.key(0), args.restarts, bench_optimize.WEIGHTS, chunk_size=len(problems),
                            progress=False, devices=devices)
        return jax.block_until_ready((best.scores.crash, best.status))

    start = time.perf_counter()
    call()
    first = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        crash, status = call()
        times.append(time.perf_counter() - start)
    print(json.dumps({"devices": len(jax.local_devices()), "count": len(problems), "first_s": first, "times_s": times,
                      "crash": np.asarray(crash).tolist(), "status": np.asarray(status).tolist()}))
    return 0


def main(argv: list[str] | None = None) -> int:
    _host_devices.from_argv(sys.argv if argv is None else argv)  # a child's device count, before JAX starts
    from bench_search_parts import add_group_arguments  # beside this script (imports JAX)

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_group_arguments(parser)  # --dims, --group
    parser.add_argument("--count", type=int, default=1000, help="problems drawn (as bench_optimize.py)")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--devices", type=int, default=2, help="host devices of the split setting")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per process")
    parser.add_argument("--cache", default=None, help="persistent compilation cache directory (default: a temporary one)")
    parser.add_argument("--out", default=None)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--host-devices", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return child(args)
    import numpy as np

    from _results import write_results

    cache = args.cache or tempfile.mkdtemp(prefix="jaxscore_devices_cache_")
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
    base = [sys.executable, str(Path(__file__).resolve()), "--child", "--dims", str(args.dims), "--group", args.group,
            "--count", str(args.count), "--restarts", str(args.restarts), "--repeats", str(args.repeats)]
    settings = {1: "one pool, one device", args.devices: f"devices= over {args.devices} host devices"}
    runs: dict = {1: [], args.devices: []}
    lines = [f"d={args.dims} group {args.group}, {args.restarts} restarts; each setting in its own process, alternating;"
             f" load1 {os.getloadavg()[0]:.2f} at start",
             "round setting                          first call s   median ms per problem"]
    for round_index in range(args.rounds):
        order = (1, args.devices) if round_index % 2 == 0 else (args.devices, 1)
        for count in order:
            done = subprocess.run(base + ["--host-devices", str(count)], env=env, capture_output=True, text=True, cwd=HERE)
            if done.returncode != 0:
                print(done.stderr[-3000:], file=sys.stderr)
                return 1
            result = json.loads(done.stdout.strip().splitlines()[-1])
            assert result["devices"] == count, (result["devices"], count)  # the flag reached the child's JAX
            runs[count].append(result)
            per_problem = 1e3 * float(np.median(result["times_s"])) / result["count"]
            lines.append(f"{round_index:5d} {settings[count]:32s} {result['first_s']:12.1f}   {per_problem:.2f}")
            print(lines[-1], flush=True)
    medians = {count: [1e3 * float(np.median(r["times_s"])) / r["count"] for r in results] for count, results in runs.items()}
    ratios = [split / one for split, one in zip(medians[args.devices], medians[1])]
    one, split = runs[1][-1], runs[args.devices][-1]
    gap = np.asarray(split["crash"]) - np.asarray(one["crash"])
    lines.append(f"split / one, per round: {', '.join(f'{r:.2f}' for r in ratios)}; median {float(np.median(ratios)):.2f}")
    lines.append(f"results (last round): S_crash moved by more than 1e-9 on {int(np.sum(np.abs(gap) > 1e-9))} of {gap.size}"
                 f" ({gap.min():.1e} to {gap.max():.1e}), status on {int(np.sum(np.asarray(split['status']) != np.asarray(one['status'])))}")
    print("\n".join(lines[-2:]))
    if args.out:
        write_results(args.out, {"args": vars(args), "settings": {str(k): v for k, v in settings.items()},
                                 "ms_per_problem": {str(k): v for k, v in medians.items()}, "ratios": ratios}, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

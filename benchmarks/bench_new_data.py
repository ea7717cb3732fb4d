"""Benchmark: what ``search_batch`` pays for a second batch of new data, same shapes.

One shape group of ``bench_optimize.py``'s draw (same budget, weights, 4 restarts) is
split into two halves of equal size. ``search_batch`` runs on the first half (it
compiles), on the first half again (warm), then on the second half: the same shapes
and batch size, other problems. Prints each call's seconds and the XLA compilations
it made, counted by function (``jax_log_compiles``). A compilation on the second half
is one whose shape the data chose: a lane count. Also prints the process's memory
maps after each call: every compiled executable holds some.

``--before COMMIT`` runs the code with ``optimize/_lanes.py`` of ``COMMIT`` and the
padded sizes of then (``bench_search_options.py --compare widths``). Run each variant
in its own process, so both start with empty compile caches.

Usage::

    .venv/bin/python benchmarks/bench_new_data.py --dims 2 --group 9,1 --out benchmarks/results/new_data_cpu_d2
    .venv/bin/python benchmarks/bench_new_data.py --dims 2 --group 9,1 --before 8be96ba --out benchmarks/results/new_data_cpu_d2_before
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import logging
import os
import platform
import re
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_options  # noqa: E402
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402
from optimize.search import search_batch  # noqa: E402


class _Compilations(logging.Handler):
    """Counts jax's "Finished XLA compilation of jit(NAME)" records by NAME."""

    def __init__(self) -> None:
        super().__init__()
        self.counts: collections.Counter = collections.Counter()
        self.seconds = 0.0

    def emit(self, record: logging.LogRecord) -> None:
        found = re.match(r"Finished XLA compilation of jit\((.*?)\) in ([0-9.e-]+) sec", record.getMessage())
        if found:
            self.counts[found.group(1)] += 1
            self.seconds += float(found.group(2))


def _memory_maps() -> int | None:
    """The process's memory mappings (Linux), which compiled executables hold: at
    ``vm.max_map_count`` (65530 by default) XLA:CPU's LLVM fails with "Cannot allocate
    memory" however much memory is free."""
    try:
        with open("/proc/self/maps") as maps:
            return sum(1 for _ in maps)
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench_search_parts.add_group_arguments(parser)
    parser.add_argument("--before", default=None, help="a commit: its optimize/_lanes.py and padded sizes")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    found = bench_search_parts.group_from_args(args)
    if found is None:
        return 1
    key, problems, _ = found
    half = len(problems) // 2
    halves = {"first half": problems[:half], "second half": problems[half : 2 * half]}
    batches = {
        name: batch_problems(chunk, force_limit=bench_optimize.FORCE_LIMIT, min_normal_force=bench_optimize.MIN_NORMAL_FORCE)
        for name, chunk in halves.items()
    }
    handler = _Compilations()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)  # jax logs compilations at WARNING with jax_log_compiles
    logger.propagate = False  # counted, not printed
    jax.config.update("jax_log_compiles", True)
    variant = "the code" if args.before is None else f"optimize/_lanes.py of {args.before}"
    lines = [
        f"{platform.machine()} cpus={os.cpu_count()} load1={os.getloadavg()[0]:.1f} jax {jax.__version__}",
        f"d={args.dims} group n_a={key[0]} n_av={key[1]}: two halves of {half} problems, {args.restarts} restarts; {variant}",
    ]
    rows = []
    context = contextlib.nullcontext() if args.before is None else bench_search_options._widths_variant(False, args.before)
    with context:
        for name in ("first half", "first half", "second half"):
            handler.counts.clear()
            handler.seconds = 0.0
            start = time.perf_counter()
            best = search_batch(batches[name], jax.random.key(0), args.restarts, bench_optimize.WEIGHTS, progress=False)
            jax.block_until_ready(best.scores)
            seconds = time.perf_counter() - start
            heavy = {k: v for k, v in sorted(handler.counts.items()) if not k.startswith(("_take", "_scatter", "convert_element_type"))}
            maps = _memory_maps()
            rows.append(dict(call=name, seconds=seconds, compilations=sum(handler.counts.values()),
                             compile_seconds=handler.seconds, by_function=dict(handler.counts), memory_maps=maps))
            lines.append(f"  {name:12s} {seconds:6.1f} s, {sum(handler.counts.values()):3d} compilations"
                         f" ({handler.seconds:.1f} s of XLA compiling), {maps} memory maps after: {heavy}")
            print(lines[-1], flush=True)
    lines.append(f"load1 at the end {os.getloadavg()[0]:.1f}")
    if args.out:
        write_results(args.out, {"dims": args.dims, "group": list(key), "before": args.before, "calls": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

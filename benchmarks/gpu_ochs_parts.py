"""Where OCHS's batch time goes, by shape group: its velocity command, then the whole
baseline (velocity plus force QPs), and HS3, each one jitted ``vmap`` over the group.

On a GPU the planar ``n_a = 9`` groups took OCHS several times longer per problem than
the ``n_a = 3, 6`` groups (docs/benchmark_log.md, GPU); this splits it.
Median of 10 warm calls per part.

Usage::

    python3 benchmarks/gpu_ochs_parts.py --dims 2 --groups 6,1 9,1
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_search_parts  # noqa: E402  (beside this script)
from optimize.baselines import hs, ochs, ochs_velocity_command  # noqa: E402


def _median_ms(fn, *args) -> float:  # noqa: ANN001
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(10):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--groups", nargs="+", default=["6,1", "9,1"])
    args = parser.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0]}", flush=True)
    parts = {
        "ochs velocity": jax.jit(jax.vmap(ochs_velocity_command)),
        "ochs (velocity + forces)": jax.jit(jax.vmap(ochs)),
        "hs3": jax.jit(jax.vmap(lambda p, k: hs(p, k))),
    }
    for group in args.groups:
        key = tuple(int(x) for x in group.split(","))
        problems, batch = bench_search_parts.shape_group(args.dims, key)
        if problems is None:
            print(f"no shape group {key}", file=sys.stderr)
            return 1
        count = len(problems)
        keys = jax.random.split(jax.random.key(0), count)
        cells = []
        for name, fn in parts.items():
            ms = _median_ms(fn, batch, keys) if name == "hs3" else _median_ms(fn, batch)
            cells.append(f"{name} {ms:.2f} ms ({1e3 * ms / count:.0f} us/problem)")
        print(f"d={args.dims} {key} {count} problems: " + " | ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

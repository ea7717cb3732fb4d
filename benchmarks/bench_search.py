"""Batch action search throughput: (systems x restarts) solved per second.

Not a test: a script writing ``<out>.json`` / ``<out>.txt``. Problems: the paper's
planar block (``planar_block`` at random ``p_x``) with the goal "block moves right
at 1 m/s" (``G = [1 0 0 0 0]``, ``b_G = 1``, ``n_av = 1``), force budget 50 N.
Each system gets ``--restarts`` starts (:func:`optimize.search.search`, OCHS first),
all solved by the default solver; the batch goes through
:func:`jaxscore._batch.sharded_map` (all local devices). Timing: median of calls
after a warm-up call, ``jax.block_until_ready``.

Usage::

    .venv/bin/python benchmarks/bench_search.py --batches 16 64 --out benchmarks/results/search_cpu
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import jaxscore  # noqa: E402
from jaxscore._batch import sharded_map  # noqa: E402
from optimize.goal import make_problem  # noqa: E402
from optimize.search import search  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_scores import machine  # noqa: E402


def _problem(p_x: jax.Array) -> Any:
    system, _ = jaxscore.builders.planar_block(alpha=jnp.zeros((), p_x.dtype), p_x=p_x, dtype=p_x.dtype)
    G = jnp.zeros((1, 5), p_x.dtype).at[0, 0].set(1.0)
    return make_problem(system, G, jnp.ones(1, p_x.dtype), n_av=1, force_limit=50.0)


def problems(batch: int, dtype: Any, seed: int = 0) -> tuple[Any, jax.Array]:
    rng = np.random.default_rng(seed)
    p_x = jnp.asarray(rng.uniform(-0.4, 0.4, batch), dtype)
    built = jax.block_until_ready(jax.jit(jax.vmap(_problem))(p_x))
    keys = jax.random.split(jax.random.key(seed), batch)
    return built, keys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batches", nargs="+", type=int, default=[16, 64])
    parser.add_argument("--restarts", type=int, default=8)
    parser.add_argument("--dtypes", nargs="+", default=["float64"])
    parser.add_argument("--chunk-size", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-call-s", type=float, default=60.0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    result: dict[str, Any] = {"machine": machine(), "args": {k: str(v) for k, v in vars(args).items()}, "runs": []}
    # One callable object for every call: sharded_map caches its compiled program per callable.
    search_one = functools.partial(search, restarts=args.restarts)
    for dtype_name in args.dtypes:
        previous = None
        for batch in args.batches:
            row: dict[str, Any] = {"dtype": dtype_name, "batch": batch, "restarts": args.restarts}
            if previous is not None and previous[1] * batch / previous[0] > args.max_call_s:
                row["error"] = "skipped: projected past --max-call-s"
                result["runs"].append(row)
                continue
            built, keys = problems(batch, jnp.dtype(dtype_name))

            def call() -> Any:
                return sharded_map(search_one, built, keys, chunk_size=args.chunk_size)

            start = time.perf_counter()
            out = jax.block_until_ready(call())
            row["first_call_s"] = time.perf_counter() - start
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                jax.block_until_ready(call())
                times.append(time.perf_counter() - start)
            median = statistics.median(times)
            row.update(
                median_s=median,
                times_s=times,
                systems_per_s=batch / median,
                solves_per_s=batch * args.restarts / median,
                successful_fraction=float(np.mean(np.asarray(out.status) == 0)),
                feasible_fraction=float(np.mean(np.isfinite(np.asarray(out.objective)))),
            )
            previous = (batch, median)
            result["runs"].append(row)
            print(_format_row(row), flush=True)
    result["machine"]["load_average_end"] = os.getloadavg()
    text = _format(result)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for suffix, content in ((".json", json.dumps(result, indent=1)), (".txt", text)):
        tmp = args.out.with_suffix(suffix + ".tmp")
        tmp.write_text(content)
        tmp.replace(args.out.with_suffix(suffix))
    print(text)
    return 0


def _format_row(row: dict[str, Any]) -> str:
    head = f"{row['dtype']:8s} batch {row['batch']:>7d} x {row['restarts']} restarts"
    if "error" in row:
        return f"{head}  {row['error']}"
    return (f"{head}  {row['solves_per_s']:>10.4g} (system x restart)/s  {row['systems_per_s']:>10.4g} systems/s  "
            f"median {row['median_s']:.3f} s (first call {row['first_call_s']:.1f} s)  "
            f"status successful {row['successful_fraction']:.2f}, feasible {row['feasible_fraction']:.2f}")


def _format(result: dict[str, Any]) -> str:
    m = result["machine"]
    lines = [
        "jaxscore batch action search throughput (benchmarks/bench_search.py)",
        f"date {m['date_utc']}; CPU {m['cpu_model']} ({m['cpus_usable']} usable of {m['cpu_count']} cores); "
        f"backend {m['backend']}; devices {m['devices']}; jax {m['jax']}",
        f"load average start {m['load_average_start']}, end {m.get('load_average_end')}",
        "",
    ]
    lines.extend(_format_row(row) for row in result["runs"])
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())

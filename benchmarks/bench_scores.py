"""Batched scoring throughput: ``jit(vmap(jaxscore.scores))`` vs the numpy reference loop.

Not a test: a script that writes its numbers to ``benchmarks/results/`` with the
machine described. Two workloads:

* ``planar``: the paper's block (``jaxscore.builders.planar_block``, n = 5, l = 3,
  d = 2), random ``alpha`` and ``p_x``;
* ``spatial``: random physical spatial systems from ``tests/random_systems.py``
  (one rigid body and two point fingers: n = 12, l = 5, d = 3, n_av = 3), a pool
  of distinct systems tiled on the device up to the batch size.

Entries: ``jit_vmap`` is ``jax.jit(jax.vmap(jaxscore.scores))`` (the exact path,
one device); ``batch_scores`` is :func:`jaxscore._batch.batch_scores` (the fast
path with exact fallback per chunk, all local devices); ``batch_scores_exact``
the same with ``fast=False``. On a CPU, ``--host-devices 2`` splits the host into
two XLA devices (``--xla_force_host_platform_device_count``, set before jax is
imported) so ``batch_scores`` runs one shard per core: XLA runs the batched
LAPACK calls of one device on one thread.

Each timing is the median of several calls after a warm-up call, with
``jax.block_until_ready``. The numpy reference (``tests/reference.py``, one
system at a time in Python) is timed in the same run on the same systems, so
the speed-up column stays meaningful on a machine shared with other jobs.

``--profile`` adds where the time goes: the score's sub-functions timed alone
at one batch size, the linear-algebra calls at the shapes they see, and the
custom calls (LAPACK / cuSOLVER kernels) in the compiled program.

Usage (CPU, what benchmarks/results/scores_cpu.* hold)::

    .venv/bin/python benchmarks/bench_scores.py --profile --out benchmarks/results/scores_cpu

GPU: see benchmarks/gpu_run.sh.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import platform
import re
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import _host_devices  # beside this script

ROOT = Path(__file__).resolve().parents[1]


_HOST_DEVICES = _host_devices.from_argv(sys.argv)

sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the numpy reference and random systems live there

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64 available; each run picks its dtype

import jax.numpy as jnp  # noqa: E402

import jaxscore  # noqa: E402
import random_systems  # noqa: E402
import reference  # noqa: E402
from jaxscore import _fast, _linalg, _nominal, _scores  # noqa: E402
from jaxscore._batch import batch_scores  # noqa: E402

SPATIAL_SHAPE = random_systems.Shape("physical", d=3, n_contacts=5, n_av=3, n_bodies=1, n_fingers=2)


# --- workloads ---------------------------------------------------------------------------


@jax.jit
def _planar_from_parameters(alpha: jax.Array, p_x: jax.Array) -> tuple[Any, Any]:
    return jax.vmap(lambda a, p: jaxscore.builders.planar_block(alpha=a, p_x=p, dtype=a.dtype))(alpha, p_x)


def planar_inputs(batch: int, dtype: Any, seed: int = 0) -> tuple[Any, Any]:
    """``batch`` planar blocks, built on the device."""
    rng = np.random.default_rng(seed)
    alpha = jnp.asarray(rng.uniform(-0.6, 0.6, batch), dtype)
    p_x = jnp.asarray(rng.uniform(-0.4, 0.4, batch), dtype)
    return jax.block_until_ready(_planar_from_parameters(alpha, p_x))


_SPATIAL_POOLS: dict[tuple[int, int], list[tuple[Any, Any]]] = {}


def spatial_pool(size: int, seed: int = 0) -> list[tuple[Any, Any]]:
    """``size`` distinct numpy ``(system, action)`` pairs of :data:`SPATIAL_SHAPE`."""
    key = (size, seed)
    if key not in _SPATIAL_POOLS:
        _SPATIAL_POOLS[key] = random_systems.random_group(np.random.default_rng(seed), SPATIAL_SHAPE, size)
    return _SPATIAL_POOLS[key]


@jax.jit
def _tile(pool: Any, index: jax.Array) -> Any:
    return jax.tree_util.tree_map(lambda leaf: jnp.take(leaf, index, axis=0), pool)


def spatial_inputs(batch: int, dtype: Any, pool_size: int = 512) -> tuple[Any, Any]:
    """``batch`` spatial systems: a pool of distinct ones, tiled on the device."""
    pairs = spatial_pool(pool_size)
    stacked = random_systems.to_jaxscore(
        random_systems.stack([p[0] for p in pairs]), random_systems.stack([p[1] for p in pairs]), dtype=dtype
    )
    index = jnp.arange(batch, dtype=jnp.int32) % pool_size
    return jax.block_until_ready(_tile(stacked, index))


def inputs(kind: str, batch: int, dtype: Any) -> tuple[Any, Any]:
    return planar_inputs(batch, dtype) if kind == "planar" else spatial_inputs(batch, dtype)


def numpy_pairs(kind: str, count: int) -> list[tuple[Any, Any]]:
    """``count`` systems as numpy objects for the reference (conversion not timed)."""
    if kind == "spatial":
        return spatial_pool(max(count, 1))[:count]
    systems, actions = planar_inputs(count, jnp.float64)
    as_numpy = lambda tree, i: jax.tree_util.tree_map(lambda leaf: np.asarray(leaf[i]), tree)  # noqa: E731
    return [(as_numpy(systems, i), as_numpy(actions, i)) for i in range(count)]


# --- timing ------------------------------------------------------------------------------


def time_calls(call: Any, repeats: int, budget_s: float) -> dict[str, Any]:
    """Warm-up call, then up to ``repeats`` timed calls (at least 3, within ``budget_s``)."""
    start = time.perf_counter()
    jax.block_until_ready(call())
    first = time.perf_counter() - start
    times: list[float] = []
    while len(times) < repeats and (len(times) < 3 or sum(times) < budget_s):
        start = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - start)
    return {"median_s": statistics.median(times), "min_s": min(times), "times_s": times, "first_call_s": first}


def time_reference(pairs: list[tuple[Any, Any]], repeats: int = 3) -> dict[str, Any]:
    """The numpy reference loop over ``pairs``; median over ``repeats`` passes."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for system, action in pairs:
            reference.scores(system, action)
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {"count": len(pairs), "median_s": median, "systems_per_s": len(pairs) / median}


def check_against_reference(kind: str, count: int) -> dict[str, float]:
    """Max |jaxscore - reference| (float64) on ``count`` systems: the benchmark scores what it claims."""
    pairs = numpy_pairs(kind, count)
    systems, actions = inputs(kind, count, jnp.float64)
    exact = jax.jit(jax.vmap(jaxscore.scores))(systems, actions)
    fast = batch_scores(systems, actions)
    _, safe = jax.jit(jax.vmap(_fast.fast_scores))(systems, actions)
    worst: dict[str, float] = collections.defaultdict(float)
    for i, (system, action) in enumerate(pairs):
        want = reference.scores(system, action)
        for name in ("crash", "engage", "stick", "slide"):
            for label, got in (("", exact), ("batch_scores ", fast)):
                diff = np.max(np.abs(np.asarray(getattr(got, name)[i]) - np.asarray(getattr(want, name))))
                worst[label + name] = max(worst[label + name], float(diff))
    worst["fast-safe fraction"] = float(np.mean(np.asarray(safe)))
    return dict(worst)


# --- profiling ---------------------------------------------------------------------------


def custom_calls(compiled_text: str) -> dict[str, int]:
    """How often each custom-call target (LAPACK, cuSOLVER, ...) appears in compiled HLO."""
    return dict(collections.Counter(re.findall(r'custom_call_target="([^"]+)"', compiled_text)))


def shapes_seen(system: Any, action: Any) -> dict[str, tuple[int, int]]:
    """The matrices ``jaxscore.scores`` decomposes (one instance), by what they are.

    Matches the core as of commit 870acb8 (slide score from one factorization of
    ``Lambda`` plus a ``d x d`` Gram eigh per contact); the custom-call counts of
    the compiled program (``custom_calls``) are the ground truth.
    """
    l, d, n = system.jacobian.shape
    n_av, n_af, n_a = action.C.shape[0], action.D.shape[0], system.n_actuated
    return {
        "Lambda=[C;N] (pinv: nominal velocity, slide)": (n_av + l * d, n),
        "A force equalities (pinv: nominal forces)": (n + n_af + l * (d - 1), l * d + n_a),
        "N (pinv: crash projector)": (l * d, n),
        "[C;P] (singular values: crash)": (n_av + n, n),
        "K (Gram eigh d x d: slide, per contact)": (d, n + 1),
    }


def _gram_eigh(a: jax.Array) -> Any:
    """Eigen-decomposition of the smaller Gram matrix of ``a``: a pinv alternative."""
    rows, cols = a.shape
    gram = a @ a.T if rows <= cols else a.T @ a
    return jnp.linalg.eigh(gram)


def profile(kind: str, batch: int, dtype: Any, repeats: int, budget_s: float, linalg: bool = True) -> dict[str, Any]:
    """Sub-function and linear-algebra timings at one batch size."""
    systems, actions = inputs(kind, batch, dtype)
    one_system = jax.tree_util.tree_map(lambda leaf: leaf[0], systems)
    one_action = jax.tree_util.tree_map(lambda leaf: leaf[0], actions)
    parts = {
        "scores (all)": jaxscore.scores,
        "nominal_velocity": _nominal.nominal_velocity,
        "nominal_forces": _nominal.nominal_forces,
        "crash_score": _scores.crash_score,
        "slide_score": _scores.slide_score,
        "fast_scores (alone)": _fast.fast_scores,
    }
    out: dict[str, Any] = {"kind": kind, "batch": batch, "dtype": jnp.dtype(dtype).name, "parts": {}, "linalg": {}}
    for name, fn in parts.items():
        jitted = jax.jit(jax.vmap(fn))
        compiled = jitted.lower(systems, actions).compile()
        timing = time_calls(lambda: compiled(systems, actions), repeats, budget_s)
        memory = compiled.memory_analysis()
        out["parts"][name] = {
            "median_s": timing["median_s"],
            "us_per_system": 1e6 * timing["median_s"] / batch,
            "custom_calls": custom_calls(compiled.as_text()),
            "temp_bytes_per_system": None if memory is None else memory.temp_size_in_bytes / batch,
        }
    rng = np.random.default_rng(1)
    for name, (rows, cols) in (shapes_seen(one_system, one_action) if linalg else {}).items():
        matrices = jnp.asarray(rng.normal(size=(batch, rows, cols)), dtype)
        for op_name, op in (
            ("pinv", jax.jit(jax.vmap(_linalg.pinv))),
            ("svd_values", jax.jit(jax.vmap(_linalg.singular_values))),
            ("gram_eigh", jax.jit(jax.vmap(_gram_eigh))),
        ):
            timing = time_calls(lambda: op(matrices), repeats, budget_s)
            out["linalg"][f"{op_name} {rows}x{cols} [{name}]"] = {
                "median_s": timing["median_s"],
                "us_per_matrix": 1e6 * timing["median_s"] / batch,
            }
    return out


# --- machine -----------------------------------------------------------------------------


def _git_commit() -> str | None:
    """HEAD of the checkout (``+dirty`` when jaxscore/ has uncommitted changes); None without git."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "jaxscore"], cwd=ROOT, capture_output=True, text=True,
                               timeout=10).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def machine() -> dict[str, Any]:
    cpu_model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    devices = jax.devices()
    return {
        "cpu_model": cpu_model,
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": getattr(jax.lib, "__version__", None) or __import__("jaxlib").__version__,
        "backend": jax.default_backend(),
        "devices": [f"{d.platform}:{d.id} {d.device_kind}" for d in devices],
        "git_commit": _git_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "load_average_start": os.getloadavg(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# --- main --------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kinds", nargs="+", default=["planar", "spatial"], choices=["planar", "spatial"])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1_000, 10_000, 100_000])
    parser.add_argument("--entries", nargs="+", choices=["jit_vmap", "batch_scores", "batch_scores_exact"],
                        default=["jit_vmap", "batch_scores"],
                        help="jit(vmap(scores)) on one device; jaxscore._batch.batch_scores (fast path, all devices, "
                             "chunked); batch_scores_exact (fast=False)")
    parser.add_argument("--host-devices", type=int, default=None,
                        help="CPU: split the host into this many XLA devices (read before jax is imported)")
    parser.add_argument("--chunk-size", type=int, default=None, help="batch_scores' chunk_size (per device)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--budget-s", type=float, default=20.0, help="stop repeating after this much timed time")
    parser.add_argument("--reference-count", type=int, default=200, help="systems in the numpy reference loop")
    parser.add_argument("--max-call-s", type=float, default=60.0,
                        help="skip a batch whose call is projected (from the previous batch) to take longer")
    parser.add_argument("--profile", action="store_true", help="also time the score's sub-functions")
    parser.add_argument("--profile-linalg", action="store_true", help="with --profile: also pinv/svd alone per shape")
    parser.add_argument("--profile-dtypes", nargs="+", default=None, help="dtypes to profile (default: --dtypes)")
    parser.add_argument("--profile-batch", type=int, default=10_000)
    parser.add_argument("--out", type=Path, required=True, help="output path without suffix (.json and .txt written)")
    args = parser.parse_args(argv)

    result: dict[str, Any] = {"machine": machine(), "args": {k: str(v) for k, v in vars(args).items()}, "runs": [],
                              "complete": False}
    print(json.dumps(result["machine"], indent=1), flush=True)

    references = {}
    for kind in args.kinds:
        pairs = numpy_pairs(kind, args.reference_count)
        references[kind] = time_reference(pairs)
        references[kind]["max_abs_difference_float64"] = check_against_reference(kind, min(args.reference_count, 100))
        print(f"reference {kind}: {references[kind]['systems_per_s']:.0f} systems/s; "
              f"jax vs reference {references[kind]['max_abs_difference_float64']}", flush=True)
    result["reference"] = references

    for kind in args.kinds:
        for dtype_name in args.dtypes:
            dtype = jnp.dtype(dtype_name)
            for entry in args.entries:
                previous: tuple[int, float] | None = None
                for batch in args.batches:
                    row = run_one(kind, dtype, batch, entry, args, references[kind], previous)
                    if "median_s" in row:
                        previous = (batch, row["median_s"])
                    result["runs"].append(row)
                    print(_format_row(row), flush=True)
                    write(result, args.out)

    if args.profile:
        result["profile"] = []
        for kind in args.kinds:
            for dtype_name in args.dtypes:
                if args.profile_dtypes is not None and dtype_name not in args.profile_dtypes:
                    continue
                prof = profile(kind, args.profile_batch, jnp.dtype(dtype_name), args.repeats, args.budget_s,
                               linalg=args.profile_linalg)
                result["profile"].append(prof)
                print(_format_profile(prof), flush=True)
                write(result, args.out)

    result["complete"] = True
    write(result, args.out)
    print(_format_all(result))
    return 0


def write(result: dict[str, Any], out: Path) -> None:
    """Write ``out.json`` and ``out.txt`` (after every row, so a run cut short keeps
    what it measured; ``complete`` says whether it finished). Each file is replaced
    atomically, never left half-written."""
    result["machine"]["load_average_end"] = os.getloadavg()
    out.parent.mkdir(parents=True, exist_ok=True)
    for suffix, content in ((".json", json.dumps(result, indent=1)), (".txt", _format_all(result))):
        tmp = out.with_suffix(suffix + ".tmp")
        tmp.write_text(content)
        tmp.replace(out.with_suffix(suffix))


def run_one(kind: str, dtype: Any, batch: int, entry: str, args: Any, ref: dict[str, Any],
            previous: tuple[int, float] | None) -> dict[str, Any]:
    """One throughput row; errors (out of memory) and projected overlong calls are recorded, not raised."""
    row: dict[str, Any] = {"kind": kind, "dtype": jnp.dtype(dtype).name, "batch": batch, "entry": entry,
                           "chunk_size": args.chunk_size if entry.startswith("batch_scores") else None,
                           "devices": 1 if entry == "jit_vmap" else len(jax.local_devices())}
    if previous is not None:
        projected = previous[1] * batch / previous[0]
        if projected > args.max_call_s:
            row["error"] = f"skipped: projected {projected:.0f} s per call > --max-call-s {args.max_call_s:.0f}"
            return row
    try:
        systems, actions = inputs(kind, batch, dtype)
        if entry == "jit_vmap":
            fn = jax.jit(jax.vmap(jaxscore.scores))
            call = lambda: fn(systems, actions)  # noqa: E731
        else:
            fast = entry == "batch_scores"
            call = lambda: batch_scores(systems, actions, chunk_size=args.chunk_size, fast=fast)  # noqa: E731
        timing = time_calls(call, args.repeats, args.budget_s)
        row.update(timing)
        row["systems_per_s"] = batch / timing["median_s"]
        row["speedup_vs_numpy_reference"] = row["systems_per_s"] / ref["systems_per_s"]
    except Exception as error:  # out of memory at the largest batches: record, go on
        row["error"] = f"{type(error).__name__}: {str(error)[:300]}"
    return row


def _format_row(row: dict[str, Any]) -> str:
    head = f"{row['kind']:8s} {row['dtype']:8s} {row['entry']:18s} batch {row['batch']:>9d}"
    if "error" in row:
        return f"{head}  ERROR {row['error']}"
    return (f"{head}  {row['systems_per_s']:>12.4g} systems/s  median {row['median_s'] * 1e3:9.2f} ms "
            f"(n={len(row['times_s'])}, first call {row['first_call_s']:.1f} s)  "
            f"x{row['speedup_vs_numpy_reference']:.0f} vs numpy loop")


def _format_profile(prof: dict[str, Any]) -> str:
    lines = [f"profile {prof['kind']} {prof['dtype']} batch {prof['batch']}:"]
    for name, part in prof["parts"].items():
        calls = ", ".join(f"{k} x{v}" for k, v in sorted(part["custom_calls"].items()))
        temp = part["temp_bytes_per_system"]
        temp_text = "" if temp is None else f"  temp {temp:.0f} B/system"
        lines.append(f"  {name:22s} {part['us_per_system']:9.3f} us/system{temp_text}  [{calls}]")
    for name, op in prof["linalg"].items():
        lines.append(f"  {name:70s} {op['us_per_matrix']:9.3f} us/matrix")
    return "\n".join(lines)


def _format_all(result: dict[str, Any]) -> str:
    m = result["machine"]
    lines = [
        "jaxscore batched scoring throughput (benchmarks/bench_scores.py)",
        f"date {m['date_utc']}; CPU {m['cpu_model']} ({m['cpus_usable']} usable of {m['cpu_count']} cores); "
        f"backend {m['backend']}; devices {m['devices']}; jax {m['jax']}; python {m['python']}; "
        f"git {m.get('git_commit')}; XLA_FLAGS {m.get('xla_flags')}",
        f"load average start {m['load_average_start']}, end {m.get('load_average_end')} (shared machine: "
        "compare with the numpy loop of the same run)",
        f"complete: {result.get('complete')}; timings: median of >= 3 calls after a warm-up call, block_until_ready",
        "",
    ]
    for kind, ref in result["reference"].items():
        lines.append(f"numpy reference loop {kind}: {ref['systems_per_s']:.1f} systems/s over {ref['count']} systems; "
                     f"max |jax - reference| float64 {ref['max_abs_difference_float64']}")
    lines.append("")
    lines.extend(_format_row(row) for row in result["runs"])
    for prof in result.get("profile", []):
        lines.extend(["", _format_profile(prof)])
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())

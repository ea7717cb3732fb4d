"""Subprocess half of tests/test_sharding.py: run with several host devices.

Run as ``XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/sharding_check.py``;
prints one JSON object: for each case, the largest absolute difference between
the sharded and the single-device path, shapes, and how many devices hold the result.
"""

from __future__ import annotations

import json
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jaxscore  # noqa: E402
from batch_systems import planar_batch  # noqa: E402
from jaxscore._batch import batch_nominal, batch_scores, sharded_map  # noqa: E402


def max_difference(a, b) -> float:
    """Largest ``|a - b| / (1 + |b|)`` over all leaves (absolute for values below 1)."""
    diffs = [
        float(np.max(np.abs(np.asarray(x, float) - np.asarray(y, float)) / (1.0 + np.abs(np.asarray(y, float))), initial=0.0))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
    ]
    return max(diffs)


def all_finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x, float)))) for x in jax.tree_util.tree_leaves(tree))


def main() -> None:
    devices = jax.devices()
    single = Mesh(np.asarray(devices[:1]), ("batch",))
    meshes = {
        "4": None,  # default: all local devices
        "2": Mesh(np.asarray(devices[:2]), ("batch",)),
        "2x2": Mesh(np.asarray(devices).reshape(2, 2), ("batch", "replica")),
    }
    report: dict = {"device_count": len(devices), "cases": []}
    # Few cases: every one is a compile, and the suite's budget is tight.
    cases = [
        ("float64", 16, None, ("4", "2x2")),  # even: no padding
        ("float64", 13, 3, ("4", "2")),  # uneven: padded to 24 (4 devices) / 18 (2)
        ("float32", 10, 2, ("4",)),
    ]
    for dtype, size, chunk, mesh_names in cases:
        systems, actions = planar_batch(size, seed=size, dtype=jnp.dtype(dtype))
        reference = batch_scores(systems, actions, mesh=single)
        for name in mesh_names:
            mesh = meshes[name]
            got = batch_scores(systems, actions, mesh=mesh, chunk_size=chunk)
            report["cases"].append(
                {
                    "what": "scores",
                    "dtype": dtype,
                    "size": size,
                    "chunk": chunk,
                    "mesh": name,
                    "max_difference": max_difference(got, reference),
                    "crash_shape": list(got.crash.shape),
                    "result_devices": len(got.crash.sharding.device_set),
                    "finite": all_finite(got),
                }
            )
    systems, actions = planar_batch(11, seed=5)
    got = batch_nominal(systems, actions, chunk_size=2)
    want = batch_nominal(systems, actions, mesh=single)
    report["cases"].append(
        {"what": "nominal", "dtype": "float64", "size": 11, "chunk": 2, "mesh": "4",
         "max_difference": max_difference(got, want), "crash_shape": list(got.velocity.shape[:1]),
         "result_devices": len(got.velocity.sharding.device_set), "finite": all_finite(got)}
    )
    # A sweep sharded over all devices equals the plain single-device sweep.
    from jaxscore.sweeps import grid

    kwargs = dict(alpha=jnp.linspace(-1.4, 1.4, 7), p_x=jnp.linspace(-0.4, 0.4, 3))
    got = grid(jaxscore.builders.planar_block, mesh=meshes["2"], chunk_size=4, **kwargs)
    want = grid(jaxscore.builders.planar_block, **kwargs)
    report["sweep"] = {"max_difference": max_difference(got, want), "shape": list(got.crash.shape)}
    # Gradients through the sharded path equal the single-device ones.
    alpha = jnp.linspace(-0.4, 0.4, 7)

    def total(a, mesh):
        s, act = jax.vmap(lambda x: jaxscore.builders.planar_block(alpha=x, p_x=0.1))(a)
        return jnp.sum(sharded_map(jaxscore.crash_score, s, act, mesh=mesh, chunk_size=1) ** 2)

    got = jax.grad(total)(alpha, None)
    want = jax.grad(total)(alpha, single)
    report["gradient"] = {"max_difference": max_difference(got, want), "norm": float(jnp.linalg.norm(want))}
    print(json.dumps(report))


if __name__ == "__main__":
    main()

"""Build-and-score throughput of MJCF scenes through MJX (a script, not a test).

    .venv/bin/python benchmarks/bench_mjx_sweep.py [--batch 1000] [--repeats 5]

For each example scene (planar block, box on table), one ``jax.jit(jax.vmap(...))``
runs MJX kinematics + collision, builds the ContactSystem (jaxscore.mjx) and scores it
(jaxscore.scores) for ``batch`` finger positions. Prints compile time (first call) and
the best of ``repeats`` warm calls, and the time of one forward-mode derivative of the
summed scores in ``qpos`` (``jax.jvp``) per configuration, batched the same way.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxscore  # noqa: E402
import jaxscore.mjx as jmjx  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def planar_case():
    mj_model, model = jmjx.load_model(str(ROOT / "examples" / "planar_block.xml"))
    _, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)

    def score(qpos):
        return jaxscore.scores(jmjx.contact_system_at(model, qpos, ["finger_x", "finger_z"], {"floor": "slide"}).system, action)

    def qpos(batch):
        return jnp.zeros((batch, mj_model.nq)).at[:, 3].set(jnp.linspace(-0.45, 0.45, batch))

    return "planar_block.xml (5 dofs, 3 slots, d=2)", score, qpos, 3


def box_case():
    mj_model, model = jmjx.load_model(str(ROOT / "examples" / "box_on_table.xml"))
    e = lambda k: jnp.zeros(9).at[k].set(1.0)  # noqa: E731
    action = jaxscore.Action(C=e(6)[None], b_C=jnp.array([0.1]), D=jnp.stack([e(7), e(8)]), b_D=jnp.array([0.0, -10.0]))

    def score(qpos):
        scene = jmjx.contact_system_at(model, qpos, ["finger_x", "finger_y", "finger_z"], {"table": "slide"})
        return jaxscore.scores(scene.system, action)

    def qpos(batch):
        base = jnp.asarray(mj_model.qpos0)
        return jnp.tile(base, (batch, 1)).at[:, 7].set(jnp.linspace(-0.18, 0.18, batch))

    return "box_on_table.xml (9 dofs, 6 slots, d=3)", score, qpos, 7


def timed(function, *args, repeats):
    start = time.perf_counter()
    jax.block_until_ready(function(*args))
    cold = time.perf_counter() - start
    warm = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function(*args))
        warm.append(time.perf_counter() - start)
    return cold, min(warm)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    device = jax.devices()[0]
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__}, backend {device.platform} ({device.device_kind})")
    for name, score, make_qpos, finger_coordinate in (planar_case(), box_case()):
        qpos = make_qpos(args.batch)
        sweep = jax.jit(jax.vmap(score))
        cold, warm = timed(sweep, qpos, repeats=args.repeats)
        print(f"{name}: {args.batch} configurations built+scored: cold {cold:.2f} s, warm {warm * 1e3:.1f} ms "
              f"({warm / args.batch * 1e6:.1f} us each)")

        def total(q):
            s = score(q)
            return s.crash + jnp.sum(s.engage) + jnp.sum(s.stick) + jnp.sum(s.slide)

        tangent = jnp.zeros(qpos.shape[1]).at[finger_coordinate].set(1.0)
        derivative = jax.jit(jax.vmap(lambda q: jax.jvp(total, (q,), (tangent,))[1]))
        cold, warm = timed(derivative, qpos, repeats=args.repeats)
        print(f"{name}: d(sum of scores)/d(finger x) (jvp) for {args.batch}: cold {cold:.2f} s, warm {warm * 1e3:.1f} ms")
        assert np.all(np.isfinite(np.asarray(derivative(qpos))))


if __name__ == "__main__":
    main()

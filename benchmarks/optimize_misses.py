"""Why ours misses "every score positive" where a baseline meets its guards.

The target of ``bench_optimize.py`` asks for every score positive on at least every
problem where HS3 or OCHS meets its own guards. The guards constrain each baseline's
QP forces; the scores see the least-norm forces of the action (paper Sec. IV). This
script takes each such problem where our action has a non-positive score and asks,
independently of our optimizer, whether any action of the search space (the goal's
``n_av``, the same force budget) could have every score positive:

* velocity commands: ``--samples`` uniformly random frames of the chart
  (:func:`optimize._frames.random_params`) plus OCHS's and HS3's. ``S_crash`` and
  ``S_slide`` depend on the velocity command alone. The spread of ``S_slide`` over
  them tells whether the goal fixes it (a spread at rounding level: every command
  gives the same sliding score);
* ascended velocity commands: ``--ascents`` more random frames, each moved by
  ``--ascent-steps`` Adam steps up the velocity margin ``min(S_crash, S_slide)`` (the
  core's exact scores, :func:`velocity_ascent`). Where the region with ``S_slide >
  0`` is a small part of the chart, uniform samples rarely land in it and ascents
  often climb into it;
* force commands, for each of those velocity commands: scipy's ``linprog`` of
  ``max t`` subject to ``lambda_n - n_min >= t`` and ``stick >= t`` on the reference
  forces (``tests/reference.py``, written from the paper's equations), with the
  budget. Spatial cones are replaced by the circumscribed 64-facet pyramid, so ``t``
  is an upper bound there; planar cones are exact.

A problem is explained when no sampled or ascended velocity command has ``S_crash``, ``S_slide``
and that force bound all positive: evidence, not proof (sampled, not searched),
except where ``S_slide`` is the same non-positive value on every sampled command
("fixed": the goal's object motion fixes the sliding contact's velocity).

Usage::

    .venv/bin/python benchmarks/optimize_misses.py --dims 2 --results benchmarks/results/optimize_cpu_d2 \\
        --out benchmarks/results/optimize_misses_d2
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
import scipy.optimize  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import reference  # noqa: E402  (tests/reference.py: the numpy reference of the paper's equations)

import jaxscore  # noqa: E402
from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, _draw_groups  # noqa: E402
from jaxscore._scores import crash_score, slide_score  # noqa: E402
from optimize._frames import params_to_action, random_params  # noqa: E402
from optimize.baselines import hs, ochs  # noqa: E402
from optimize.random_problems import to_problem  # noqa: E402
from _results import write_results  # noqa: E402

FACETS = 64


def force_bound(system: jaxscore.ContactSystem, action: jaxscore.Action) -> float:
    """``max t`` over ``|b_D|_inf <= FORCE_LIMIT``: ``lambda_n - n_min >= t`` (active
    contacts), ``(mu lambda_n - u . lambda_t) / sqrt(1 + mu^2) >= t`` (sticking ones;
    planar ``u = +-1``, spatial 64 directions), on the reference's least-norm forces."""
    s, a = reference._as_numpy(system, action)
    n_af = a["D"].shape[0]

    def forces(b: np.ndarray) -> np.ndarray:
        return reference.nominal_forces(s, dict(a, b_D=b))[0]

    lambda_0 = forces(np.zeros(n_af))
    gain = np.stack([forces(np.eye(n_af)[k]) - lambda_0 for k in range(n_af)], axis=-1)
    l, d = lambda_0.shape
    if d == 2:
        directions = np.array([[1.0], [-1.0]])
    else:
        angles = 2 * np.pi * np.arange(FACETS) / FACETS
        directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    rows, bounds = [], []  # rows @ [b; t] <= bounds
    for i in range(l):
        if not s["active"][i]:
            continue
        rows.append(np.r_[-gain[i, 0], 1.0])
        bounds.append(lambda_0[i, 0] - MIN_NORMAL_FORCE)
        if s["sliding"][i]:
            continue
        mu = s["mu"][i]
        c = np.sqrt(1.0 + mu * mu)
        for u in directions:
            rows.append(np.r_[-(mu * gain[i, 0] - u @ gain[i, 1:]) / c, 1.0])
            bounds.append((mu * lambda_0[i, 0] - u @ lambda_0[i, 1:]) / c)
    if not rows:
        return np.inf
    cost = np.zeros(n_af + 1)
    cost[-1] = -1.0
    result = scipy.optimize.linprog(
        cost, A_ub=np.array(rows), b_ub=np.array(bounds),
        bounds=[(-FORCE_LIMIT, FORCE_LIMIT)] * n_af + [(None, 1e9)], method="highs",
    )
    return -result.fun if result.status == 0 else -np.inf


def _velocity_scores(system: jaxscore.ContactSystem, actions: jaxscore.Action) -> tuple[np.ndarray, np.ndarray]:
    scores = jax.vmap(lambda a: jaxscore.scores(system, a))(actions)
    slide = np.where(np.asarray(scores.slide_mask), np.asarray(scores.slide), np.inf).min(axis=1)
    return np.asarray(scores.crash), slide


def _velocity_margin(params, problem) -> jax.Array:  # noqa: ANN001
    """``min(S_crash, min S_slide)`` of the action of ``params`` (the core's scores)."""
    system = problem.system
    action = params_to_action(params, problem)
    slide = jnp.min(jnp.where(system.sliding & system.active, slide_score(system, action), jnp.inf))
    return jnp.minimum(crash_score(system, action), slide)


@functools.partial(jax.jit, static_argnames="steps")
def velocity_ascent(problem, keys: jax.Array, steps: int) -> jaxscore.Action:  # noqa: ANN001
    """One velocity command per key: a random frame moved ``steps`` Adam steps (rate
    0.05) up :func:`_velocity_margin` (its subgradient; non-finite entries set to 0)."""
    optimizer = optax.adam(0.05)

    def one(key: jax.Array) -> jaxscore.Action:
        start = random_params(problem, key)

        def margin(skew: jax.Array) -> jax.Array:
            return _velocity_margin(start._replace(skew=skew), problem)

        def step(carry, _):  # noqa: ANN001, ANN202
            skew, state = carry
            grad = jax.grad(margin)(skew)
            updates, state = optimizer.update(-jnp.where(jnp.isfinite(grad), grad, 0.0), state)
            return (skew + updates, state), None

        (skew, _), _ = jax.lax.scan(step, (start.skew, optimizer.init(start.skew)), None, length=steps)
        return params_to_action(start._replace(skew=skew), problem)

    return jax.vmap(one)(keys)


def explain(p, samples: int, seed: int, ascents: int = 0, ascent_steps: int = 200) -> dict:  # noqa: ANN001
    problem = to_problem(p, FORCE_LIMIT, MIN_NORMAL_FORCE)
    keys = jax.random.split(jax.random.key(seed), samples + ascents)
    sampled = jax.vmap(lambda k: params_to_action(random_params(problem, k), problem))(keys[:samples])
    baselines = [ochs(problem).action, hs(problem, jax.random.key(seed), starts=3).action]
    parts = [sampled] + ([velocity_ascent(problem, keys[samples:], ascent_steps)] if ascents else [])
    actions = jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts, *[jax.tree.map(lambda x: x[None], b) for b in baselines])
    crash, slide = _velocity_scores(problem.system, actions)
    count = crash.shape[0]
    force = np.full(count, -np.inf)
    candidates = np.where((crash > 0) & (slide > 0))[0]
    for k in candidates:
        force[k] = force_bound(problem.system, jax.tree.map(lambda x: x[k], actions))
    best = np.minimum(np.minimum(crash, slide), force)
    finite_slide = slide[np.isfinite(slide)]
    ascended = slice(samples, samples + ascents)
    return dict(
        sampled_positive=int(np.sum((crash[:samples] > 0) & (slide[:samples] > 0))),
        ascended_positive=int(np.sum((crash[ascended] > 0) & (slide[ascended] > 0))),
        ascended_all_positive=int(np.sum(best[ascended] > 0)),
        max_slide=float(np.max(slide)),
        slide_spread=float(np.ptp(finite_slide)) if finite_slide.size else 0.0,
        max_force_bound=float(np.max(np.where(np.isfinite(force), force, -np.inf))) if candidates.size else float("-inf"),
        crash_slide_positive=int(candidates.size),
        best=float(np.max(best)),
        count=count,
    )


def load_results(prefix: str, d: int, seed: int) -> tuple[dict, list]:
    """``bench_optimize.py``'s per-problem scores (``PREFIX_d{d}_per_problem.npz``) and
    its problems, drawn again from the seed in the same order."""
    data = dict(np.load(f"{prefix}_d{d}_per_problem.npz"))
    groups = _draw_groups(np.random.default_rng(seed), d, len(data["ours_crash"]), [1, 2, 3])
    return data, [p for _, group in groups for p in group]


def misses_parser(description: str, ascents: int, ascents_help: str) -> argparse.ArgumentParser:
    """The arguments this script and ``crash_misses.py`` share (which results, how
    many ascended frames, where to write)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--results", required=True, help="bench_optimize.py --out prefix (reads PREFIX_d{d}_per_problem.npz)")
    parser.add_argument("--ascents", type=int, default=ascents, help=ascents_help)
    parser.add_argument("--ascent-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0, help="bench_optimize.py's --seed")
    parser.add_argument("--out", default=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = misses_parser(__doc__.splitlines()[0], 1000, "random frames ascended on min(S_crash, S_slide)")
    parser.add_argument("--samples", type=int, default=500)
    args = parser.parse_args(argv)
    d = args.dims
    data, problems = load_results(args.results, d, args.seed)
    guards = data["hs3_guards_met"] | data["ochs_guards_met"]
    misses = np.where(guards & ~data["ours_positive"])[0]
    lines = [f"d={d}: {int(guards.sum())} problems where a baseline meets its guards, ours not all positive on {misses.size}",
             f"velocity commands per problem: {args.samples} random + OCHS + HS3 + {args.ascents} random ascended {args.ascent_steps} Adam steps"
             " on min(S_crash, S_slide); force bound: linprog (planar exact, spatial 64-facet upper bound)",
             "problem | ours crash engage stick slide | max slide over commands (spread) | commands with crash, slide > 0 (sampled, ascended)"
             " | ascended with every score positive | max force bound | best min(crash, slide, force) | verdict"]
    rows = []
    for i in misses:
        found = explain(problems[i], args.samples, args.seed, args.ascents, args.ascent_steps)
        ours = [float(data[f"ours_{k}"][i]) for k in ("crash", "engage", "stick", "slide")]
        if found["best"] > 0:
            verdict = "unexplained: a sampled or ascended action has every score positive"
        elif found["slide_spread"] < 1e-9 and found["max_slide"] <= 0:
            verdict = "fixed: S_slide <= 0 is the same on every sampled command (the goal fixes it)"
        else:
            verdict = "searched: no sampled or ascended action has every score positive"
        rows.append(dict(problem=int(i), ours=ours, **found, verdict=verdict))
        lines.append(
            f"{i:4d} | {ours[0]:.3f} {ours[1]:+.3g} {ours[2]:+.3g} {ours[3]:+.3g} | {found['max_slide']:+.4f} ({found['slide_spread']:.1e})"
            f" | {found['crash_slide_positive']}/{found['count']} ({found['sampled_positive']}, {found['ascended_positive']})"
            f" | {found['ascended_all_positive']}/{args.ascents} | {found['max_force_bound']:+.4g} | {found['best']:+.4g} | {verdict}"
        )
        print(lines[-1], flush=True)
    verdicts = [r["verdict"].split(":")[0] for r in rows]
    lines.append("verdicts: " + ", ".join(f"{v} {verdicts.count(v)}" for v in sorted(set(verdicts))))
    print(lines[-1])
    if args.out:
        write_results(args.out, {"dims": d, "samples": args.samples, "ascents": args.ascents, "ascent_steps": args.ascent_steps,
                                 "misses": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

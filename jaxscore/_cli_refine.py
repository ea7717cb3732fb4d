"""``jaxscore refine EXAMPLE``: refine a worked example's plan and actions, write figures.

Writes into ``--out DIR``: ``scores.png/.svg`` (scores along the trajectory before and
after refinement), ``plan.png/.svg`` (the plan before and after) and
``summary.json``. Files are written to a temporary folder beside ``DIR`` and moved
into place only when everything succeeded, so an error leaves nothing partial.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from typing import Any

import numpy as np

EXAMPLE_NAMES = ("block", "tilt", "mjx")


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser("refine", help="refine a worked example's plan and HFVC actions (issue #6)")
    parser.add_argument("example", help=f"worked example: one of {', '.join(EXAMPLE_NAMES)}")
    parser.add_argument("--steps", type=int, default=8, help="time steps of the trajectory (default 8)")
    parser.add_argument("--outer-steps", type=int, default=15, help="plan iterations (default 15; mjx: its plan is not refined)")
    parser.add_argument("--inner-steps", type=int, default=40, help="L-BFGS iterations per inner solve (default 40)")
    parser.add_argument("--out", default=None, help="folder for figures and summary.json (default: print the summary only)")
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    if args.example not in EXAMPLE_NAMES:
        raise ValueError(f"example: expected one of {', '.join(EXAMPLE_NAMES)}, got {args.example!r}")
    for name in ("steps", "outer_steps", "inner_steps"):
        value = getattr(args, name)
        least = 2 if name == "steps" else 1
        if value < least:
            raise ValueError(f"--{name.replace('_', '-')}: expected an integer >= {least}, got {value}")
    if args.out is not None and os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ValueError(f"--out: {args.out!r} exists and is not a folder")


def _step_scores(steps: Any) -> dict[str, list[float | None]]:
    """Crash and the smallest applicable engage / stick / slide score per step
    (``None`` where no contact has that mode: JSON has no infinity)."""
    s = steps.scores

    def masked_min(values: Any, mask: Any) -> list[float | None]:
        mask = np.asarray(mask)
        smallest = np.where(mask, np.asarray(values), np.inf).min(axis=1)
        return [float(v) if m else None for v, m in zip(smallest, mask.any(axis=1))]

    return {
        "crash": np.asarray(s.crash).tolist(),
        "min_engage": masked_min(s.engage, s.engage_mask),
        "min_stick": masked_min(s.stick, s.stick_mask),
        "min_slide": masked_min(s.slide, s.slide_mask),
    }


def _figures(folder: str, before: dict, after: dict, theta_before: np.ndarray, theta_after: np.ndarray, label: str, after_label: str = "after (plan + actions refined)") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.arange(len(before["crash"]))
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
    for axis, key in zip(axes, ("crash", "min_engage", "min_stick", "min_slide")):
        as_float = lambda values: np.array([np.nan if v is None else v for v in values], float)  # noqa: E731
        axis.plot(steps, as_float(before[key]), "o--", label="before (per-step optima)")
        axis.plot(steps, as_float(after[key]), "o-", label=after_label)
        empty = all(v is None for v in before[key] + after[key])
        axis.set_title(key.replace("_", " ") + (" (no such contact)" if empty else ""))
        axis.set_xlabel("time step")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(os.path.join(folder, f"scores.{ext}"))
    plt.close(fig)

    fig, axis = plt.subplots(figsize=(5, 3.2))
    axis.plot(steps, theta_before[:, 0], "o--", label="initial plan")
    axis.plot(steps, theta_after[:, 0], "o-", label="refined plan")
    axis.set_xlabel("time step")
    axis.set_ylabel(label)
    axis.legend(fontsize=7)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(os.path.join(folder, f"plan.{ext}"))
    plt.close(fig)


def _run_plan(args: argparse.Namespace) -> tuple[dict, np.ndarray, np.ndarray, str]:
    from optimize._trajectory_examples import EXAMPLES, refine_example

    example = EXAMPLES[args.example](args.steps)
    result = refine_example(example, outer_steps=args.outer_steps, inner_steps=args.inner_steps)
    summary = {
        "example": args.example,
        "steps": args.steps,
        "objective_before": float(result.before),
        "objective_actions_refined": float(result.actions.objective),
        "objective_after": float(result.plan.objective),
        "goal_included_after": bool(np.all(np.asarray(result.plan.solution.steps.goal_included))),
        "theta_before": np.asarray(example.theta).tolist(),
        "theta_after": np.asarray(result.plan.theta).tolist(),
        "history_objective": np.asarray(result.plan.history_objective).tolist(),
        "scores_before": _step_scores(result.per_step),
        "scores_after": _step_scores(result.plan.solution.steps),
    }
    return summary, np.asarray(example.theta), np.asarray(result.plan.theta), example.theta_label


def _run_mjx(args: argparse.Namespace) -> tuple[dict, np.ndarray, np.ndarray, str]:
    from optimize._trajectory_mjx import refine_mjx

    result, qpos = refine_mjx(args.steps, inner_steps=args.inner_steps)
    qpos = np.asarray(qpos)
    p_x = (qpos[:, 3] - qpos[:, 0])[:, None]  # where the finger presses, from the block's centre
    summary = {
        "example": args.example,
        "steps": args.steps,
        "objective_before": float(result.before),
        "objective_actions_refined": float(result.actions.objective),
        "objective_after": float(result.actions.objective),
        "goal_included_after": bool(np.all(np.asarray(result.actions.steps.goal_included))),
        "qpos": qpos.tolist(),
        "scores_before": _step_scores(result.per_step),
        "scores_after": _step_scores(result.actions.steps),
    }
    return summary, p_x, p_x, "finger p_x on the block (m; the qpos path, not refined)"


def run(args: argparse.Namespace) -> int:
    _check(args)
    import jax

    jax.config.update("jax_enable_x64", True)
    if args.example == "mjx":
        summary, theta_before, theta_after, label = _run_mjx(args)
        after_label = "after (actions refined)"
    else:
        summary, theta_before, theta_after, label = _run_plan(args)
        after_label = "after (plan + actions refined)"
    before, after = summary["scores_before"], summary["scores_after"]
    plan = "" if args.example == "mjx" else f" -> {summary['objective_after']:.4f} (plan refined)"
    print(
        f"{args.example}: objective {summary['objective_before']:.4f} (per-step optima) -> "
        f"{summary['objective_actions_refined']:.4f} (actions refined){plan}; "
        f"goal kept at every step: {summary['goal_included_after']}"
    )
    if args.out is None:
        return 0
    parent = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".refine-", dir=parent)
    try:
        _figures(staging, before, after, theta_before, theta_after, label, after_label)
        with open(os.path.join(staging, "summary.json"), "w") as file:
            json.dump(summary, file, indent=1)
        os.makedirs(args.out, exist_ok=True)
        for name in sorted(os.listdir(staging)):
            os.replace(os.path.join(staging, name), os.path.join(args.out, name))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print(f"wrote {', '.join(sorted(os.listdir(args.out)))} to {args.out}")
    return 0

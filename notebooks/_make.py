"""Generate the example notebooks (tour, lever, tilt; refine_block, refine_tilt, refine_mjx) without outputs.

Run: python notebooks/_make.py [NAME ...]   (CI executes them: pytest --nbmake notebooks/)
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

SETUP = """import jax

jax.config.update("jax_enable_x64", True)  # float64: the scores' rank decisions are tighter
import dataclasses

import jax.numpy as jnp
import numpy as np

import jaxscore
from jaxscore import sweeps
from jaxscore import _figures as figures
from optimize.force import force_command, STATUS_NAMES

import io

from IPython.display import Image, display


def show(figure):
    \"\"\"Display a figure (jaxscore's figures render with the Agg backend, to files).\"\"\"
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    display(Image(buffer.getvalue()))"""


def tour() -> list:
    return [
        new_markdown_cell(
            "# A tour of jaxscore\n\n"
            "Hou & Mason, *Criteria for Maintaining Desired Contacts for Quasi-Static Systems* (IROS 2019), "
            "give four robustness scores for a hybrid force-velocity control (HFVC) action; every one that "
            "applies should be positive:\n\n"
            "* **crash** (eq. 18): how far the velocity command is from demanding a motion the contacts forbid;\n"
            "* **engage** (eq. 19): each contact's normal force (N);\n"
            "* **stick** (eq. 20): a sticking contact's force distance to its friction cone's edge (N);\n"
            "* **slide** (eq. 33): how firmly the command keeps a sliding contact sliding.\n\n"
            "This notebook builds the paper's block-pushing example (Sec. V), scores one action, "
            "reproduces Figs. 8 and 9 as `vmap` sweeps, and takes one gradient."
        ),
        new_code_cell(SETUP),
        new_markdown_cell(
            "## The system\n\nA unit block on the ground, pushed right by a point finger on its top edge. "
            "Coordinates: block `(vx, vy, ω)` at its centre, then the finger `(vx, vy)` (actuated). Contacts: "
            "0 left corner and 1 right corner (sliding right on the ground, μ = 0.3), 2 the finger (sticking, μ = 0.8). "
            "The action: velocity control along angle α, force control perpendicular to it (10 N pressing at α = 0)."
        ),
        new_code_cell(
            "system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)\n"
            "print('M:', system.jacobian.shape, ' C:', action.C.shape, ' D:', action.D.shape)\n"
            "s = jax.jit(jaxscore.scores)(system, action)\n"
            "print(f'S_crash = {float(s.crash):.4f}')\n"
            "for i, name in enumerate(['left', 'right', 'finger']):\n"
            "    print(f'{name:7s} engage {float(s.engage[i]):7.3f} N   '\n"
            "          f'stick {float(s.stick[i]) if s.stick_mask[i] else float(\"nan\"):7.3f} N   '\n"
            "          f'slide {float(s.slide[i]) if s.slide_mask[i] else float(\"nan\"):6.3f}')\n"
            "w = sweeps.worst(s)\n"
            "print('smallest:', sweeps.KINDS[int(w.kind)], int(w.contact), float(w.value))"
        ),
        new_markdown_cell(
            "Reading them: all applicable scores are positive, so this action keeps every contact in its mode. "
            "The smallest one names the first thing to go under disturbances. "
            "The finger presses 10 N (its engage score); the right corner carries more weight than the left one "
            "because the finger's friction pushes the block right along the top edge, tipping it forward."
        ),
        new_markdown_cell(
            "## Fig. 8: velocity-related scores against α\n\n"
            "For each α the force command comes from the force QP (`optimize.force.force_command`): the least-norm "
            "`b_D` keeping every normal force ≥ 1 N and the finger inside its friction cone. "
            "`sweeps.setting_one` runs all α in one `jit(vmap(...))` call."
        ),
        new_code_cell(
            "one = sweeps.setting_one(points=91)\n"
            "alpha = one.params['alpha_deg']\n"
            "print('S_crash max at alpha =', alpha[np.argmax(one.scores.crash)], 'deg;',\n"
            "      'at +-90 deg:', one.scores.crash[[0, -1]])\n"
            "print('ground S_slide at +-90 deg:', one.scores.slide[[0, -1], :2])\n"
            "print('force QP statuses:', {STATUS_NAMES[k]: int(np.sum(one.extra['force_status'] == k)) for k in range(4)})\n"
            "show(figures.figure_for(one))"
        ),
        new_markdown_cell(
            "As the paper says: S_crash peaks when the velocity command is tangent to the ground (α = 0) and falls "
            "to zero when it aligns with the contact normal (α = ±90°); there the sliding scores drop below zero: "
            "a corner would stick."
        ),
        new_markdown_cell("## Fig. 9: force-related scores against the finger position"),
        new_code_cell(
            "two = sweeps.setting_two(points=101)\n"
            "p_x = two.params['p_x_m']\n"
            "left = two.scores.engage[:, 0]\n"
            "print('left corner disengages at p_x =', p_x[np.argmax(left < 0)], 'm (the right corner is at 0.5 m)')\n"
            "print('finger engage and stick constant:', np.ptp(two.scores.engage[:, 2]), np.ptp(two.scores.stick[:, 2]))\n"
            "show(figures.figure_for(two))"
        ),
        new_markdown_cell(
            "## One gradient\n\nEverything is differentiable. How fast does the left corner lose its normal force "
            "as the finger moves right?"
        ),
        new_code_cell(
            "def left_engage(p_x):\n"
            "    return jaxscore.scores(*jaxscore.builders.planar_block(0.0, p_x)).engage[0]\n\n"
            "value, slope = jax.jit(jax.value_and_grad(left_engage))(0.0)\n"
            "print(f'S_engage(left) = {float(value):.3f} N, d/dp_x = {float(slope):.3f} N/m')\n"
            "print(f'linear prediction of where it reaches 0: p_x = {float(-value / slope):.3f} m')"
        ),
        new_markdown_cell(
            "The slope says each centimetre to the right takes about 0.1 N off the left corner; extrapolating, it "
            "disengages near p_x ≈ 0.4 m, what the sweep above shows (the relation is linear here). A planner can use "
            "such gradients to move the finger, or the action, towards more robust choices."
        ),
        new_markdown_cell("## Both at once: the α × p_x grid, smallest score and the failure it names"),
        new_code_cell(
            "table = sweeps.alpha_px_grid(points=60)\n"
            "w = sweeps.worst(jax.tree_util.tree_map(jnp.asarray, table.scores))\n"
            "print('points:', w.value.size, ' every score positive at', int(np.sum(np.asarray(w.value) > 0)))\n"
            "show(figures.figure_for(table))"
        ),
    ]


def lever() -> list:
    return [
        new_markdown_cell(
            "# Levering a block up against a corner (paper Fig. 1c, Fig. 5)\n\n"
            "A block leans in the corner of the floor and a wall (on the left). Its bottom edge runs from the wall "
            "corner to the floor corner at angle θ to the floor; a point finger on the top face levers it up: both "
            "corners slide (floor corner towards the wall, wall corner up), the finger sticks. "
            "See `jaxscore.builders._lever.lever_block` for the geometry."
        ),
        new_code_cell(SETUP + "\nfrom jaxscore.builders._lever import lever_block"),
        new_code_cell(
            "system, action = lever_block(theta=np.radians(70.0))\n"
            "command = jax.jit(force_command)(system, action, min_normal_force=0.5)\n"
            "print('force QP:', STATUS_NAMES[int(command.status)], ' b_D =', np.asarray(command.b_D))\n"
            "s = jax.jit(jaxscore.scores)(system, dataclasses.replace(action, b_D=command.b_D))\n"
            "print('crash', float(s.crash))\n"
            "print('engage (floor, wall, finger):', np.asarray(s.engage))\n"
            "print('slide (floor, wall):', np.asarray(s.slide[:2]), ' stick (finger):', float(s.stick[2]))"
        ),
        new_markdown_cell(
            "## Sweep over the lever angle\n\nThe force command at each angle is the force QP's (normal forces ≥ 0.5 N, "
            "finger in its cone); grey bands mark angles where no force command can do that."
        ),
        new_code_cell(
            "table = sweeps.lever(points=81)\n"
            "theta = table.params['theta_deg']\n"
            "feasible = table.extra['force_feasible']\n"
            "print('force QP feasible for theta in', theta[feasible].min(), '..', theta[feasible].max(), 'deg')\n"
            "w = sweeps.worst(jax.tree_util.tree_map(jnp.asarray, table.scores))\n"
            "good = feasible & (np.asarray(w.value) > 0)\n"
            "print('every score positive at', int(good.sum()), 'of', good.size, 'angles')\n"
            "show(figures.figure_for(table))"
        ),
        new_markdown_cell("## Where to put the finger? A gradient of the crash score"),
        new_code_cell(
            "def crash(finger_position):\n"
            "    return jaxscore.scores(*lever_block(np.radians(70.0), finger_position)).crash\n\n"
            "value, slope = jax.jit(jax.value_and_grad(crash))(0.5)\n"
            "print(f'S_crash = {float(value):.4f}, d S_crash / d finger_position = {float(slope):.4f}')"
        ),
    ]


def tilt() -> list:
    return [
        new_markdown_cell(
            "# Tilting a block about a table edge (Hou & Mason, ICRA 2019)\n\n"
            "A 75 mm, 0.5 kg cube is tilted up about one bottom edge by a point finger on its top face (μ = 0.8). "
            "Spatial (d = 3): the rotation edge is two sticking point contacts at its ends, the finger sticks too; "
            "the velocity command rotates the cube about the edge, force control presses in the two perpendicular "
            "directions. See `jaxscore.builders._tilt.tilt_block`."
        ),
        new_code_cell(SETUP + "\nfrom jaxscore.builders._tilt import tilt_block"),
        new_code_cell(
            "system, action = tilt_block(phi=np.radians(30.0))\n"
            "print('M:', system.jacobian.shape, ' C:', action.C.shape, ' D:', action.D.shape)\n"
            "command = jax.jit(force_command)(system, action, min_normal_force=0.2)\n"
            "print('force QP:', STATUS_NAMES[int(command.status)], ' b_D =', np.asarray(command.b_D), 'N')\n"
            "s = jax.jit(jaxscore.scores)(system, dataclasses.replace(action, b_D=command.b_D))\n"
            "print('crash', float(s.crash), ' engage', np.asarray(s.engage), ' stick', np.asarray(s.stick))"
        ),
        new_markdown_cell(
            "## Sweep over the tilt angle\n\nThe least-norm force command keeps every normal force ≥ 0.2 N; "
            "since it sits on a constraint's boundary the smallest score is often ~0 there by construction."
        ),
        new_code_cell(
            "table = sweeps.tilt(points=81)\n"
            "print('force QP feasible at', int(table.extra['force_feasible'].sum()), 'of', table.shape[0], 'angles')\n"
            "# Tilting turns the whole configuration rigidly about the edge, so the velocity-only\n"
            "# crash score can't change; gravity's direction relative to the cube does, so the forces do.\n"
            "print('S_crash range:', table.scores.crash.min(), table.scores.crash.max())\n"
            "show(figures.figure_for(table))"
        ),
        new_markdown_cell("## How does the required pressing force change with the tilt angle?"),
        new_code_cell(
            "def pressing(phi):\n"
            "    return force_command(*tilt_block(phi), min_normal_force=0.2).b_D[0]\n\n"
            "value, slope = jax.jit(jax.value_and_grad(pressing))(np.radians(30.0))\n"
            "print(f'b_D = {float(value):.3f} N, d b_D / d phi = {float(slope):.3f} N/rad')"
        ),
    ]


def refine_block() -> list:
    return [
        new_markdown_cell(
            '# Refining a block-pushing trajectory (issue #6)\n\nThe paper\'s planar block is pushed right at 1 m/s over ground whose friction rises from 0.2 to 0.35 and back.\nThe plan\'s free parameter is where the finger presses, `p_x(t)`; the actions choose the pushing angle and force.\nWe compare: independent per-step optima (the "before"), joint action refinement (smoothness term on consecutive\nvelocity-controlled subspaces), and plan refinement by the envelope-theorem gradient (see `docs/trajectory.md`).\nSmall sizes keep this notebook fast; `jaxscore refine block --steps 8 --out figs/` runs a larger one.'
        ),
        new_code_cell(
            'import jax\njax.config.update("jax_enable_x64", True)\nimport matplotlib\nmatplotlib.use("Agg")\nimport matplotlib.pyplot as plt\nimport numpy as np\nfrom optimize._trajectory_examples import block_example, refine_example\n\nexample = block_example(4)\nresult = refine_example(example, outer_steps=6, inner_steps=30)\nprint(f"objective: per-step optima {float(result.before):.4f}, actions refined {float(result.actions.objective):.4f}, "\n      f"plan refined {float(result.plan.objective):.4f}")\nassert float(result.plan.objective) >= float(result.before)\nassert bool(np.all(result.plan.solution.steps.goal_included))'
        ),
        new_code_cell(
            'steps = np.arange(example.theta.shape[0])\nbefore, after = result.per_step.scores, result.plan.solution.steps.scores\nfig, axes = plt.subplots(1, 3, figsize=(12, 3))\naxes[0].plot(steps, before.crash, "o--", label="before"); axes[0].plot(steps, after.crash, "o-", label="after"); axes[0].set_title("S_crash")\naxes[1].plot(steps, before.engage[:, :3], "o--"); axes[1].plot(steps, after.engage[:, :3], "o-"); axes[1].set_title("S_engage (left, right, finger)")\naxes[2].plot(steps, example.theta[:, 0], "o--", label="initial plan"); axes[2].plot(steps, result.plan.theta[:, 0], "o-", label="refined plan")\naxes[2].set_title("finger position p_x (m)")\nfor a in axes: a.set_xlabel("time step")\naxes[0].legend(); axes[2].legend(); fig.tight_layout()'
        ),
        new_code_cell(
            'print("plan objective per outer iteration:", np.round(np.asarray(result.plan.history_objective), 4))\nprint("refined p_x(t):", np.round(np.asarray(result.plan.theta[:, 0]), 3))'
        ),
    ]


REFINE_PLOT = """def plot_scores(steps, before, after, theta_before, theta_after, theta_label, after_label):
    fig, axes = plt.subplots(1, 4, figsize=(15, 3))
    masked_min = lambda v, m: np.where(np.asarray(m), np.asarray(v), np.inf).min(axis=1)
    axes[0].plot(steps, before.crash, "o--", label="before"); axes[0].plot(steps, after.crash, "o-", label=after_label)
    axes[0].set_title("S_crash")
    axes[1].plot(steps, masked_min(before.engage, before.engage_mask), "o--"); axes[1].plot(steps, masked_min(after.engage, after.engage_mask), "o-")
    axes[1].set_title("smallest S_engage (N)")
    axes[2].plot(steps, masked_min(before.stick, before.stick_mask), "o--"); axes[2].plot(steps, masked_min(after.stick, after.stick_mask), "o-")
    axes[2].set_title("smallest S_stick (N)")
    axes[3].plot(steps, theta_before, "o--", label="initial plan"); axes[3].plot(steps, theta_after, "o-", label="refined plan")
    axes[3].set_title(theta_label)
    for a in axes: a.set_xlabel("time step")
    axes[0].legend(fontsize=7); axes[3].legend(fontsize=7); fig.tight_layout()
    return fig"""


def refine_tilt() -> list:
    return [
        new_markdown_cell(
            "# Refining a block-tilting trajectory (issue #6, example b)\n\n"
            "A 75 mm, 0.5 kg block is tilted about its bottom corner from 0 to 45 degrees by a point finger on its top face "
            "(the ICRA 2019 tilting task, seen from the side: planar, 5 coordinates, see `optimize/_trajectory_tilt.py`). "
            "The plan's free parameter is where the finger touches the top face, `f(t)` (0 above the pivot, 1 at the far corner); "
            "the actions choose the finger's velocity-controlled direction and its force (budget 10 N).\n\n"
            "The per-step optima (the \"before\") come from the per-step pass of `refine_actions`, not from `optimize.solve`: "
            "the solver's unbounded force barrier drives this system to near-jamming actions with 1e6-1e12 N contact forces. "
            "Robustness to sticking enters through the force barrier, saturated at 10 N (`TrajectoryWeights.force_saturation`)."
        ),
        new_code_cell(
            "import jax\n"
            "jax.config.update(\"jax_enable_x64\", True)\n"
            "import matplotlib\n"
            "matplotlib.use(\"Agg\")\n"
            "import matplotlib.pyplot as plt\n"
            "import numpy as np\n"
            "from optimize._trajectory_examples import EXAMPLES, refine_example\n\n"
            "example = EXAMPLES[\"tilt\"](4)\n"
            "result = refine_example(example, outer_steps=6, inner_steps=30)\n"
            "print(f\"objective: per-step optima {float(result.before):.4f}, actions refined {float(result.actions.objective):.4f}, \"\n"
            "      f\"plan refined {float(result.plan.objective):.4f}\")\n"
            "assert float(result.plan.objective) >= float(result.before)\n"
            "assert bool(np.all(result.plan.solution.steps.goal_included))"
        ),
        new_code_cell(REFINE_PLOT),
        new_code_cell(
            "steps = np.arange(example.theta.shape[0])\n"
            "fig = plot_scores(steps, result.per_step.scores, result.plan.solution.steps.scores, example.theta[:, 0], "
            "result.plan.theta[:, 0], \"finger position f\", \"after (plan + actions)\")\n"
            "print(\"tilt (deg):\", np.round(np.degrees(np.asarray(example.context)), 1))\n"
            "print(\"refined f(t):\", np.round(np.asarray(result.plan.theta[:, 0]), 3))\n"
            "print(\"plan objective per outer iteration:\", np.round(np.asarray(result.plan.history_objective), 4))"
        ),
    ]


def refine_mjx() -> list:
    return [
        new_markdown_cell(
            "# Refining the actions of a trajectory from a MuJoCo scene (issue #6, example c)\n\n"
            "`examples/planar_block.xml` (the paper's planar block in MuJoCo's x-z plane) along a `qpos` path: the block slides "
            "right while the finger's contact point drifts over its top face. `jaxscore.mjx.contact_system_at` turns each "
            "configuration into a contact system (MJX collision, `jax.vmap` over the path), `make_trajectory` stacks them with "
            "the goal (block velocity `(1, 0, 0)`), and the actions are refined jointly. The plan (the `qpos` path) is not "
            "refined here; see `optimize/_trajectory_mjx.py`."
        ),
        new_code_cell(
            "import jax\n"
            "jax.config.update(\"jax_enable_x64\", True)\n"
            "import matplotlib\n"
            "matplotlib.use(\"Agg\")\n"
            "import matplotlib.pyplot as plt\n"
            "import numpy as np\n"
            "from optimize._trajectory_mjx import refine_mjx\n\n"
            "result, qpos = refine_mjx(4, inner_steps=30)\n"
            "print(\"qpos path (block_x, block_z, block_rot, finger_x, finger_z):\\n\", np.round(np.asarray(qpos), 3))\n"
            "print(f\"objective: per-step optima {float(result.before):.4f}, actions refined {float(result.actions.objective):.4f}\")\n"
            "assert float(result.actions.objective) >= float(result.before)\n"
            "assert bool(np.all(result.actions.steps.goal_included))"
        ),
        new_code_cell(REFINE_PLOT),
        new_code_cell(
            "steps = np.arange(qpos.shape[0])\n"
            "p_x = np.asarray(qpos[:, 3] - qpos[:, 0])\n"
            "fig = plot_scores(steps, result.per_step.scores, result.actions.steps.scores, p_x, p_x, "
            "\"finger p_x on the block (m, not refined)\", \"after (actions refined)\")\n"
            "print(\"consecutive subspace distance (sum):\", float(result.actions.smoothness))"
        ),
    ]


def main() -> None:
    notebooks = (("tour", tour()), ("lever", lever()), ("tilt", tilt()))
    notebooks += (("refine_block", refine_block()), ("refine_tilt", refine_tilt()), ("refine_mjx", refine_mjx()))
    # Names on the command line regenerate only those (cell ids are random, so
    # rewriting the others would change them for nothing).
    wanted = set(sys.argv[1:]) or {name for name, _ in notebooks}
    for name, cells in notebooks:
        if name not in wanted:
            continue
        notebook = new_notebook(cells=cells)
        notebook.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
        nbformat.write(notebook, HERE / f"{name}.ipynb")


if __name__ == "__main__":
    main()

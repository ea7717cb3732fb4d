"""``jaxscore score``: the robustness scores of systems from JSON, NPZ, an MJCF scene,
or (with no input) the built-in planar block.

Many systems of mixed sizes are grouped by shape ``(l, d, n, n_a, n_av)``; each
group is stacked and scored by one compiled ``jit(vmap(...))`` (in chunks of
:data:`CHUNK_SIZE`, the last padded, so still one compilation per group), and
results go back in input order. Batch lengths are rounded up to a power of two
(padding with copies of a real system), so JAX's persistent compilation cache
(``JAX_COMPILATION_CACHE_DIR``) serves later runs on other files too.

Everything is read, validated and scored before anything is printed, so an error
prints one line on stderr and nothing on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import math
import os
import sys
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from . import _validate, io
from ._nominal import nominal
from ._scores import scores
from ._types import Action, ContactSystem, Nominal, Scores
from .cli import CliError

CHUNK_SIZE = 4096
"""Most systems per compiled call; bounds memory on huge batches."""

PROGRESS_DELAY_S = 1.0
"""With ``--progress`` unset, the bar appears (on a terminal) only after this long."""

NOT_APPLICABLE = "—"


# --------------------------------------------------------------------------- scoring


def _score_one(system: ContactSystem, action: Action) -> tuple[Scores, Nominal]:
    return scores(system, action), nominal(system, action)


_score_batch = jax.jit(jax.vmap(_score_one))
"""One compilation per shape group (and dtype, and chunk length)."""


def _group_key(system: ContactSystem, action: Action) -> tuple[int, ...]:
    l, d, n = system.jacobian.shape[-3:]
    return (l, d, n, system.n_actuated, action.C.shape[-2])


def group_by_shape(problems: Sequence[tuple[ContactSystem, Action]]) -> list[tuple[ContactSystem, Action, np.ndarray]]:
    """Stack problems of equal shape ``(l, d, n, n_a, n_av)``: ``[(systems, actions, input indices)]``.

    Groups come in order of first appearance; leaves are numpy arrays.
    """
    members: dict[tuple[int, ...], list[int]] = {}
    for index, (system, action) in enumerate(problems):
        members.setdefault(_group_key(system, action), []).append(index)
    groups = []
    for indices in members.values():
        systems = jax.tree.map(lambda *leaves: np.stack(leaves), *[problems[i][0] for i in indices])
        actions = jax.tree.map(lambda *leaves: np.stack(leaves), *[problems[i][1] for i in indices])
        groups.append((systems, actions, np.asarray(indices)))
    return groups


def _cast(tree: Any, dtype: Any) -> Any:
    return jax.tree.map(lambda leaf: jnp.asarray(leaf if leaf.dtype == np.bool_ else leaf.astype(dtype)), tree)


def _pad_take(tree: Any, start: int, stop: int, length: int) -> Any:
    """Rows ``start:stop`` padded to ``length`` by repeating the last one (a valid system)."""
    rows = np.minimum(np.arange(start, start + length), stop - 1)
    return jax.tree.map(lambda leaf: leaf[rows], tree)


def score_groups(
    groups: Sequence[tuple[ContactSystem, Action, np.ndarray]], dtype: Any, progress: tqdm | None = None
) -> list[tuple[Scores, Nominal]]:
    """Score each stacked group (see :func:`group_by_shape`): numpy ``(Scores, Nominal)`` per group."""
    outputs = []
    for systems, actions, indices in groups:
        size = len(indices)
        length = min(1 << (size - 1).bit_length(), CHUNK_SIZE)  # next power of two: few distinct programs
        pieces = []
        for start in range(0, size, length):
            stop = min(start + length, size)
            chunk = _pad_take(systems, start, stop, length), _pad_take(actions, start, stop, length)
            result = _score_batch(*_cast(chunk, dtype))
            pieces.append(jax.tree.map(lambda leaf, count=stop - start: np.asarray(leaf)[:count], result))
            if progress is not None:
                progress.update(stop - start)
        outputs.append(jax.tree.map(lambda *leaves: np.concatenate(leaves), *pieces))
    return outputs


def _check_finite(group_output: tuple[Scores, Nominal], indices: np.ndarray, names: Sequence[str]) -> None:
    # Masked score entries hold 0, so any non-finite value is a real failure.
    for path, leaf in jax.tree_util.tree_flatten_with_path(group_output)[0]:
        if np.issubdtype(leaf.dtype, np.floating):
            bad = ~np.isfinite(leaf.reshape(leaf.shape[0], -1)).all(axis=1)
            if bad.any():
                field = jax.tree_util.keystr(path[1:]).lstrip(".")
                raise ValueError(f"{names[indices[np.argmax(bad)]]}: non-finite {field} (degenerate input?)")


def results_as_dicts(
    groups: Sequence[tuple[ContactSystem, Action, np.ndarray]],
    outputs: Sequence[tuple[Scores, Nominal]],
    total: int,
    names: Sequence[str],
) -> list[dict[str, Any]]:
    """Per-system JSON-ready results (issue #2 item 5 layout), in input order."""
    results: list[dict[str, Any]] = [{} for _ in range(total)]
    for (_, _, indices), output in zip(groups, outputs):
        _check_finite(output, indices, names)
        score, solution = output
        columns = {
            "crash": score.crash.tolist(),
            "engage": np.where(score.engage_mask, score.engage, np.nan).tolist(),
            "stick": np.where(score.stick_mask, score.stick, np.nan).tolist(),
            "slide": np.where(score.slide_mask, score.slide, np.nan).tolist(),
            "velocity": solution.velocity.tolist(),
            "force": solution.force.tolist(),
            "contact_force": solution.contact_force.tolist(),
            "residual": solution.residual.tolist(),
        }
        for row, index in enumerate(indices.tolist()):
            per_contact = zip(columns["engage"][row], columns["stick"][row], columns["slide"][row])
            results[index] = {
                "crash": columns["crash"][row],
                # NaN marks a masked entry here (outputs were checked finite above).
                "contacts": [
                    {key: (None if math.isnan(value) else value) for key, value in zip(("engage", "stick", "slide"), values)}
                    for values in per_contact
                ],
                "velocity": columns["velocity"][row],
                "force": columns["force"][row],
                "contact_force": columns["contact_force"][row],
                "residual": columns["residual"][row],
            }
    return results


# --------------------------------------------------------------------------- output


def _number(value: float | None) -> str:
    return f"{NOT_APPLICABLE:>12}" if value is None else f"{value:>12.6g}"


def format_table(results: Sequence[dict[str, Any]], modes: Sequence[Sequence[str]], titles: Sequence[str]) -> str:
    """Aligned text: per system a header, a row per contact, then crash and residual."""
    blocks = []
    for result, system_modes, title in zip(results, modes, titles):
        lines = [title, f"{'contact':>7}  {'mode':<6}{'engage':>12}{'stick':>12}{'slide':>12}"]
        for index, (contact, mode) in enumerate(zip(result["contacts"], system_modes)):
            numbers = "".join(_number(contact[key]) for key in ("engage", "stick", "slide"))
            lines.append(f"{index:>7}  {mode:<6}{numbers}")
        lines.append(f"{'crash':<15}{_number(result['crash'])}")
        lines.append(f"{'residual':<15}{_number(result['residual'])}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n"


def _modes(system: ContactSystem) -> list[str]:
    sliding, active = np.asarray(system.sliding).tolist(), np.asarray(system.active).tolist()
    return [("slide" if slides else "stick") if is_active else "off" for slides, is_active in zip(sliding, active)]


def _shape_title(name: str, system: ContactSystem, action: Action) -> str:
    l, d, n = np.shape(system.jacobian)[-3:]
    return f"{name}  (l={l}, d={d}, n={n}, n_a={system.n_actuated}, n_av={np.shape(action.C)[-2]})"


# --------------------------------------------------------------------------- inputs


@dataclasses.dataclass(frozen=True)
class _Inputs:
    """What to score, and how to show it."""

    groups: list[tuple[ContactSystem, Action, np.ndarray]]
    """Stacked shape groups with the input indices of their members (see :func:`group_by_shape`)."""
    names: list[str]
    """Per system, what errors call it: ``system`` or ``systems[i]``."""
    is_list: bool
    """Whether the output is a list (a JSON list or an NPZ batch was read)."""
    modes: list[list[str]]
    """Per system, per contact: ``stick``, ``slide`` or ``off`` (inactive)."""
    titles: list[str]
    """Per system, the table's header line."""

    @classmethod
    def from_problems(
        cls, problems: list[tuple[ContactSystem, Action]], names: list[str], is_list: bool, title: str | None = None
    ) -> _Inputs:
        titles = [title or _shape_title(name, *problem) for name, problem in zip(names, problems)]
        return cls(group_by_shape(problems), names, is_list, [_modes(system) for system, _ in problems], titles)


def _numpy_tree(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def _read_json_input(path: str) -> _Inputs:
    if path == "-":
        text, source = sys.stdin.read(), "<stdin>"
    else:
        text, source = io._read_text(path), path
    problems, is_list = io.parse_json(text, source)
    names = [f"systems[{index}]" for index in range(len(problems))] if is_list else ["system"]
    for name, (_, action) in zip(names, problems):
        if action is None:
            raise ValueError(f"{name}.action: missing (scoring needs an HFVC action: C, b_C, D, b_D)")
    return _Inputs.from_problems(problems, names, is_list)


def _read_npz_input(path: str) -> _Inputs:
    system, action = io.read_npz(path)
    if action is None:
        raise ValueError(f"{path}: no action (keys C, b_C, D, b_D); scoring needs one")
    size = system.jacobian.shape[0]
    names = [f"systems[{index}]" for index in range(size)]
    modes = np.where(system.active, np.where(system.sliding, "slide", "stick"), "off").tolist()
    titles = [_shape_title(name, system, action) for name in names]
    return _Inputs([(system, action, np.arange(size))], names, True, modes, titles)


def _split_names(values: Sequence[str] | None) -> list[str]:
    return [name.strip() for value in values or () for name in value.split(",") if name.strip()]


def _parse_modes(values: Sequence[str] | None) -> dict[str, str]:
    modes = {}
    for item in _split_names(values):
        name, separator, mode = item.partition("=")
        if not separator or not name:
            raise CliError(f"--modes: expected NAME=stick or NAME=slide, got {item!r}")
        if mode not in io.MODES:
            raise CliError(f"--modes: {name}: expected 'stick' or 'slide', got {mode!r}")
        modes[name] = mode
    return modes


def _parse_qpos(values: Sequence[str] | None) -> list[float] | None:
    if values is None:
        return None
    try:
        return [float(item) for item in _split_names(values)]
    except ValueError:
        raise CliError(f"--qpos: expected numbers, got {' '.join(values)!r}") from None


def _read_mjcf_input(args: argparse.Namespace) -> _Inputs:
    actuated = _split_names(args.actuated)
    if not actuated:
        raise CliError("--mjcf needs --actuated NAMES (the robot's joints)")
    if args.action is None:
        raise CliError("--mjcf needs --action FILE.json (an object with C, b_C, D, b_D): a scene carries no HFVC action")
    modes = _parse_modes(args.modes)
    qpos = _parse_qpos(args.qpos)
    try:
        module = importlib.import_module("jaxscore.mjx")
    except ModuleNotFoundError as error:
        if error.name not in ("jaxscore.mjx", "mujoco", "mujoco.mjx"):
            raise
        raise CliError(f"--mjcf needs jaxscore.mjx.system_from_mjcf, which is not available here ({error})") from None
    system_from_mjcf = getattr(module, "system_from_mjcf", None)
    if system_from_mjcf is None:
        raise CliError("--mjcf needs jaxscore.mjx.system_from_mjcf, which this jaxscore.mjx does not define yet")
    system = _numpy_tree(system_from_mjcf(args.mjcf, actuated, modes, default_mode=args.default_mode, qpos=qpos))
    _validate.validate_system(system)
    action = io.read_action_json(args.action, system)
    return _Inputs.from_problems([(system, action)], ["system"], False, title=f"system  ({args.mjcf})")


def _read_block_input() -> _Inputs:
    from .builders import planar_block

    # Compiled: op-by-op the builder takes seconds on a cold process.
    system, action = _numpy_tree(jax.jit(lambda: planar_block(alpha=0.0, p_x=0.0))())
    title = "system  (built-in planar block, alpha = 0, p_x = 0)"
    return _Inputs.from_problems([(system, action)], ["system"], False, title=title)


def _read_inputs(args: argparse.Namespace) -> _Inputs:
    scene_flags = {"--actuated": args.actuated, "--modes": args.modes, "--qpos": args.qpos, "--action": args.action}
    mjcf_only = [flag for flag, value in scene_flags.items() if value is not None]
    if args.mjcf is not None:
        if args.file is not None:
            raise CliError("give either FILE or --mjcf, not both")
        return _read_mjcf_input(args)
    if mjcf_only:
        raise CliError(f"{mjcf_only[0]} goes with --mjcf")
    if args.file is None:
        return _read_block_input()
    path = args.file
    suffix = os.path.splitext(path)[1].lower()
    if path == "-" or suffix == ".json":
        reader = _read_json_input
    elif suffix == ".npz":
        reader = _read_npz_input
    else:
        raise CliError(f"{path}: expected a .json or .npz file (or - for JSON on stdin)")
    try:
        return reader(path)
    except (FileNotFoundError, IsADirectoryError, PermissionError) as error:
        raise CliError(f"{path}: cannot read ({error.strerror})") from None


# --------------------------------------------------------------------------- command


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``jaxscore score``."""
    parser = subparsers.add_parser(
        "score",
        help="robustness scores of HFVC actions (JSON, NPZ, MJCF, or the built-in block)",
        description=(
            "Print the four robustness scores (Hou & Mason, IROS 2019) and the nominal solution of each system. "
            "With no FILE, score the built-in planar block (alpha = 0, p_x = 0). See docs/cli.md."
        ),
    )
    parser.add_argument(
        "file", nargs="?", metavar="FILE", help="systems: .json (one or a list; - reads stdin) or .npz batch"
    )
    parser.add_argument("--json", action="store_true", help="print exactly one JSON value instead of a table")
    parser.add_argument(
        "--x64", action=argparse.BooleanOptionalAction, default=True, help="compute in float64 (default) or float32"
    )
    parser.add_argument("--x32", dest="x64", action="store_false", help="same as --no-x64")
    parser.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar on stderr (default: on a terminal, for runs over 1 s)",
    )
    scene = parser.add_argument_group("MuJoCo scenes (through jaxscore.mjx)")
    scene.add_argument("--mjcf", metavar="FILE.xml", help="score the contacts of an MJCF scene instead of FILE")
    scene.add_argument(
        "--actuated", action="append", metavar="NAMES", help="comma-separated actuated joint names (or dof indices)"
    )
    scene.add_argument(
        "--modes", action="append", metavar="NAME=MODE,...", help="contact modes by geom/body name: stick or slide"
    )
    scene.add_argument(
        "--default-mode", choices=io.MODES, default="stick", help="mode of contacts --modes does not name (default stick)"
    )
    scene.add_argument("--qpos", nargs="+", metavar="Q", help="generalized positions (numbers, space- or comma-separated)")
    scene.add_argument("--action", metavar="FILE.json", help="the HFVC action: a JSON object with C, b_C, D, b_D")
    parser.set_defaults(func=run)


def _score(args: argparse.Namespace) -> str:
    dtype = np.float64 if args.x64 else np.float32
    inputs = _read_inputs(args)
    total = len(inputs.names)
    show = sys.stderr.isatty() if args.progress is None else args.progress
    with tqdm(
        total=total,
        disable=not show,
        file=sys.stderr,
        delay=PROGRESS_DELAY_S if args.progress is None else 0.0,
        unit="system",
        leave=False,
        desc="scoring",
    ) as bar:
        outputs = score_groups(inputs.groups, dtype, bar if show else None)
    results = results_as_dicts(inputs.groups, outputs, total, inputs.names)
    if args.json:
        return json.dumps(results if inputs.is_list else results[0], allow_nan=False) + "\n"
    return format_table(results, inputs.modes, inputs.titles)


def run(args: argparse.Namespace) -> int:
    """Read, validate and score everything, then print once (nothing partial on error)."""
    previous = jax.config.jax_enable_x64
    # Before any array is created: the dtype of everything below follows it.
    jax.config.update("jax_enable_x64", bool(args.x64))
    try:
        text = _score(args)
    finally:
        jax.config.update("jax_enable_x64", previous)
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0

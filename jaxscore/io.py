"""JSON and NPZ interchange of contact systems and HFVC actions.

JSON: one system, or a list of them (docs/cli.md has the full description)::

    {"n_actuated": 2,
     "contacts": [{"jacobian": [[...n...], [...n...]], "mode": "slide", "mu": 0.3,
                   "slide_direction": [1.0]},
                  {"jacobian": [...], "mode": "stick", "mu": 0.8}],
     "external_force": [...n...],
     "action": {"C": [[...n...]], "b_C": [1.0], "D": [[...n...]], "b_D": [10.0]}}

``jacobian`` is the contact's local Jacobian ``(d, n)`` (normal row first, then
``d - 1`` tangents; every contact has the same ``d``); ``slide_direction``
``(d - 1,)`` is required for sliding contacts and not allowed for sticking ones;
``external_force`` defaults to zero; an optional ``"active": false`` marks a
padding contact; ``C``/``D`` may be ``[]`` when ``n_av``/``n_af`` is 0; ``action``
may be left out (``--mjcf`` style systems get one from elsewhere).

NPZ (:func:`save_npz` / :func:`load_npz`): a batch of ``B`` systems of one shape,
the fields of :class:`~jaxscore.ContactSystem` and :class:`~jaxscore.Action`
stacked along a leading axis::

    jacobian (B, l, d, n) float    sliding (B, l) bool      mu (B, l) float
    slide_direction (B, l, d-1)    external_force (B, n)    active (B, l) bool
    n_actuated () int              C (B, n_av, n)  b_C (B, n_av)  D (B, n_af, n)  b_D (B, n_af)

(``C``, ``b_C``, ``D``, ``b_D`` all present or all absent.)

Every reader validates (:mod:`jaxscore._validate`) and raises ``ValueError``
naming the offending field, e.g. ``systems[3].contacts[1].jacobian: expected
shape (2, 5) (d, n), got (3, 5)``. Writers write to a temporary file and rename
it, so an error never leaves a partial file.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from typing import IO, Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _validate
from ._types import Action, ContactSystem

MODES = ("stick", "slide")
SYSTEM_KEYS = ("n_actuated", "contacts", "external_force", "action")
CONTACT_KEYS = ("jacobian", "mode", "mu", "slide_direction", "active")
NPZ_SYSTEM_KEYS = ("jacobian", "sliding", "mu", "slide_direction", "external_force", "active", "n_actuated")
NPZ_ACTION_KEYS = ("C", "b_C", "D", "b_D")

Problem = tuple[ContactSystem, Action | None]
"""A system and the action to score it with (``None`` when the input had none)."""


# --------------------------------------------------------------------------- JSON reading


def _json_type(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if value is None:
        return "null"
    names = {dict: "an object", list: "a list", str: "a string", int: "a number", float: "a number"}
    return names.get(type(value), type(value).__name__)


def _object(value: Any, name: str, required: Sequence[str], optional: Sequence[str]) -> dict[str, Any]:
    """``value`` as a JSON object with exactly the allowed keys."""
    if not isinstance(value, dict):
        raise ValueError(f"{name}: expected an object with keys {', '.join(required)}, got {_json_type(value)}")
    for key in required:
        if key not in value:
            raise ValueError(f"{name}.{key}: missing (required)")
    for key in value:
        if key not in required and key not in optional:
            allowed = ", ".join(list(required) + list(optional))
            raise ValueError(f"{name}: unknown key {key!r} (expected {allowed})")
    return value


_NUMBER_TYPES = frozenset((int, float))


def _only_numbers(item: Any) -> bool:
    """Whether ``item`` is a number or nested lists of numbers (fast path: no names built)."""
    if type(item) is list:
        return all(type(x) in _NUMBER_TYPES for x in item) or all(type(x) is list and _only_numbers(x) for x in item)
    return type(item) in _NUMBER_TYPES


def _numbers(value: Any, name: str) -> np.ndarray:
    """A rectangular nested list of JSON numbers as a float64 array (booleans and strings refused).

    Hand-checked because ``np.array`` silently turns ``true`` and ``"1.5"`` into numbers.
    """

    def walk(item: Any, where: str) -> None:
        if isinstance(item, list):
            for index, element in enumerate(item):
                walk(element, f"{where}[{index}]")
        elif isinstance(item, bool) or not isinstance(item, (int, float)):
            raise ValueError(f"{name}{where}: expected a number, got {_json_type(item)}")

    if not _only_numbers(value):
        walk(value, "")  # finds and names the offender
    try:
        return np.array(value, dtype=np.float64)
    except ValueError:
        raise ValueError(f"{name}: expected a rectangular array of numbers, got ragged nested lists") from None
    except OverflowError:
        raise ValueError(f"{name}: expected numbers representable as float64") from None


def _shaped(value: Any, shape: tuple[int, ...], symbols: Sequence[str], name: str) -> np.ndarray:
    array = _numbers(value, name)
    _validate.check_shape(array, shape, symbols, name)
    return array


def _action_from_json(value: Any, n: int, n_actuated: int, name: str) -> Action:
    action = _object(value, name, NPZ_ACTION_KEYS, ())
    fields = {}
    for matrix_field, vector_field, rows in (("C", "b_C", "n_av"), ("D", "b_D", "n_af")):
        matrix = _numbers(action[matrix_field], f"{name}.{matrix_field}")
        if matrix.size == 0 and matrix.ndim == 1:  # [] means no rows
            matrix = matrix.reshape(0, n)
        if matrix.ndim != 2:
            raise ValueError(
                f"{name}.{matrix_field}: expected a matrix of shape ({rows}, n) with n = {n} (or []), got shape {matrix.shape}"
            )
        _validate.check_shape(matrix, (matrix.shape[0], n), (rows, "n"), f"{name}.{matrix_field}")
        fields[matrix_field] = matrix
        fields[vector_field] = _shaped(action[vector_field], (matrix.shape[0],), (rows,), f"{name}.{vector_field}")
    _validate.check_action_values(
        fields["C"], fields["b_C"], fields["D"], fields["b_D"], n_actuated, _validate.json_names(name, action_prefix=name), name
    )
    return Action(**fields)


def action_from_dict(value: Any, system: ContactSystem, name: str = "action") -> Action:
    """The ``"action"`` object of the JSON format, checked against ``system``.

    Leaves are float64 numpy arrays; see :func:`load_json` for jax arrays.
    """
    return _action_from_json(value, int(system.jacobian.shape[-1]), system.n_actuated, name)


def system_from_dict(value: Any, name: str = "system", extra_keys: Sequence[str] = ()) -> tuple[ContactSystem, Action | None]:
    """One JSON system object (already ``json.load``-ed) as ``(system, action or None)``.

    Leaves are float64/bool numpy arrays, so large inputs can be stacked cheaply;
    :func:`load_json` returns jax arrays. ``extra_keys`` are tolerated (and
    ignored) top-level keys, for formats that extend this one.

    Raises:
      ValueError: naming the field, e.g. ``system.contacts[1].mu: expected >= 0, got -1.0``.
    """
    obj = _object(value, name, ("n_actuated", "contacts"), ("external_force", "action") + tuple(extra_keys))
    n_actuated = obj["n_actuated"]
    if isinstance(n_actuated, bool) or not isinstance(n_actuated, int):
        raise ValueError(f"{name}.n_actuated: expected an integer, got {_json_type(n_actuated)} {json.dumps(n_actuated)}")
    contacts = obj["contacts"]
    if not isinstance(contacts, list) or not contacts:
        raise ValueError(f"{name}.contacts: expected a non-empty list of contact objects, got {_json_type(contacts)}")

    first_name = f"{name}.contacts[0].jacobian"
    first = contacts[0].get("jacobian") if isinstance(contacts[0], dict) else None
    if first is not None:
        first = _numbers(first, first_name)
        if first.ndim != 2 or first.shape[0] not in (2, 3):
            raise ValueError(f"{first_name}: expected a (d, n) matrix with d = 2 (planar) or 3 (spatial), got shape {first.shape}")
        d, n = first.shape
    jacobian, sliding, mu, slide_direction, active = [], [], [], [], []
    for index, contact_value in enumerate(contacts):
        where = f"{name}.contacts[{index}]"
        contact = _object(contact_value, where, ("jacobian", "mode", "mu"), ("slide_direction", "active"))
        jacobian.append(_shaped(contact["jacobian"], (d, n), ("d", "n"), f"{where}.jacobian"))
        mode = contact["mode"]
        if mode not in MODES:
            raise ValueError(f"{where}.mode: expected 'stick' or 'slide', got {json.dumps(mode)}")
        sliding.append(mode == "slide")
        mu.append(_shaped(contact["mu"], (), (), f"{where}.mu"))
        if mode == "slide":
            if "slide_direction" not in contact:
                raise ValueError(
                    f"{where}.slide_direction: missing (required for a sliding contact), expected shape ({d - 1},) (d-1,)"
                )
            slide_direction.append(_shaped(contact["slide_direction"], (d - 1,), ("d-1",), f"{where}.slide_direction"))
        else:
            if "slide_direction" in contact:
                raise ValueError(f"{where}.slide_direction: only sliding contacts take one (mode is 'stick')")
            slide_direction.append(np.eye(1, d - 1).reshape(d - 1))  # unused; the first tangent, as from_matrices does
        is_active = contact.get("active", True)
        if not isinstance(is_active, bool):
            raise ValueError(f"{where}.active: expected true or false, got {_json_type(is_active)}")
        active.append(is_active)

    if "external_force" in obj:
        external_force = _shaped(obj["external_force"], (n,), ("n",), f"{name}.external_force")
    else:
        external_force = np.zeros(n)
    system = ContactSystem(
        jacobian=np.stack(jacobian),
        sliding=np.asarray(sliding, bool),
        mu=np.stack(mu),
        slide_direction=np.stack(slide_direction),
        external_force=external_force,
        active=np.asarray(active, bool),
        n_actuated=n_actuated,
    )
    _validate.check_system_values(
        system.jacobian,
        system.sliding,
        system.mu,
        system.slide_direction,
        system.external_force,
        system.active,
        n_actuated,
        _validate.json_names(name),
        name,
    )
    action = _action_from_json(obj["action"], n, n_actuated, f"{name}.action") if "action" in obj else None
    return system, action


def _decode(text: str, source: str) -> Any:
    """``json.loads`` with a one-line, located error."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{source}: malformed JSON: {error.msg} at line {error.lineno} column {error.colno}") from None
    except RecursionError:
        raise ValueError(f"{source}: malformed JSON: nested too deeply") from None


def parse_json(
    text: str, source: str = "<json>", extra_keys: Sequence[str] = ()
) -> tuple[list[tuple[ContactSystem, Action | None]], bool]:
    """Parse JSON text into ``(problems with numpy leaves, whether the top level is a list)``.

    Systems of a list are named ``systems[i]`` in errors, a lone one ``system``.
    """
    value = _decode(text, source)
    if isinstance(value, list):
        if not value:
            raise ValueError(f"{source}: expected a system object or a non-empty list of them, got []")
        return [system_from_dict(item, f"systems[{index}]", extra_keys) for index, item in enumerate(value)], True
    return [system_from_dict(value, "system", extra_keys)], False


def _read_text(path: str | os.PathLike[str]) -> str:
    try:
        with open(path, encoding="utf-8") as file:
            return file.read()
    except UnicodeDecodeError:
        raise ValueError(f"{os.fspath(path)}: malformed JSON: not UTF-8 text") from None


def read_action_json(path: str | os.PathLike[str], system: ContactSystem, name: str = "action") -> Action:
    """Read a file holding one JSON ``"action"`` object (``C``, ``b_C``, ``D``, ``b_D``) for ``system``.

    Leaves are float64 numpy arrays.
    """
    return action_from_dict(_decode(_read_text(path), os.fspath(path)), system, name)


def _to_jax(problem: tuple[ContactSystem, Action | None], dtype: Any) -> Problem:
    dtype = jnp.result_type(float) if dtype is None else dtype

    def convert(leaf: Any) -> Any:
        leaf = np.asarray(leaf)
        return jnp.asarray(leaf if leaf.dtype == np.bool_ else leaf.astype(dtype))

    system, action = problem
    return jax.tree.map(convert, system), None if action is None else jax.tree.map(convert, action)


def loads_json(text: str, dtype: Any = None) -> Problem | list[Problem]:
    """Systems from JSON text: a ``(system, action)`` pair for an object, a list for a list.

    Args:
      text: the JSON document.
      dtype: float dtype of the arrays; default JAX's default float.
    """
    problems, is_list = parse_json(text)
    converted = [_to_jax(problem, dtype) for problem in problems]
    return converted if is_list else converted[0]


def load_json(path: str | os.PathLike[str], dtype: Any = None) -> Problem | list[Problem]:
    """Read a JSON file of one system (→ ``(system, action)``) or a list (→ list of pairs).

    ``action`` is ``None`` for systems written without one.

    Examples:
      >>> from jaxscore import io
      >>> system, action = io.load_json("examples/planar_block.json")
      >>> system.jacobian.shape, action.C.shape
      ((3, 2, 5), (1, 5))
    """
    problems, is_list = parse_json(_read_text(path), os.fspath(path))
    converted = [_to_jax(problem, dtype) for problem in problems]
    return converted if is_list else converted[0]


# --------------------------------------------------------------------------- JSON writing


def _floats(array: Any) -> Any:
    values = np.asarray(array)
    if not np.all(np.isfinite(values)):
        raise ValueError("cannot write non-finite numbers to JSON")
    return values.astype(np.float64).tolist()


def action_to_dict(action: Action) -> dict[str, Any]:
    """The JSON ``"action"`` object of one (unbatched) action."""
    return {field: _floats(getattr(action, field)) for field in NPZ_ACTION_KEYS}


def system_to_dict(system: ContactSystem, action: Action | None = None, name: str = "system") -> dict[str, Any]:
    """One (unbatched) system, and its action if given, as a JSON-ready dict.

    Sticking contacts get no ``slide_direction`` (they don't use one); active
    contacts no ``active`` key. Validates first (errors call it ``name``), so
    what is written reads back.
    """
    _validate.validate_system(system, name)
    if np.asarray(system.jacobian).ndim != 3:
        raise ValueError(
            f"{name}.jacobian: expected one system, shape (l, d, n), got {np.shape(system.jacobian)}; write batches with save_npz"
        )
    contacts = []
    jacobian, mu, direction = _floats(system.jacobian), _floats(system.mu), _floats(system.slide_direction)
    for index, (slides, is_active) in enumerate(zip(np.asarray(system.sliding).tolist(), np.asarray(system.active).tolist())):
        contact: dict[str, Any] = {"jacobian": jacobian[index], "mode": "slide" if slides else "stick", "mu": mu[index]}
        if slides:
            contact["slide_direction"] = direction[index]
        if not is_active:
            contact["active"] = False
        contacts.append(contact)
    result: dict[str, Any] = {
        "n_actuated": int(system.n_actuated),
        "contacts": contacts,
        "external_force": _floats(system.external_force),
    }
    if action is not None:
        _validate.validate_action(system, action, f"{name}.action")
        result["action"] = action_to_dict(action)
    return result


def _problems_to_value(value: Problem | Sequence[Problem]) -> Any:
    if isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], ContactSystem):
        return system_to_dict(*value)
    if isinstance(value, ContactSystem):
        return system_to_dict(value)
    items = list(value)
    return [
        system_to_dict(*item, name=f"systems[{index}]") if isinstance(item, tuple) else system_to_dict(item, name=f"systems[{index}]")
        for index, item in enumerate(items)
    ]


def _is_numeric(value: Any) -> bool:
    return isinstance(value, (int, float)) or (isinstance(value, list) and all(_is_numeric(item) for item in value))


def _pretty(value: Any, indent: int, level: int = 0) -> str:
    """Indented JSON whose numeric arrays stay on one line (readable Jacobians)."""
    if _is_numeric(value) or not isinstance(value, (dict, list)) or not value:
        return json.dumps(value, allow_nan=False)
    inner = " " * (indent * (level + 1))
    if isinstance(value, dict):
        items = [f"{inner}{json.dumps(key)}: {_pretty(item, indent, level + 1)}" for key, item in value.items()]
        brackets = "{}"
    else:
        items = [f"{inner}{_pretty(item, indent, level + 1)}" for item in value]
        brackets = "[]"
    return brackets[0] + "\n" + ",\n".join(items) + "\n" + " " * (indent * level) + brackets[1]


def dumps_json(value: Problem | Sequence[Problem], indent: int | None = 1) -> str:
    """JSON text of a ``(system, action)`` pair (or a bare system), or of a list of them.

    ``indent=None`` gives one line; otherwise objects are indented and numeric
    arrays kept on one line each.
    """
    data = _problems_to_value(value)
    text = json.dumps(data, allow_nan=False) if indent is None else _pretty(data, indent)
    return text + "\n"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_atomically(path: str | os.PathLike[str], write: Callable[[IO[bytes]], None]) -> None:
    """Write via a temporary file in the same folder and rename: all or nothing."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=".jaxscore-", suffix=".tmp")
    try:
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        with os.fdopen(handle, "wb") as file:
            write(file)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise


def save_json(path: str | os.PathLike[str], value: Problem | Sequence[Problem], indent: int | None = 1) -> None:
    """Write what :func:`load_json` reads (a pair, or a list of pairs); nothing on error."""
    text = dumps_json(value, indent)  # before opening anything: errors leave no file
    _write_atomically(path, lambda file: file.write(text.encode("utf-8")))


# --------------------------------------------------------------------------- NPZ


def _stack_batch(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def save_npz(path: str | os.PathLike[str], system: ContactSystem, action: Action | None = None) -> None:
    """Write a batch of systems of one shape (leaves stacked on axis 0) as NPZ.

    An unbatched system (``jacobian`` of shape ``(l, d, n)``) is written as a batch
    of one. The key layout is in the module docstring. Nothing is written on error.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore, tempfile, os
      >>> from jaxscore import io
      >>> pairs = [jaxscore.builders.planar_block(alpha=a, p_x=0.0) for a in (0.0, 0.1)]
      >>> system, action = jax.tree.map(lambda *x: jnp.stack(x), *pairs)
      >>> path = os.path.join(tempfile.mkdtemp(), "two.npz")
      >>> io.save_npz(path, system, action)
      >>> io.load_npz(path)[0].jacobian.shape
      (2, 3, 2, 5)
    """
    system, action = _stack_batch(system), None if action is None else _stack_batch(action)
    if system.jacobian.ndim == 3:
        system = jax.tree.map(lambda leaf: leaf[None], system)
        action = None if action is None else jax.tree.map(lambda leaf: leaf[None], action)
    _validate.validate_system(system, "systems")
    arrays = {field: getattr(system, field) for field in NPZ_SYSTEM_KEYS if field != "n_actuated"}
    arrays["n_actuated"] = np.asarray(system.n_actuated, np.int64)
    if action is not None:
        _validate.validate_action(system, action, "actions")
        arrays.update({field: getattr(action, field) for field in NPZ_ACTION_KEYS})
    _write_atomically(path, lambda file: np.savez(file, **arrays))


def _npz_float(arrays: dict[str, np.ndarray], key: str, source: str) -> np.ndarray:
    array = arrays[key]
    if array.dtype == np.bool_ or not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f"{source}: {key}: expected a float array, got dtype {array.dtype}")
    return array.astype(np.float64)


def read_npz(path: str | os.PathLike[str]) -> tuple[ContactSystem, Action | None]:
    """Read and validate an NPZ batch; float64/bool numpy leaves (see :func:`load_npz`)."""
    source = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as file:
            arrays = {key: file[key] for key in file.files}
    except (zipfile.BadZipFile, EOFError, ValueError) as error:
        raise ValueError(f"{source}: not a readable .npz file ({error})") from None
    for key in NPZ_SYSTEM_KEYS:
        if key not in arrays:
            raise ValueError(f"{source}: missing key {key!r} (an .npz batch needs {', '.join(NPZ_SYSTEM_KEYS)})")
    present = [key for key in NPZ_ACTION_KEYS if key in arrays]
    if present and len(present) != len(NPZ_ACTION_KEYS):
        missing = [key for key in NPZ_ACTION_KEYS if key not in arrays]
        raise ValueError(f"{source}: missing key {missing[0]!r} (C, b_C, D, b_D come together)")
    for key in arrays:
        if key not in NPZ_SYSTEM_KEYS + NPZ_ACTION_KEYS:
            raise ValueError(f"{source}: unknown key {key!r} (expected {', '.join(NPZ_SYSTEM_KEYS + NPZ_ACTION_KEYS)})")
    n_actuated = arrays["n_actuated"]
    if n_actuated.shape != () or not np.issubdtype(n_actuated.dtype, np.integer):
        raise ValueError(f"{source}: n_actuated: expected an integer scalar, got dtype {n_actuated.dtype} shape {n_actuated.shape}")
    jacobian = _npz_float(arrays, "jacobian", source)
    if jacobian.ndim != 4:
        raise ValueError(f"{source}: jacobian: expected shape (B, l, d, n), got {jacobian.shape}")
    system = ContactSystem(
        jacobian=jacobian,
        sliding=arrays["sliding"],
        mu=_npz_float(arrays, "mu", source),
        slide_direction=_npz_float(arrays, "slide_direction", source),
        external_force=_npz_float(arrays, "external_force", source),
        active=arrays["active"],
        n_actuated=int(n_actuated),
    )
    _validate.validate_system(system, "systems")
    action = None
    if present:
        action = Action(**{key: _npz_float(arrays, key, source) for key in NPZ_ACTION_KEYS})
        _validate.validate_action(system, action, "actions")
    return system, action


def load_npz(path: str | os.PathLike[str], dtype: Any = None) -> Problem:
    """Read an NPZ batch written by :func:`save_npz` (or by hand, same keys).

    Returns:
      ``(system, action)`` with leaves stacked on axis 0 (``action`` is ``None``
      if the file has no ``C``/``b_C``/``D``/``b_D``), ready for ``jax.vmap``.

    Raises:
      ValueError: naming the key and, for values, the system: ``systems[3].mu[1]: ...``.
    """
    return _to_jax(read_npz(path), dtype)

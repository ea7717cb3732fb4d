"""Eager input validation with errors that name the field and the expected shape.

:func:`validate_system` and :func:`validate_action` check concrete arrays (numpy,
outside ``jit``) and raise ``ValueError`` with messages such as::

    system.mu[1]: expected >= 0, got -0.5
    systems[3].jacobian: expected shape (4, 3, 2, 5) (B, l, d, n) ..., got (4, 3, 3, 5)

Both accept a single instance or a batch (leaves stacked along leading axes, as
``jax.vmap`` takes them); batch indices appear right after the name. The JSON
reader (:mod:`jaxscore.io`) runs the same value checks with JSON paths instead
(``systems[3].contacts[1].mu``), through the ``names`` argument of the private
``check_*`` functions.

The checks (issue #2 item 6): shapes and dtypes, ``d`` in {2, 3}, ``0 <= n_a <= n``,
finite numbers, ``mu >= 0``, unit slide directions on active sliding contacts,
``C``/``D`` zero on unactuated columns, and ``n_av + n_af = n_a``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

from ._types import Action, ContactSystem

Names = Callable[[str, tuple[int, ...], tuple[int, ...]], str]
"""``names(field, batch_index, index) -> str``: how an error names an array entry."""

CONTACT_FIELDS = ("jacobian", "sliding", "mu", "slide_direction", "active")
"""System fields whose first per-instance axis is the contact index."""

ACTION_FIELDS = ("C", "b_C", "D", "b_D")


def unit_tolerance(dtype: Any) -> float:
    """How far ``|slide_direction|`` may be from 1: ``max(1e-6, 64 eps)``.

    Loose enough for directions computed in float32, tight enough to catch a
    hand-typed ``[0.7, 0.7]``.
    """
    return max(1e-6, 64.0 * float(np.finfo(dtype).eps))


def array_names(prefix: str) -> Names:
    """Names like ``system.mu[1]`` / ``systems[3].C[0, 2]`` (array layout)."""

    def names(field: str, batch: tuple[int, ...], index: tuple[int, ...]) -> str:
        batch_part = "".join(f"[{i}]" for i in batch)
        index_part = f"[{', '.join(str(i) for i in index)}]" if index else ""
        return f"{prefix}{batch_part}.{field}{index_part}"

    return names


def json_names(prefix: str, action_prefix: str | None = None) -> Names:
    """Names like ``systems[3].contacts[1].mu`` / ``systems[3].action.C[0][2]`` (JSON layout).

    ``action_prefix`` (default ``prefix + ".action"``) names the action object.
    """
    json_field = {"sliding": "mode"}
    action_prefix = f"{prefix}.action" if action_prefix is None else action_prefix

    def names(field: str, batch: tuple[int, ...], index: tuple[int, ...]) -> str:
        del batch  # JSON systems are checked one at a time, the prefix says which
        name = json_field.get(field, field)
        if field in CONTACT_FIELDS and index:
            rest = "".join(f"[{i}]" for i in index[1:])
            return f"{prefix}.contacts[{index[0]}].{name}{rest}"
        where = "".join(f"[{i}]" for i in index)
        if field in ACTION_FIELDS:
            return f"{action_prefix}.{name}{where}"
        return f"{prefix}.{name}{where}"

    return names


def concrete(value: Any, field: str) -> np.ndarray:
    """``value`` as a numpy array; a clear error for tracers (validation is eager)."""
    if isinstance(value, jax.core.Tracer):
        raise TypeError(f"{field}: validation needs concrete arrays; call it outside jit/vmap/grad")
    return np.asarray(value)


def _shape_text(shape: Sequence[int]) -> str:
    return "(" + ", ".join(str(int(s)) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _symbols_text(symbols: Sequence[str]) -> str:
    return "(" + ", ".join(symbols) + ("," if len(symbols) == 1 else "") + ")"


def check_shape(array: np.ndarray, expected: tuple[int, ...], symbols: Sequence[str], name: str) -> None:
    """Raise ``name: expected shape (2, 5) (d, n), got (3, 5)`` unless shapes match."""
    if tuple(array.shape) != tuple(expected):
        raise ValueError(
            f"{name}: expected shape {_shape_text(expected)} {_symbols_text(symbols)}, got {_shape_text(array.shape)}"
        )


def _raise_first(bad: np.ndarray, batch_ndim: int, field: str, names: Names, describe: Callable[[tuple[int, ...]], str]) -> None:
    """If any entry of ``bad`` is set, raise naming the first one (row-major order)."""
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{names(field, where[:batch_ndim], where[batch_ndim:])}: {describe(where)}")


def _check_finite(array: np.ndarray, batch_ndim: int, field: str, names: Names) -> None:
    _raise_first(~np.isfinite(array), batch_ndim, field, names, lambda where: f"expected a finite number, got {array[where]!s}")


def check_system_values(
    jacobian: np.ndarray,
    sliding: np.ndarray,
    mu: np.ndarray,
    slide_direction: np.ndarray,
    external_force: np.ndarray,
    active: np.ndarray,
    n_actuated: Any,
    names: Names,
    system_name: str,
) -> None:
    """Value checks on shape-checked system arrays with ``batch_ndim`` leading axes."""
    batch_ndim = jacobian.ndim - 3
    n = jacobian.shape[-1]
    if isinstance(n_actuated, (bool, np.bool_)) or not isinstance(n_actuated, (int, np.integer)):
        raise ValueError(f"{system_name}.n_actuated: expected an integer, got {n_actuated!r}")
    if not 0 <= int(n_actuated) <= n:
        raise ValueError(f"{system_name}.n_actuated: expected 0 <= n_actuated <= n = {n}, got {int(n_actuated)}")
    for field, array in (("jacobian", jacobian), ("mu", mu), ("slide_direction", slide_direction), ("external_force", external_force)):
        _check_finite(array, batch_ndim, field, names)
    _raise_first(mu < 0, batch_ndim, "mu", names, lambda where: f"expected >= 0, got {mu[where]!s}")
    # Only active sliding contacts use their direction (eq. 7); sticking ones may hold anything finite.
    norm = np.linalg.norm(slide_direction, axis=-1)
    tolerance = unit_tolerance(slide_direction.dtype)
    non_unit = np.logical_and(np.logical_and(sliding, active), np.abs(norm - 1.0) > tolerance)
    _raise_first(
        non_unit,
        batch_ndim,
        "slide_direction",
        names,
        lambda where: f"expected a unit vector (norm 1 within {tolerance:.0e}), got norm {norm[where]:.6g}",
    )


def check_action_values(
    C: np.ndarray, b_C: np.ndarray, D: np.ndarray, b_D: np.ndarray, n_actuated: int, names: Names, action_name: str
) -> None:
    """Value checks on shape-checked action arrays (same leading axes as the system)."""
    batch_ndim = C.ndim - 2
    n = C.shape[-1]
    n_unactuated = n - n_actuated
    for field, array in (("C", C), ("b_C", b_C), ("D", D), ("b_D", b_D)):
        _check_finite(array, batch_ndim, field, names)
    n_av, n_af = C.shape[-2], D.shape[-2]
    if n_av + n_af != n_actuated:
        raise ValueError(
            f"{action_name}: expected n_av + n_af = n_a = {n_actuated} rows of C and D together, got {n_av} + {n_af} = {n_av + n_af}"
        )
    for field, matrix in (("C", C), ("D", D)):
        touching = np.zeros(matrix.shape, bool)
        touching[..., :n_unactuated] = matrix[..., :n_unactuated] != 0
        _raise_first(
            touching,
            batch_ndim,
            field,
            names,
            lambda where, matrix=matrix: (
                f"acts on unactuated coordinate {where[-1]} (the first n - n_a = {n_unactuated} columns must be 0), "
                f"got {matrix[where]!s}"
            ),
        )


def _system_arrays(system: ContactSystem, name: str) -> dict[str, np.ndarray]:
    return {field: concrete(getattr(system, field), f"{name}.{field}") for field in CONTACT_FIELDS + ("external_force",)}


def validate_system(system: ContactSystem, name: str = "system") -> None:
    """Check a :class:`~jaxscore.ContactSystem` (single or batched) on concrete arrays.

    Args:
      system: the system; leaves may carry leading batch axes (``jacobian``
        ``(*B, l, d, n)``, the others matching).
      name: what errors call it (``"system"`` gives ``system.mu[1]: ...``).

    Raises:
      ValueError: naming the first bad field (and entry) and what was expected.
      TypeError: for traced arrays (call it outside ``jit``).

    Examples:
      >>> import jaxscore
      >>> from jaxscore._validate import validate_system
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> validate_system(system)
      >>> import dataclasses, jax.numpy as jnp
      >>> bad = dataclasses.replace(system, mu=jnp.array([0.3, -0.3, 0.8]))
      >>> validate_system(bad)
      Traceback (most recent call last):
      ...
      ValueError: system.mu[1]: expected >= 0, got -0.3
    """
    arrays = _system_arrays(system, name)
    jacobian = arrays["jacobian"]
    if jacobian.ndim < 3:
        raise ValueError(
            f"{name}.jacobian: expected shape (l, d, n) (with optional leading batch axes), got {_shape_text(jacobian.shape)}"
        )
    if not np.issubdtype(jacobian.dtype, np.floating):
        raise ValueError(f"{name}.jacobian: expected a floating dtype, got {jacobian.dtype}")
    batch = tuple(jacobian.shape[:-3])
    batch_symbols = tuple(f"B{i}" for i in range(len(batch))) if len(batch) > 1 else ("B",) * len(batch)
    l, d, n = jacobian.shape[-3:]
    if d not in (2, 3):
        raise ValueError(
            f"{name}.jacobian: expected d = 2 (planar) or 3 (spatial) rows per contact, shape (l, d, n), "
            f"got {_shape_text(jacobian.shape)}"
        )
    expected = {
        "sliding": ((l,), ("l",), np.bool_),
        "mu": ((l,), ("l",), jacobian.dtype),
        "slide_direction": ((l, d - 1), ("l", "d-1"), jacobian.dtype),
        "external_force": ((n,), ("n",), jacobian.dtype),
        "active": ((l,), ("l",), np.bool_),
    }
    for field, (shape, symbols, dtype) in expected.items():
        array = arrays[field]
        check_shape(array, batch + shape, batch_symbols + symbols, f"{name}.{field}")
        if array.dtype != dtype:
            raise ValueError(f"{name}.{field}: expected dtype {np.dtype(dtype).name}, got {array.dtype}")
    check_system_values(
        jacobian,
        arrays["sliding"],
        arrays["mu"],
        arrays["slide_direction"],
        arrays["external_force"],
        arrays["active"],
        system.n_actuated,
        array_names(name),
        name,
    )


def validate_action(system: ContactSystem, action: Action, name: str = "action") -> None:
    """Check an :class:`~jaxscore.Action` against its (already valid) system.

    Args:
      system: the system the action is for (single or batched).
      action: the action, with the same leading batch axes as ``system``.
      name: what errors call it.

    Raises:
      ValueError: wrong shapes or dtypes, non-finite entries, ``C``/``D`` acting on
        unactuated coordinates, or ``n_av + n_af != n_a``.

    Examples:
      >>> import jaxscore
      >>> from jaxscore._validate import validate_action
      >>> system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> validate_action(system, action)
      >>> import dataclasses
      >>> validate_action(system, dataclasses.replace(action, C=action.C.at[0, 0].set(1.0)))
      Traceback (most recent call last):
      ...
      ValueError: action.C[0, 0]: acts on unactuated coordinate 0 (the first n - n_a = 3 columns must be 0), got 1.0
    """
    jacobian = concrete(system.jacobian, "system.jacobian")
    batch = tuple(jacobian.shape[:-3])
    batch_symbols = tuple(f"B{i}" for i in range(len(batch))) if len(batch) > 1 else ("B",) * len(batch)
    n = jacobian.shape[-1]
    arrays = {field: concrete(getattr(action, field), f"{name}.{field}") for field in ACTION_FIELDS}
    for matrix_field, vector_field, rows in (("C", "b_C", "n_av"), ("D", "b_D", "n_af")):
        matrix, vector = arrays[matrix_field], arrays[vector_field]
        if matrix.ndim != len(batch) + 2:
            raise ValueError(
                f"{name}.{matrix_field}: expected shape {_symbols_text(batch_symbols + (rows, 'n'))} with n = {n}, "
                f"got {_shape_text(matrix.shape)}"
            )
        count = matrix.shape[-2]
        check_shape(matrix, batch + (count, n), batch_symbols + (rows, "n"), f"{name}.{matrix_field}")
        check_shape(vector, batch + (count,), batch_symbols + (rows,), f"{name}.{vector_field}")
    for field, array in arrays.items():
        if array.dtype != jacobian.dtype:
            raise ValueError(
                f"{name}.{field}: expected dtype {jacobian.dtype.name} (that of system.jacobian), got {array.dtype}"
            )
    check_action_values(arrays["C"], arrays["b_C"], arrays["D"], arrays["b_D"], system.n_actuated, array_names(name), name)

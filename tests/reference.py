"""Independent numpy/scipy reference for the Hou & Mason (IROS 2019) scores.

Written straight from the paper's equations, one system at a time, with plain
Python loops, ``np.linalg.pinv``, ``scipy.linalg.orth`` and
``scipy.linalg.null_space``. It deliberately shares no code with ``jaxscore``
(it must not import it) and uses the opposite representation choices where the
core uses tricks: ``N`` is built by *selecting* rows (eq. 3) instead of zeroing
them, ``Row(N)`` is an explicit orthonormal basis instead of a projector, and
``Null(Lambda_bar)`` an explicit basis from ``null_space``.

Inputs are duck-typed: any objects with the fields of ``jaxscore.ContactSystem``
(``jacobian (l, d, n)``, ``sliding (l,)``, ``mu (l,)``, ``slide_direction
(l, d-1)``, ``external_force (n,)``, ``active (l,)``, ``n_actuated``) and
``jaxscore.Action`` (``C (n_av, n)``, ``b_C``, ``D (n_af, n)``, ``b_D``), e.g.
``tests/random_systems.py``'s numpy dataclasses or jaxscore's (converted with
``np.asarray``). Everything is computed in float64.

Rank decisions use the core's documented relative tolerance,
``10 * max(rows, cols) * eps``, of the matrix at hand, so that rank decisions
agree on any system whose singular values are not within a few orders of
magnitude of that tolerance.

Conventions not fixed by the paper, taken from the core's documentation:

* ``S_crash`` is the ``m``-th singular value of the ``m x n`` stack, ``m = n_av +
  rank N``, and 0 when ``m > n`` (more independent constraints than
  coordinates) or ``m = 0`` (nothing constrained).
* ``S_slide`` takes its lowest value ``1/sqrt(1+mu^2) - 1`` when
  ``|v*| <= sqrt(eps) * |M_i|_F * |Lambda_bar^+ b_Lambda_bar|`` (the command
  imposes no local velocity).
* Masked entries (inactive contacts, the wrong mode) hold 0.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg

EPS = float(np.finfo(np.float64).eps)


def rank_rtol(rows: int, cols: int) -> float:
    """The core's relative rank tolerance for a ``rows x cols`` float64 matrix."""
    return 10.0 * max(rows, cols, 1) * EPS


def pinv(a: np.ndarray) -> np.ndarray:
    """Pseudo-inverse with the shared tolerance (``(n, 0)`` for an empty ``a``)."""
    rows, cols = a.shape
    if rows == 0 or cols == 0:
        return np.zeros((cols, rows))
    return np.linalg.pinv(a, rtol=rank_rtol(rows, cols))


def row_basis(a: np.ndarray) -> np.ndarray:
    """``Row(A)``: orthonormal rows spanning the row space of ``a`` (eq. 16)."""
    rows, cols = a.shape
    if rows == 0:
        return np.zeros((0, cols))
    return scipy.linalg.orth(a.T, rcond=rank_rtol(rows, cols)).T


def null_basis(a: np.ndarray, n: int) -> np.ndarray:
    """``Null(A)``: orthonormal columns spanning the null space of ``a`` (``n`` columns of ``a``)."""
    if a.shape[0] == 0:
        return np.eye(n)
    return scipy.linalg.null_space(a, rcond=rank_rtol(*a.shape))


def _as_numpy(system, action):
    s = {
        "jacobian": np.asarray(system.jacobian, np.float64),
        "sliding": np.asarray(system.sliding, bool),
        "mu": np.asarray(system.mu, np.float64),
        "slide_direction": np.asarray(system.slide_direction, np.float64),
        "external_force": np.asarray(system.external_force, np.float64),
        "active": np.asarray(system.active, bool),
        "n_actuated": int(system.n_actuated),
    }
    a = {
        "C": np.asarray(action.C, np.float64).reshape(-1, s["jacobian"].shape[-1]),
        "b_C": np.asarray(action.b_C, np.float64).reshape(-1),
        "D": np.asarray(action.D, np.float64).reshape(-1, s["jacobian"].shape[-1]),
        "b_D": np.asarray(action.b_D, np.float64).reshape(-1),
    }
    return s, a


def natural_constraint_rows(s: dict, exclude: int | None = None) -> np.ndarray:
    """``N`` of eqs. (3)-(4) by explicit row selection: all rows ``M_i`` of each
    active sticking contact, the normal row ``J_n`` of each active sliding one.
    ``exclude`` drops one contact (``N_bar^(i)`` of Sec. IV-D)."""
    n = s["jacobian"].shape[-1]
    rows = []
    for i in range(s["jacobian"].shape[0]):
        if not s["active"][i] or i == exclude:
            continue
        if s["sliding"][i]:
            rows.append(s["jacobian"][i, :1])  # J_n^(i) Omega
        else:
            rows.append(s["jacobian"][i])  # M^(i)
    return np.concatenate(rows, axis=0) if rows else np.zeros((0, n))


@dataclasses.dataclass
class ReferenceNominal:
    velocity: np.ndarray  # (n,)
    force: np.ndarray  # (n,) = [0; f_a]
    contact_force: np.ndarray  # (l, d); zero rows for inactive contacts
    residual: float


@dataclasses.dataclass
class ReferenceScores:
    crash: float
    engage: np.ndarray  # (l,)
    stick: np.ndarray  # (l,)
    slide: np.ndarray  # (l,)
    engage_mask: np.ndarray  # (l,) bool
    stick_mask: np.ndarray
    slide_mask: np.ndarray


def nominal_velocity(s: dict, a: dict) -> np.ndarray:
    """``v = Lambda^+ b_Lambda``, ``Lambda = [C; N]``, ``b_Lambda = [b_C; 0]`` (eq. 11)."""
    natural = natural_constraint_rows(s)
    stacked = np.concatenate([a["C"], natural], axis=0)
    rhs = np.concatenate([a["b_C"], np.zeros(natural.shape[0])])
    return pinv(stacked) @ rhs


def force_equalities(s: dict, a: dict) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The stacked force equalities ``A x = b`` and the active contacts, in column order.

    Unknowns ``x = [lambda_i for active contacts i (d each); f_a (n_a)]``.
    Equations: Newton (eq. 8) ``sum_i M_i^T lambda_i + [0; f_a] + F = 0``; force
    control (eq. 10) ``D f = b_D`` (``f = [0; f_a]``); sliding friction (eq. 7)
    ``lambda_t^(i) = -mu_i lambda_n^(i) s_i`` for active sliding contacts.
    "We only pick a unique one by minimizing the magnitude of f and lambda" (Sec. IV).
    """
    jac = s["jacobian"]
    l, d, n = jac.shape
    n_a = s["n_actuated"]
    n_u = n - n_a
    active = [i for i in range(l) if s["active"][i]]
    n_x = len(active) * d + n_a
    col = {i: k * d for k, i in enumerate(active)}  # first column of lambda_i in x
    f_col = len(active) * d

    equations, rhs = [], []
    # Newton, one row per generalized coordinate j.
    for j in range(n):
        row = np.zeros(n_x)
        for i in active:
            row[col[i] : col[i] + d] = jac[i, :, j]  # (M_i^T lambda_i)_j
        if j >= n_u:
            row[f_col + j - n_u] = 1.0
        equations.append(row)
        rhs.append(-s["external_force"][j])
    # Force control: D f = D[:, n_u:] f_a.
    for k in range(a["D"].shape[0]):
        row = np.zeros(n_x)
        row[f_col:] = a["D"][k, n_u:]
        equations.append(row)
        rhs.append(a["b_D"][k])
    # Sliding friction.
    for i in active:
        if not s["sliding"][i]:
            continue
        for t in range(d - 1):
            row = np.zeros(n_x)
            row[col[i] + 1 + t] = 1.0
            row[col[i]] = s["mu"][i] * s["slide_direction"][i, t]
            equations.append(row)
            rhs.append(0.0)

    return np.array(equations).reshape(-1, n_x), np.array(rhs), active


def nominal_forces(s: dict, a: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-norm ``(lambda, f, residual)`` of :func:`force_equalities`: ``x = A^+ b``."""
    l, d, n = s["jacobian"].shape
    n_u = n - s["n_actuated"]
    matrix, rhs, active = force_equalities(s, a)
    col = {i: k * d for k, i in enumerate(active)}
    f_col = len(active) * d
    x = pinv(matrix) @ rhs
    residual = float(np.linalg.norm(matrix @ x - rhs))
    contact_force = np.zeros((l, d))
    for i in active:
        contact_force[i] = x[col[i] : col[i] + d]
    force = np.concatenate([np.zeros(n_u), x[f_col:]])
    return contact_force, force, residual


def nominal(system, action) -> ReferenceNominal:
    """Nominal velocity, robot force, contact forces and residual (Sec. IV intro)."""
    s, a = _as_numpy(system, action)
    contact_force, force, residual = nominal_forces(s, a)
    return ReferenceNominal(nominal_velocity(s, a), force, contact_force, residual)


def crash_score(s: dict, a: dict) -> float:
    """``S_crash = sigma_min([C; Row(N)])`` (eq. 18)."""
    n = s["jacobian"].shape[-1]
    row_n = row_basis(natural_constraint_rows(s))
    stacked = np.concatenate([a["C"], row_n], axis=0)  # m x n
    m = stacked.shape[0]
    if m == 0 or m > n:
        return 0.0
    return float(np.linalg.svd(stacked, compute_uv=False)[m - 1])


def local_velocity_command(s: dict, a: dict, i: int) -> tuple[np.ndarray, float]:
    """``v_L^(i)*`` (eq. 28) and the scale ``|M_i|_F |Lambda_bar^+ b_Lambda_bar|``."""
    n = s["jacobian"].shape[-1]
    others = natural_constraint_rows(s, exclude=i)
    lam_bar = np.concatenate([a["C"], others], axis=0)  # Lambda_bar
    b_bar = np.concatenate([a["b_C"], np.zeros(others.shape[0])])
    particular = pinv(lam_bar) @ b_bar  # Lambda_bar^+ b_Lambda_bar (eq. 26)
    m_i = s["jacobian"][i]
    k = m_i @ null_basis(lam_bar, n)  # K = M_i Null(Lambda_bar) (eq. 27)
    commanded = m_i @ particular
    # K K^+ as the projector onto K's column space (eq. 28). K's rank is judged
    # against |M_i|_2, the largest K can be (Null has orthonormal columns), not
    # against K's own largest singular value: when M_i's rows lie in Row(Lambda_bar)
    # the computed K is rounding noise, which a relative cut-off would invert.
    basis = k_column_basis(k, m_i, rank_rtol(*lam_bar.shape))
    local = commanded - basis @ (basis.T @ commanded)  # eq. (28)
    scale = float(np.linalg.norm(m_i) * np.linalg.norm(particular))
    return local, scale


def k_column_basis(k: np.ndarray, m_i: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis of the column space of ``K = M_i Null(Lambda_bar)``, with
    singular values below ``rtol * |M_i|_2`` counted as zero.

    ``rtol`` is ``Lambda_bar``'s tolerance: the rounding error in ``K`` is that of
    the computed ``Null(Lambda_bar)`` (relative size ~ ``n eps``) times ``|M_i|``."""
    if k.shape[1] == 0:
        return np.zeros((k.shape[0], 0))
    u, sv, _ = np.linalg.svd(k, full_matrices=False)
    cutoff = rtol * np.linalg.norm(m_i, 2)
    return u[:, sv > cutoff]


def slide_score_one(s: dict, a: dict, i: int) -> float:
    """``psi^(i) = cos(arctan mu) - |z^T v*| / |v*|`` (eq. 33)."""
    local, scale = local_velocity_command(s, a, i)
    cos_cone = float(np.cos(np.arctan(s["mu"][i])))  # = 1/sqrt(1+mu^2)
    magnitude = float(np.linalg.norm(local))
    if magnitude <= np.sqrt(EPS) * scale:
        return cos_cone - 1.0  # nothing imposed: lowest value (core's rule)
    return cos_cone - abs(float(local[0])) / magnitude


def scores(system, action) -> ReferenceScores:
    """The four scores (eqs. 18, 19, 20, 33), masked as the core masks them."""
    s, a = _as_numpy(system, action)
    l = s["jacobian"].shape[0]
    contact_force, _, _ = nominal_forces(s, a)
    engage = np.zeros(l)
    stick = np.zeros(l)
    slide = np.zeros(l)
    engage_mask = s["active"].copy()
    stick_mask = s["active"] & ~s["sliding"]
    slide_mask = s["active"] & s["sliding"]
    for i in range(l):
        if not s["active"][i]:
            continue
        lam_n = contact_force[i, 0]
        engage[i] = lam_n  # eq. (19)
        mu = s["mu"][i]
        if s["sliding"][i]:
            slide[i] = slide_score_one(s, a, i)
        else:
            # eq. (20): (mu z^T lambda - |z x lambda|) cos(arctan mu)
            stick[i] = (mu * lam_n - np.linalg.norm(contact_force[i, 1:])) * np.cos(np.arctan(mu))
    return ReferenceScores(
        crash=crash_score(s, a),
        engage=engage,
        stick=stick,
        slide=slide,
        engage_mask=engage_mask,
        stick_mask=stick_mask,
        slide_mask=slide_mask,
    )


def crash_stack(system, action) -> np.ndarray:
    """The ``m x n`` matrix ``[C; Row(N)]`` whose ``sigma_min`` is ``S_crash``."""
    s, a = _as_numpy(system, action)
    return np.concatenate([a["C"], row_basis(natural_constraint_rows(s))], axis=0)


def rank_margins(system, action) -> tuple[float, float]:
    """How clear every rank decision of the reference is, for one system.

    Over every matrix whose rank the scores depend on (``N``, ``Lambda``,
    ``[C; Row(N)]``, the force equalities, each ``Lambda_bar`` and each ``K``),
    with ``tol`` its cut-off and ``s_k`` its singular values relative to the size
    they are judged against, returns ``(kept, dropped)``: the smallest ``s_k / tol``
    over the values counted as nonzero and the smallest ``tol / s_k`` over those
    counted as zero (``inf`` when there are none). ``kept = 1e3`` means every
    nonzero singular value is at least 1000 times its cut-off, so a different
    cut-off or rounding makes the same decisions; exact redundancies (face
    contacts, duplicates) give rounding-level ``s_k``, usually with ``dropped``
    between 10 and 1e3. Test generators use them to reject near-ambiguous systems.
    """
    s, a = _as_numpy(system, action)
    n = s["jacobian"].shape[-1]
    natural = natural_constraint_rows(s)
    matrices = [natural, force_equalities(s, a)[0], np.concatenate([a["C"], natural], axis=0), crash_stack(system, action)]
    matrices = [(mat, None, rank_rtol(*mat.shape)) for mat in matrices]
    for i in range(s["jacobian"].shape[0]):
        if s["active"][i] and s["sliding"][i]:
            others = natural_constraint_rows(s, exclude=i)
            lam_bar = np.concatenate([a["C"], others], axis=0)
            matrices.append((lam_bar, None, rank_rtol(*lam_bar.shape)))
            # K is judged against |M_i|_2 with Lambda_bar's tolerance, as in k_column_basis.
            k = s["jacobian"][i] @ null_basis(lam_bar, n)
            matrices.append((k, np.linalg.norm(s["jacobian"][i], 2), rank_rtol(*lam_bar.shape)))
    kept = dropped = np.inf
    for mat, size, tol in matrices:
        if 0 in mat.shape:
            continue
        sv = np.linalg.svd(mat, compute_uv=False)
        size = sv[0] if size is None else size
        if size == 0:
            continue
        rel = sv / size
        if np.any(rel > tol):
            kept = min(kept, float(np.min(rel[rel > tol]) / tol))
        if np.any(rel <= tol):
            dropped = min(dropped, float(tol / max(np.max(rel[rel <= tol]), 1e-300)))
    return kept, dropped


# Reject the rare systems with a near-ambiguous rank decision (a genuine singular value
# within 1000x of its cut-off, or a rounding-level one within 3x): there two correct
# implementations may legitimately disagree. About 1% of physical systems.
KEPT_MARGIN, DROPPED_MARGIN = 1e3, 3.0


def clear_rank_decisions(system, action) -> bool:
    """Every rank decision clears :func:`rank_margins` by ``KEPT_MARGIN`` / ``DROPPED_MARGIN``."""
    kept, dropped = rank_margins(system, action)
    return kept >= KEPT_MARGIN and dropped >= DROPPED_MARGIN

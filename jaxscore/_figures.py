"""Figures of the example sweeps (matplotlib, Agg backend: files only, no display).

One function per kind of figure; each takes a :class:`jaxscore.sweeps.Table` and
returns a matplotlib ``Figure`` (the caller saves it as PNG and SVG).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; must precede pyplot

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap, TwoSlopeNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .sweeps import KINDS, Table, worst  # noqa: E402

SYMBOL = {"crash": "$S_{crash}$", "engage": "$S_{engage}$", "stick": "$S_{stick}$", "slide": "$S_{slide}$"}
UNITS = {"crash": "", "engage": "N", "stick": "N", "slide": ""}
AXIS_LABEL = {
    "alpha_deg": r"velocity angle $\alpha$ (deg)",
    "p_x_m": r"finger position $p_x$ (m)",
    "theta_deg": r"lever angle $\theta$ (deg)",
    "phi_deg": r"tilt angle $\phi$ (deg)",
}


def _line(ax, x, y, label, **kwargs):
    ax.plot(x, y, label=label, **kwargs)


def _robust_limits(ax, values):
    """y limits from the 5th-95th percentiles (and 0), padded: near singular
    configurations forces spike by orders of magnitude and would flatten the rest."""
    low, high = np.percentile(values, [5, 95])
    low, high = min(low, 0.0), max(high, 0.0)
    span = max(high - low, 1e-9)
    # Only clip real spikes (the full range 5x the central one), never a smooth curve.
    if values.max() - values.min() > 5.0 * span:
        ax.set_ylim(low - 0.25 * span, high + 0.25 * span)


def _zero_line(ax):
    ax.axhline(0.0, color="black", linewidth=0.8, zorder=0)


def _shade_infeasible(ax, x, table: Table):
    feasible = table.extra.get("force_feasible")
    if feasible is None or np.all(feasible):
        return
    ax.fill_between(x, 0, 1, where=~np.asarray(feasible, bool), transform=ax.get_xaxis_transform(),
                    color="0.85", zorder=-1, label="force QP infeasible")


def line_figure(table: Table, kinds: dict[str, tuple[int, ...]]) -> Figure:
    """Scores against the one swept parameter: ``kinds`` maps a score kind to the
    contacts to draw (``()`` for ``crash``). Dimensionless and force scores get
    their own axes."""
    (param, x), = table.params.items()
    force_kinds = [k for k in kinds if UNITS[k] == "N"]
    unitless = [k for k in kinds if UNITS[k] == ""]
    panels = [p for p in (unitless, force_kinds) if p]
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 3.2 * len(panels)), sharex=True, squeeze=False)
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        drawn = []
        for kind in panel:
            values = np.asarray(getattr(table.scores, kind))
            if kind == "crash":
                _line(ax, x, values, SYMBOL[kind])
                drawn.append(values)
                continue
            for i in kinds[kind]:
                _line(ax, x, values[:, i], f"{SYMBOL[kind]} {table.contacts[i]}")
                drawn.append(values[:, i])
        _robust_limits(ax, np.concatenate(drawn))
        _zero_line(ax)
        _shade_infeasible(ax, x, table)
        unit = UNITS[panel[0]]
        ax.set_ylabel(f"score ({unit})" if unit else "score (dimensionless)")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(AXIS_LABEL.get(param, param))
    axes[0, 0].set_title(table.title, fontsize=10)
    fig.tight_layout()
    return fig


def grid_figure(table: Table) -> Figure:
    """Two heat maps over the 2-D grid: the smallest score per point (diverging, 0 at
    white), and which kind of score it is; the contour encloses where every score is
    positive."""
    import jax
    import jax.numpy as jnp

    (p0, x0), (p1, x1) = table.params.items()
    w = worst(jax.tree_util.tree_map(jnp.asarray, table.scores))
    value, kind = np.asarray(w.value), np.asarray(w.kind)
    extent = [x1[0], x1[-1], x0[0], x0[-1]]
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8))
    # Colour limits from the 2nd/98th percentiles: near singular configurations the
    # forces (and so the scores) blow up and would wash out everything else.
    low = min(float(np.percentile(value, 2)), -1e-9)
    high = max(float(np.percentile(value, 98)), 1e-9)
    image = left.imshow(value, origin="lower", aspect="auto", extent=extent, cmap="RdBu",
                        norm=TwoSlopeNorm(vcenter=0.0, vmin=low, vmax=high))
    fig.colorbar(image, ax=left, extend="both", label="smallest score (mixed units: N or dimensionless)")
    left.set_title("smallest score per point", fontsize=10)
    colors = ListedColormap(["tab:red", "tab:orange", "tab:purple", "tab:green"])
    kinds_image = right.imshow(kind, origin="lower", aspect="auto", extent=extent, cmap=colors,
                               norm=BoundaryNorm(np.arange(-0.5, 4.5), 4))
    bar = fig.colorbar(kinds_image, ax=right, ticks=range(4))
    bar.ax.set_yticklabels(KINDS)
    right.set_title("which score is smallest (the failure it names)", fontsize=10)
    positive = (value > 0).astype(float)
    for ax in (left, right):
        if 0 < positive.sum() < positive.size:
            ax.contour(x1, x0, positive, levels=[0.5], colors="black", linewidths=1.5)
        ax.plot([], [], color="black", label="every score > 0 inside")
        ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel(AXIS_LABEL.get(p1, p1))
        ax.set_ylabel(AXIS_LABEL.get(p0, p0))
    fig.suptitle(table.title, fontsize=10)
    fig.tight_layout()
    return fig


def figure_for(table: Table) -> Figure:
    """The figure of one example sweep."""
    every = tuple(range(len(table.contacts)))
    mask = lambda kind: tuple(i for i in every if np.any(np.asarray(getattr(table.scores, f"{kind}_mask"))[..., i]))  # noqa: E731
    if table.name == "grid":
        return grid_figure(table)
    if table.name == "alpha":  # Fig. 8: velocity-related scores
        return line_figure(table, {"crash": (), "slide": mask("slide")})
    if table.name == "px":  # Fig. 9: force-related scores
        return line_figure(table, {"engage": every, "stick": mask("stick")})
    return line_figure(table, {"crash": (), "slide": mask("slide"), "engage": every, "stick": mask("stick")})

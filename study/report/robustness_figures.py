"""Figures of the robustness analyses (:mod:`study.robustness`): sweeps, heat maps, Monte Carlo distributions.

Each function takes a table of :mod:`study.robustness` and returns a
:class:`matplotlib.figure.Figure`; the caller saves it (e.g. with
:func:`study.report.figures.save`) and closes it. The overshoot limit is
marked wherever the overshoot is drawn.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..errors import StudyError
from ..robustness import MEETS, column_name

LABELS = {
    "itae": "ITAE (rad s)", "overshoot_pct": "overshoot (%)", "settling_time_s": "settling time (s)",
    "rise_time_s": "rise time (s)", "iae": "IAE (rad)", "steady_state_error": "steady-state error (rad/s)",
    "backlash_deg": "backlash (deg)", "gain_scale": "gain scale (-)", "inertia_ratio": "inertia ratio Jl/Jm (-)",
    "Jm": "Jm (kg m$^2$)", "Jl": "Jl (kg m$^2$)", "bm": "bm (N m s/rad)", "bl": "bl (N m s/rad)",
    "k": "shaft stiffness k (N m/rad)", "b": "shaft damping b (N m s/rad)", "Td": "delay Td (s)", "Tc": "lag Tc (s)",
}
LIMIT_STYLE = {"color": "tab:red", "ls": "--", "lw": 1.0}


def label(column: str) -> str:
    """Axis label of a column, with its unit."""
    return LABELS.get(column, column)


def _need(df: pd.DataFrame, columns) -> None:
    missing = [c for c in columns if c not in df]
    if missing:
        raise StudyError(f"the table has no column(s) {missing}; pass a table of study.robustness")


def fig_sweep(df: pd.DataFrame, name: str, limit_pct: float, metrics=("overshoot_pct", "itae"),
              limit_at: dict | None = None):
    """One panel per metric against the swept value, one line per gain set; the overshoot limit marked.

    Parameters
    ----------
    df : DataFrame
        A :func:`study.robustness.sweep` table.
    name : str
        The swept parameter (flag spelling or column name).
    limit_pct : float
        The overshoot limit, %, drawn on the overshoot panel.
    metrics : sequence of str
        Columns to draw. Points that diverged (NaN) are left out; linearly
        unstable points are drawn hollow.
    limit_at : dict, optional
        Gain-set name -> the swept value where the limit is lost (e.g. from
        :func:`study.robustness.overshoot_limit_backlash`); drawn as vertical lines
        where finite.
    """
    x = column_name(name)
    _need(df, [x, "gains", "stable", *metrics])
    fig, axes = plt.subplots(len(metrics), 1, sharex=True, figsize=(7, 2.6 * len(metrics)), constrained_layout=True,
                             squeeze=False)
    for ax, metric in zip(axes[:, 0], metrics):
        for i, (gname, d) in enumerate(df.groupby("gains", sort=False)):
            d = d.sort_values(x)
            color = f"C{i % 10}"
            ax.plot(d[x], d[metric], color=color, lw=1.2, label=str(gname))
            ok = d["stable"].to_numpy(bool)
            ax.plot(d[x][ok], d[metric][ok], "o", color=color, ms=3.5)
            ax.plot(d[x][~ok], d[metric][~ok], "o", mfc="none", color=color, ms=4.5)
            where = (limit_at or {}).get(gname)
            if where is not None and math.isfinite(where):
                ax.axvline(where, color=color, lw=0.8, ls=":")
        if metric == "overshoot_pct":
            ax.axhline(limit_pct, **LIMIT_STYLE, label=f"limit {limit_pct:g} %")
        ax.set_ylabel(label(metric))
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel(label(x))
    axes[0, 0].set_title("hollow: linearised loop unstable" + ("; dotted: limit lost" if limit_at else ""), fontsize=9)
    return fig


def fig_heatmap(df: pd.DataFrame, x: str, y: str, metric: str = "overshoot_pct", limit_pct: float | None = None,
                marks: dict | None = None):
    """A metric over two parameters (e.g. :func:`study.robustness.backlash_gain_map`, ``backlash_deg`` x ``gain_scale``).

    Cells that diverged (NaN) are grey, those whose linearised loop is
    unstable (``stable`` false) are marked x; the contour of the overshoot limit is
    drawn when ``limit_pct`` is given (solid: metric's limit when it is the
    overshoot; otherwise the boundary of ``meets_overshoot_limit``). ``marks``:
    name -> (x, y) points to annotate (e.g. the nominal plant or Table 3's gains).
    """
    x, y = column_name(x) if x not in df else x, column_name(y) if y not in df else y
    _need(df, [x, y, metric])
    if df.duplicated([x, y]).any():
        raise StudyError(f"fig_heatmap: more than one row per ({x}, {y}); select one gain set first")
    Z = df.pivot(index=y, columns=x, values=metric).sort_index().sort_index(axis=1)
    xs, ys = Z.columns.to_numpy(float), Z.index.to_numpy(float)
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    ax.set_facecolor("0.8")
    mesh = ax.pcolormesh(xs, ys, np.ma.masked_invalid(Z.to_numpy(float)), shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=label(metric))
    if limit_pct is not None and len(xs) > 1 and len(ys) > 1:
        if metric == "overshoot_pct":
            field, level = Z.to_numpy(float), limit_pct
        else:
            _need(df, [MEETS])
            field = df.pivot(index=y, columns=x, values=MEETS).sort_index().sort_index(axis=1).to_numpy(float)
            level = 0.5
        ax.contour(xs, ys, np.nan_to_num(field, nan=level + 1.0), levels=[level], colors="tab:red", linewidths=1.2)
        ax.plot([], [], color="tab:red", label=f"overshoot limit {limit_pct:g} %")
        ax.legend(loc="upper right", fontsize=8)
    if "stable" in df:
        unstable = df[~df["stable"].astype(bool)]
        ax.plot(unstable[x], unstable[y], "x", color="w", ms=5, mew=1.0, ls="none")
    for mname, (mx, my) in (marks or {}).items():
        ax.plot(mx, my, "w*", ms=10, mec="k")
        ax.annotate(mname, (mx, my), textcoords="offset points", xytext=(6, 4), fontsize=8, color="w")
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))
    ax.set_title("grey: diverged; x: linearised loop unstable", fontsize=9)
    return fig


def fig_monte_carlo(df: pd.DataFrame, limit_pct: float, metrics=("itae", "overshoot_pct", "settling_time_s"),
                    bins: int = 40):
    """Histograms of the Monte Carlo metrics (:func:`study.robustness.monte_carlo`), one colour per gain set.

    The overshoot limit is marked; each legend entry gives the share of samples
    that meet it and the share that are also linearly stable. Diverged samples
    (NaN) are counted in the legend and left out of the histograms.
    """
    _need(df, ["gains", "stable", MEETS, *metrics])
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.6), constrained_layout=True,
                             squeeze=False)
    groups = list(df.groupby("gains", sort=False))
    for ax, metric in zip(axes[0], metrics):
        values = df[metric].to_numpy(float)
        finite = values[np.isfinite(values)]
        edges = np.histogram_bin_edges(finite, bins=bins) if finite.size else bins
        for i, (gname, d) in enumerate(groups):
            v = d[metric].to_numpy(float)
            meets, stable = d[MEETS].to_numpy(bool), d["stable"].to_numpy(bool)
            lab = (f"{gname}: {meets.mean():.0%} meet, {(meets & stable).mean():.0%} also stable, "
                   f"{np.isnan(v).sum()} NaN")
            ax.hist(v[np.isfinite(v)], bins=edges, histtype="step", lw=1.4, color=f"C{i % 10}", label=lab)
        if metric == "overshoot_pct":
            ax.axvline(limit_pct, **LIMIT_STYLE, label=f"limit {limit_pct:g} %")
        ax.set_xlabel(label(metric))
        ax.set_ylabel("samples")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    if "overshoot_pct" in metrics:
        axes[0, list(metrics).index("overshoot_pct")].legend(fontsize=7)
    n = df["sample"].nunique() if "sample" in df else len(df)
    fig.suptitle(f"Monte Carlo of Table 1: {n} plants", fontsize=10)
    return fig

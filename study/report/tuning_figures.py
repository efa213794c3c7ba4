"""Figures of the robust and multi-objective tuning (issue 9, item 3), in the report's style.

:func:`fig_pareto` draws a front of :func:`study.pareto.pareto_front` with the
named gain sets of :func:`study.pareto.place_on_front` on it; save it with
:func:`study.report.figures.save`.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..pareto import FRONTS, SENSE
from ..scenario import check_choice
from .figures import STYLE

AXIS_LABELS = {"overshoot_pct": "overshoot of the load speed (%)", "delay_margin_s": "delay margin of the contact loop (ms)"}
AXIS_SCALE = {"overshoot_pct": 1.0, "delay_margin_s": 1e3}  # to the plotted unit: %, ms
AXIS_XSCALE = {"overshoot_pct": "linear", "delay_margin_s": "log"}  # delay margins span decades (0.1 ms to seconds)
MARKERS = ("s", "D", "^", "v", "P", "X", "*", "h")


def fig_pareto(front: pd.DataFrame, placed: pd.DataFrame | None = None, against: str = "overshoot",
               overshoot_limit_pct: float | None = None, title: str | None = None):
    """ITAE (log) against the second objective (delay margin: log): the front as a staircase, the named points marked.

    Parameters
    ----------
    front : pandas.DataFrame
        :func:`study.pareto.pareto_front` (columns ``itae`` and the second objective).
    placed : pandas.DataFrame, optional
        :func:`study.pareto.place_on_front`; points with no finite objectives are listed under the axes.
    against : {'overshoot', 'delay-margin'}
    overshoot_limit_pct : float, optional
        Drawn as a vertical line on the overshoot front.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    col = FRONTS[check_choice("front", against, tuple(FRONTS))]
    scale = AXIS_SCALE[col]
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
        f = front.sort_values(col, ascending=SENSE[against] > 0)
        x, y = f[col].to_numpy(float) * scale, f["itae"].to_numpy(float)
        ax.step(x, y, where="post", color="0.45", lw=1.0, zorder=1)
        ax.scatter(x, y, s=14, color="#1f77b4", zorder=2, label=f"Pareto front (NSGA-II, {len(f)} points)")
        if overshoot_limit_pct is not None and col == "overshoot_pct":
            ax.axvline(overshoot_limit_pct, color="0.5", ls=":", lw=0.9, label=f"overshoot limit {overshoot_limit_pct:g} %")
        missing = []
        for i, (_, p) in enumerate((placed if placed is not None else pd.DataFrame()).iterrows()):
            px, py = float(p[col]) * scale, float(p["itae"])
            if not (np.isfinite(px) and np.isfinite(py)):
                missing.append(str(p["name"]))
                continue
            verdict = (f"dominated, ITAE +{p['itae_gap_pct']:.0f} %" if p["dominated"] and np.isfinite(p["itae_gap_pct"])
                       else "dominated" if p["dominated"] else "not dominated")
            ax.scatter([px], [py], s=46, marker=MARKERS[i % len(MARKERS)], color="#d62728", edgecolor="k", lw=0.5,
                       zorder=3, label=f"{p['name']} ({verdict})")
        ax.set_yscale("log")
        ax.set_xscale(AXIS_XSCALE[col])
        ax.set_xlabel(AXIS_LABELS[col])
        ax.set_ylabel("ITAE (rad s)")
        if title:
            ax.set_title(title)
        if missing:
            ax.text(0.01, 0.01, "not on the axes (unstable): " + ", ".join(missing), transform=ax.transAxes,
                    fontsize=7, color="0.3")
        ax.legend(loc="best")
    return fig

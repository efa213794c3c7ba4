"""Figures of the limit-cycle analysis: the (kp, ki) map and the describing-function Nyquist plot.

Each function draws one figure in the report's style and returns the
``matplotlib`` figure; saving is the caller's (e.g. :func:`study.report.figures.save`).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import matplotlib.ticker as mticker
import numpy as np
import pandas as pd
from matplotlib.patches import Patch

from .. import frequency
from .. import limit_cycle as lc
from ..model_spec import Model
from ..scenario import Scenario
from .figures import STYLE

CLASS_COLORS = {"none": "#f2f2f2", "predicted only": "#9ecae1", "simulated only": "#fdae6b", "both": "#d62728"}
NYQUIST_OMEGA = (10.0, 3000.0)  # rad/s: the part of G(jw) drawn (below, |G| is far off the plot)


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges of a log-spaced (or any increasing) grid: geometric midpoints, extended at both ends."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] / 1.05, v[0] * 1.05])
    mid = np.sqrt(v[:-1] * v[1:])
    return np.concatenate([[v[0] ** 2 / mid[0]], mid, [v[-1] ** 2 / mid[-1]]])


def fig_limit_cycle_map(table: pd.DataFrame, model: Model, points=(), title: str | None = None):
    """The (kp, ki) map of :func:`study.limit_cycle.limit_cycle_map`, one colour per class.

    Parameters
    ----------
    table : pandas.DataFrame
        Columns ``kp``, ``ki``, ``class`` (one row per grid point).
    model : Model
        Table 3's gains (``[published]``) are marked.
    points : sequence of (label, kp, ki)
        Further named points to mark (e.g. GA optima).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    kp = np.sort(table["kp"].unique())
    ki = np.sort(table["ki"].unique())
    code = {c: i for i, c in enumerate(lc.MAP_CLASSES)}
    grid = table.pivot(index="ki", columns="kp", values="class").reindex(index=ki, columns=kp)
    Z = grid.map(code.get).to_numpy(float)
    cmap = plt.matplotlib.colors.ListedColormap([CLASS_COLORS[c] for c in lc.MAP_CLASSES])
    pub = model.published_gains
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.6, 4.4), constrained_layout=True)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.pcolormesh(_edges(kp), _edges(ki), Z, cmap=cmap, vmin=-0.5, vmax=len(lc.MAP_CLASSES) - 0.5,
                      edgecolors="white", linewidth=0.4)
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(mticker.LogLocator(subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(mticker.FuncFormatter(lambda v, _pos: f"{v:g}"))
            axis.set_minor_formatter(mticker.NullFormatter())
        ax.plot(pub[0], pub[1], marker="*", ms=13, color="black", ls="none", label="Table 3")
        markers = "osD^vP"
        for i, (label, x, y) in enumerate(points):
            ax.plot(x, y, marker=markers[i % len(markers)], ms=7, mfc="none", mew=1.5, color="black", ls="none",
                    label=label)
        handles = [Patch(facecolor=CLASS_COLORS[c], edgecolor="0.5", label=c) for c in lc.MAP_CLASSES]
        handles += ax.get_legend_handles_labels()[0]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        ax.set_xlabel(r"$k_p$ (N m s/rad)")
        ax.set_ylabel(r"$k_i$ (N m/rad)")
        ax.set_title(title or "limit cycles: describing function and simulation")
    return fig


def fig_describing_function_nyquist(model: Model, variant: str | None = None, gains=None,
                                    backlash_model: str | None = None, backlash_deg: float | None = None,
                                    play: str | None = None, r0: float | None = None):
    """``G(jw)`` (delay exact) against the locus ``-1/N(A)`` of the biased dead-zone describing function.

    The predicted cycles (:func:`study.limit_cycle.predict_limit_cycles`) are
    marked where the two meet: filled if stable, open if not. Arguments as
    :func:`study.limit_cycle.limit_cycle_report`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    sc = Scenario.from_model(model, variant=variant, backlash_model=backlash_model, backlash_deg=backlash_deg,
                             play=play, r0=r0)
    g = model.published_gains if gains is None else tuple(map(float, gains))
    w = frequency.omega_grid(*NYQUIST_OMEGA, 4000)
    G = frequency.backlash_loop_response(model.plant, sc.variant, g, w)
    cycles = lc.predict_limit_cycles(model, sc.variant, g, sc.backlash_model, sc.backlash_deg, sc.play, sc.r0)
    locus = np.zeros(0)
    if sc.dynamics != "none":  # no play, no describing function
        A = np.geomspace(*lc.amplitude_range(model.plant, sc.alpha, sc.r0), 600)
        N, _B = lc.biased_df(A, sc.alpha, model.plant.k, lc.mean_transmitted_torque(model.plant, sc.r0))
        locus = -1.0 / N
    x_lo = min(-1.5, 1.3 * float(np.min(G.real[G.real > -50.0], initial=-1.5)))
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.6, 4.4), constrained_layout=True)
        ax.plot(G.real, G.imag, color="#1f77b4", label=r"$G(j\omega)$, delay exact")
        ax.plot(locus, np.zeros_like(locus), color="#d62728", lw=3, alpha=0.6, label=r"$-1/N(A)$, biased dead zone")
        ax.plot([-1], [0], marker="+", color="black", ms=10, ls="none", label="-1 (gear in contact)")
        for c in sorted(cycles, key=lambda c: not c.stable):  # a stable cycle's larger disc under an unstable one's
            ax.plot(-1.0 / c.gain, 0.0, marker="o", ms=10 if c.stable else 5, ls="none", color="black",
                    mfc="black" if c.stable else "white",
                    label=(f"{'stable' if c.stable else 'unstable'} cycle: {c.frequency_rad_s:.1f} rad/s, "
                           f"A = {c.amplitude_rad:.2e} rad"))
        ax.set_xlim(x_lo, 0.5)
        ax.set_ylim(0.6 * x_lo, -0.6 * x_lo)
        ax.set_xlabel("real")
        ax.set_ylabel("imaginary")
        ax.set_title(f"{sc.variant}, {sc.backlash_model} backlash {sc.backlash_deg:g} deg, "
                     rf"$k_p$ = {g[0]:.4g}, $k_i$ = {g[1]:.4g}")
        ax.legend(loc="lower left", fontsize=7)
    return fig

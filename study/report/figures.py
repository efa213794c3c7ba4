"""The report's figures, in one style, each as PNG and SVG.

Each ``fig_*`` function draws one figure from tables (and, for time
responses, fresh simulations of the exact engine) and returns the
``matplotlib`` figure; :func:`save` writes it. :func:`build_figures` draws
them all for ``make report``; the notebooks call the same functions.
"""

from __future__ import annotations

from pathlib import Path

import control as ct
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from .. import linear
from ..model_spec import Model
from ..plotting import play_intervals
from ..simulation import simulate
from .paper_gains import published, second_order_step, zeta_of_overshoot

GENES = ("kp", "ki", "kp1", "kd1")
GENE_LABELS = {"kp": r"$k_p$ (N m s/rad)", "ki": r"$k_i$ (N m/rad)", "kp1": r"$k_{p1}$ (by variant)",
               "kd1": r"$k_{d1}$ (by variant)"}
VARIANT_ORDER = ("pi", "parallel", "feedback", "series")
COLORS = {"pi": "#1f77b4", "parallel": "#2ca02c", "feedback": "#9467bd", "series": "#d62728",
          "paper": "#d62728", "optimum": "#1f77b4", "haupt": "#1f77b4", "matlab": "#ff7f0e"}
STYLE = {
    "figure.dpi": 110, "savefig.dpi": 130, "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9,
    "legend.fontsize": 8, "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
    "axes.spines.right": False, "svg.fonttype": "none", "svg.hashsalt": "backlash-study",
}
PLAY_SHADE = "0.88"


def save(fig, out: Path, name: str) -> list[Path]:
    """Write ``name.png`` and ``name.svg`` into ``out``; close the figure."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "svg"):
        p = out / f"{name}.{ext}"
        tmp = p.with_name(f".{p.name}.tmp")
        fig.savefig(tmp, format=ext, metadata={"Date": None} if ext == "svg" else None)
        tmp.replace(p)
        paths.append(p)
    plt.close(fig)
    return paths


def _gains(row) -> tuple:
    return tuple(float(row[g]) for g in GENES)


def fig_reproduction(model: Model, variant: str, optimum=None, t_max: float = 2.0):
    """Fig. 4 redrawn: load speed for Table 3's gains and for the reproduced optimum, the motor speed,
    the torques and the backlash mode (physical, 1 deg total play); periods in the play shaded."""
    pub = published(model)
    runs = [("Table 3 gains", tuple(model.published_gains), COLORS["paper"], "-")]
    if optimum is not None:
        runs.append(("reproduced optimum", tuple(optimum), COLORS["optimum"], "-"))
    resp = [(lab, simulate(model, variant=variant, gains=g), c, ls) for lab, g, c, ls in runs]
    with plt.rc_context(STYLE):
        fig, axs = plt.subplots(4, 1, sharex=True, figsize=(7.5, 8.2), constrained_layout=True,
                                gridspec_kw={"height_ratios": [3, 2, 2, 0.9]})
        r0 = model.r0
        for a, b in play_intervals(resp[0][1].t, resp[0][1].mode):
            for ax in axs[:3]:
                ax.axvspan(a, min(b, t_max), color=PLAY_SHADE, lw=0)
        ax = axs[0]
        ax.axhline(r0, color="0.35", lw=0.8, ls="--", label="reference $r_0$")
        ax.axhline(r0 * (1 + pub["overshoot_pct"] / 100), color="0.5", lw=0.8, ls=":",
                   label=f"paper: overshoot {pub['overshoot_pct']:g} %")
        ax.axvline(pub["rise_time_s"], color="0.5", lw=0.8, ls="-.", label=f"paper: rise time {pub['rise_time_s']:g} s")
        for lab, r, c, ls in resp:
            m = r.metrics
            txt = (f"{lab}: ITAE {m['itae']:.4f}, overshoot {m['overshoot_pct']:.1f} %, rise {m['rise_time_s']:.3f} s"
                   if m["itae"] is not None else f"{lab}: diverges at {m['t_diverged_s']:.3f} s")
            ax.plot(r.t, r.wl, color=c, ls=ls, lw=1.4, label=txt)
            axs[1].plot(r.t, r.wm, color=c, lw=0.9, label=lab)
            axs[2].plot(r.t, r.Ts, color=c, lw=0.9, label=f"{lab}: $T_s$")
            axs[2].plot(r.t, r.Tm, color=c, lw=0.7, ls="--", alpha=0.7, label=f"{lab}: $T_m$")
            axs[3].step(r.t, r.mode, where="post", color=c, lw=0.9)
        ax.set_ylabel(r"load speed $\omega_l$ (rad/s)")
        ax.set_title(f"Fig. 4 reproduced: {variant}, physical backlash 1 deg (total play), step $r_0$ = {r0:g} rad/s")
        ax.legend(loc="lower right")
        top = max(1.6 * r0, 1.15 * r0)
        ax.set_ylim(-0.05 * r0, top)
        axs[1].set_ylabel(r"motor speed $\omega_m$ (rad/s)")
        axs[1].legend(loc="upper right")
        axs[2].set_ylabel("torque (N m)")
        axs[2].legend(loc="upper right", ncol=2)
        axs[3].set_ylabel("mode")
        axs[3].set_yticks([-1, 0, 1], ["-alpha", "play", "+alpha"])
        axs[3].set_xlabel("time (s)")
        axs[3].set_xlim(0, t_max)
        axs[2].text(0.01, 0.04, "shaded: gear in the play (Table 3 gains)", transform=axs[2].transAxes,
                    fontsize=7, color="0.3")
        _robust_ylim(axs[1], [r.wm for _, r, _, _ in resp])
        _robust_ylim(axs[2], [y for _, r, _, _ in resp for y in (r.Ts, r.Tm)])
    return fig


def _robust_ylim(ax, signals) -> None:
    """Limits from the 0.5-99.5 % range of the signals: a diverging response does not flatten the others."""
    lo, hi = np.percentile(np.concatenate(signals), [0.5, 99.5])
    pad = 0.1 * (hi - lo + 1e-9)
    ax.set_ylim(lo - pad, hi + pad)


def fig_convergence(conv: pd.DataFrame, pub_itae: float, best: pd.DataFrame):
    """Median and interquartile band of the best objective against generation, per variant and GA reading."""
    variants = [v for v in VARIANT_ORDER if v in set(conv["variant"])]
    bk = best.set_index("variant")["itae"] if len(best) else pd.Series(dtype=float)
    with plt.rc_context(STYLE):
        fig, axs = plt.subplots(2, 2, figsize=(8, 6), sharex=True, constrained_layout=True)
        for ax, v in zip(axs.flat, variants):
            for ga, g in conv[conv.variant == v].groupby("ga"):
                g = g.sort_values("generation")
                c = COLORS.get(ga, "k")
                ax.fill_between(g["generation"], g["best_q25"], g["best_q75"], color=c, alpha=0.25, lw=0)
                ax.plot(g["generation"], g["best_median"], color=c, label=f"{ga}: median, IQR band")
            ax.axhline(pub_itae, color=COLORS["paper"], ls="--", lw=0.9, label=f"paper's ITAE {pub_itae:g}")
            if v in bk.index:
                ax.axhline(bk[v], color="k", ls=":", lw=0.9, label="best known")
            ax.set_yscale("log")
            ax.set_title(v)
            ax.set_ylabel("best J (ITAE in rad s when feasible)")
        for ax in axs[-1]:
            ax.set_xlabel("generation")
        axs.flat[0].legend(loc="upper right")
        fig.suptitle("GA convergence over the seeds (physical backlash 1 deg, 5 s)")
    return fig


def fig_itae_distribution(ga_runs: pd.DataFrame, paper: pd.DataFrame, best: pd.DataFrame, model: Model):
    """The seeds' best ITAE per variant and GA reading (points and box), against the paper's ITAE and
    the ITAE of Table 3's gains."""
    pub = published(model)
    ref = paper[(paper.backlash_model == "physical") & (paper.play == "total") & (paper.horizon_s == model.horizon)]
    ref = ref.set_index("variant")["itae"]
    bk = best.set_index("variant")["itae"]
    variants = [v for v in VARIANT_ORDER if v in set(ga_runs["variant"])]
    rng = np.random.default_rng(0)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(8, 4.2), constrained_layout=True)
        ticks, labels = [], []
        for i, v in enumerate(variants):
            for j, ga in enumerate(("haupt", "matlab")):
                y = ga_runs[(ga_runs.variant == v) & (ga_runs.ga == ga)]["itae"].dropna().to_numpy()
                if y.size == 0:
                    continue
                x = 3 * i + j
                ax.boxplot([y], positions=[x], widths=0.6, showfliers=False, medianprops={"color": "k"})
                ax.scatter(x + rng.uniform(-0.22, 0.22, y.size), y, s=8, color=COLORS[ga], alpha=0.6, zorder=3)
                ticks.append(x)
                labels.append(f"{v}\n{ga}")
            if v in ref.index and np.isfinite(ref[v]):
                ax.plot([3 * i - 0.4, 3 * i + 1.4], [ref[v]] * 2, color=COLORS["paper"], lw=1.2)
            if v in bk.index:
                ax.plot([3 * i - 0.4, 3 * i + 1.4], [bk[v]] * 2, color="k", ls=":", lw=1)
        ax.axhline(pub["itae"], color=COLORS["paper"], ls="--", lw=0.9)
        ax.plot([], [], color=COLORS["paper"], ls="--", label=f"paper's ITAE {pub['itae']:g}")
        ax.plot([], [], color=COLORS["paper"], lw=1.2, label="Table 3 gains simulated (physical, total play)")
        ax.plot([], [], color="k", ls=":", label="best known (any optimiser)")
        ax.set_xticks(ticks, labels)
        ax.set_yscale("log")
        ax.set_ylabel("best ITAE of a run (rad s)")
        ax.set_title("The GA rerun: best ITAE of each seed, per variant and GA reading")
        ax.legend(loc="upper right")
    return fig


def fig_gain_pairs(ga_runs: pd.DataFrame, model: Model):
    """Pair plot of the GA's gains (log axes), coloured by variant, marked by GA reading; Table 3 as a star."""
    paper = dict(zip(GENES, model.published_gains))
    variants = [v for v in VARIANT_ORDER if v in set(ga_runs["variant"])]
    markers = {"haupt": "o", "matlab": "x"}
    with plt.rc_context(STYLE):
        fig, axs = plt.subplots(4, 4, figsize=(8.4, 8.4), constrained_layout=True)
        for i, gy in enumerate(GENES):
            for j, gx in enumerate(GENES):
                ax = axs[i, j]
                if i == j:
                    bins = np.logspace(np.log10(ga_runs[gx].min()), np.log10(ga_runs[gx].max()), 25)
                    for v in variants:
                        if gx in ("kp1", "kd1") and v == "pi":
                            continue  # pi ignores the compensator
                        ax.hist(ga_runs[ga_runs.variant == v][gx], bins=bins, histtype="step", color=COLORS[v])
                    ax.axvline(paper[gx], color="k", ls="--", lw=0.9)
                    ax.set_xscale("log")
                    ax.set_ylabel("runs")
                elif i > j:
                    for v in variants:
                        if v == "pi" and ({gx, gy} & {"kp1", "kd1"}):
                            continue
                        for ga, mk in markers.items():
                            d = ga_runs[(ga_runs.variant == v) & (ga_runs.ga == ga)]
                            ax.scatter(d[gx], d[gy], s=9, marker=mk, color=COLORS[v], alpha=0.6, lw=0.8)
                    ax.scatter([paper[gx]], [paper[gy]], marker="*", s=140, color="k", zorder=5)
                    ax.set_xscale("log")
                    ax.set_yscale("log")
                else:
                    ax.axis("off")
                if i == 3:
                    ax.set_xlabel(GENE_LABELS[gx])
                if j == 0 and i > 0 and i != j:
                    ax.set_ylabel(GENE_LABELS[gy])
        leg = axs[0, 3]
        for v in variants:
            leg.scatter([], [], color=COLORS[v], label=v)
        for ga, mk in markers.items():
            leg.scatter([], [], color="0.4", marker=mk, label=f"GA {ga}")
        leg.scatter([], [], marker="*", s=140, color="k", label="Table 3")
        leg.legend(loc="center", frameon=False)
        fig.suptitle("The GA's gains over the seeds (pi ignores kp1, kd1)")
    return fig


def _loops(model: Model, margins: pd.DataFrame):
    for r in margins.itertuples():
        if not r.stable_linear:
            continue
        yield r, linear.open_loop(model.plant, r.variant, _gains(r._asdict()))


def fig_bode(model: Model, margins: pd.DataFrame):
    """Bode plot of the loop gain L(jw) (contact, Pade(5) delay), Table 3 and best-known gains,
    with the gain and phase margins marked."""
    w = np.logspace(-1, 4, 1500)
    with plt.rc_context(STYLE):
        fig, (am, ap) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 6), constrained_layout=True)
        for r, L in _loops(model, margins):
            resp = ct.frequency_response(L, w)
            mag = np.abs(resp.complex).ravel()
            # phase on the branch [-360, 0): the lightly damped shaft modes flip it by 180 deg, and the
            # margins are read where it crosses -180
            ph_deg = -np.mod(-np.degrees(np.angle(resp.complex).ravel()), 360.0)
            ls = "-" if r.gains_source == "table3" else "--"
            lab = (f"{r.variant}, {'Table 3' if r.gains_source == 'table3' else 'best known'}: "
                   f"GM {r.gain_margin_db:.1f} dB, PM {r.phase_margin_deg:.1f} deg, delay margin "
                   f"{1e3 * r.delay_margin_s:.2f} ms")
            c = COLORS[r.variant]
            am.semilogx(w, 20 * np.log10(mag), color=c, ls=ls, lw=1, label=lab)
            ap.semilogx(w, ph_deg, color=c, ls=ls, lw=1)
            if np.isfinite(r.gain_crossover_rad_s):
                am.plot(r.gain_crossover_rad_s, 0, "o", color=c, ms=4)
                ap.plot(r.gain_crossover_rad_s, -180 + r.phase_margin_deg, "o", color=c, ms=4)
            if np.isfinite(r.phase_crossover_rad_s):
                ap.plot(r.phase_crossover_rad_s, -180, "s", color=c, ms=4)
                am.plot(r.phase_crossover_rad_s, -r.gain_margin_db, "s", color=c, ms=4)
        am.axhline(0, color="0.4", lw=0.8)
        ap.axhline(-180, color="0.4", lw=0.8)
        am.set_ylabel("|L| (dB)")
        am.set_ylim(-60, 60)
        ap.set_ylim(-370, 10)
        ap.set_yticks(range(-360, 1, 90))
        ap.set_ylabel("phase of L (deg)")
        ap.set_xlabel("frequency (rad/s)")
        am.legend(loc="lower left")
        am.set_title("Loop gain at the motor-speed measurement, gear in contact (o: gain crossover, s: phase crossover)")
    return fig


def fig_nyquist(model: Model, margins: pd.DataFrame):
    """Nyquist plot of L(jw) near the critical point, with the unit circle."""
    w = np.logspace(-1, 4, 4000)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(6.5, 6), constrained_layout=True)
        th = np.linspace(0, 2 * np.pi, 400)
        ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.7, label="unit circle")
        ax.plot(-1, 0, "+", color="k", ms=12, mew=1.5)
        for r, L in _loops(model, margins):
            z = ct.frequency_response(L, w).complex.ravel()
            ls = "-" if r.gains_source == "table3" else "--"
            lab = (f"{r.variant}, {'Table 3' if r.gains_source == 'table3' else 'best known'}: "
                   f"PM {r.phase_margin_deg:.1f} deg, GM {r.gain_margin_db:.1f} dB")
            ax.plot(z.real, z.imag, color=COLORS[r.variant], ls=ls, lw=1, label=lab)
            ax.plot(z.real, -z.imag, color=COLORS[r.variant], ls=ls, lw=0.5, alpha=0.4)
        ax.set_xlim(-3, 1.5)
        ax.set_ylim(-2.5, 2.5)
        ax.set_aspect("equal")
        ax.set_xlabel("Re L(jw)")
        ax.set_ylabel("Im L(jw)")
        ax.set_title("Nyquist plot near -1 (faint: negative frequencies)")
        ax.legend(loc="lower left", fontsize=7)
    return fig


def fig_consistency(model: Model, consistency: pd.DataFrame, variant: str = "pi"):
    """The paper's three numbers against reference step responses and the simulated Table 3 response."""
    pub = published(model)
    z = zeta_of_overshoot(pub["overshoot_pct"])
    c = consistency.set_index("case")
    t = np.linspace(0, model.horizon, 5001)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
        for case, ls in (("second_order", "-"), ("second_order_at_paper_itae", "--")):
            y, _ = second_order_step(z, float(c.loc[case, "wn_rad_s"]), t)
            ax.plot(t, y, color="0.35", ls=ls, lw=1.1,
                    label=f"2nd order, {pub['overshoot_pct']:g} %, rise {c.loc[case, 'rise_time_s']:.3f} s: "
                          f"ITAE {c.loc[case, 'itae']:.4f}")
        r = simulate(model, variant=variant, gains=model.published_gains)
        m = r.metrics
        ax.plot(r.t, r.wl, color=COLORS["paper"], lw=1.2,
                label=f"Table 3 gains ({variant}, physical): rise {m['rise_time_s']:.3f} s, ITAE {m['itae']:.4f}")
        ax.axhline(1 + pub["overshoot_pct"] / 100, color="0.6", ls=":", lw=0.8)
        ax.axvline(pub["rise_time_s"], color="0.6", ls="-.", lw=0.8)
        ax.set_xlim(0, 3)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(r"load speed $\omega_l / r_0$")
        ax.set_title(f"Can ITAE {pub['itae']:g}, {pub['overshoot_pct']:g} % and {pub['rise_time_s']:g} s hold together?")
        ax.legend(loc="lower right")
    return fig


def build_figures(model: Model, results: Path, tables: Path, out: Path) -> list[Path]:
    """Draw every figure of the report from the tables in ``tables``."""
    tables = Path(tables)
    paper = pd.read_csv(tables / "paper_gains.csv")
    paper["stable"] = paper["stable"].astype(bool)
    best = pd.read_csv(tables / "best_known.csv")
    conv = pd.read_csv(tables / "convergence.csv")
    ga_runs = pd.read_csv(tables / "ga_runs.csv")
    margins = pd.read_csv(tables / "margins.csv")
    consistency = pd.read_csv(tables / "consistency.csv")
    pub = published(model)
    bk = best.set_index("variant")
    paths = []
    for v in ("pi", "parallel", "feedback", "series"):
        opt = _gains(bk.loc[v]) if v in bk.index else None
        paths += save(fig_reproduction(model, v, opt), out, f"fig4_{v}")
    paths += save(fig_convergence(conv, pub["itae"], best), out, "convergence")
    paths += save(fig_itae_distribution(ga_runs, paper, best, model), out, "itae_distribution")
    paths += save(fig_gain_pairs(ga_runs, model), out, "gains_pairs")
    paths += save(fig_bode(model, margins), out, "bode")
    paths += save(fig_nyquist(model, margins), out, "nyquist")
    paths += save(fig_consistency(model, consistency), out, "consistency")
    return paths

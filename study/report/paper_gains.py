"""What Table 3's gains do: every reading of the paper, and whether its numbers fit together.

Two tables, both pure functions of the model file:

:func:`paper_gains_table`
    Table 3's gains under every variant x backlash model x play reading x
    horizon, with all SPEC section 7 metrics and the distance to the paper's
    ITAE, overshoot and rise time.
:func:`consistency_table`
    The ITAE that a response with the paper's overshoot and rise time (the
    model's ``[published]``) must have, for reference shapes and as a bound
    over all shapes: can the paper's ITAE, overshoot and rise time hold
    together at all?

Columns of the paper-gains table
--------------------------------
variant, backlash_model, play, backlash_deg, alpha_deg, horizon_s
    The reading. ``play`` is ``total`` (1 deg is the total play, SPEC
    default), ``half`` (1 deg is the half-play alpha) or ``-`` for ``none``.
stable, diverged, t_diverged_s, itae ... settled, n_switches, chattering
    SPEC section 7 and the engine's diagnostics.
time_to_r0_s
    First time ``wl`` reaches ``r0`` (a 0-100 % rise time, another reading of
    "rise time"); from the engine's output grid (1 ms; 1.5 ms for ``pi``), linearly interpolated (within
    about 2e-5 s).
itae_rel_err, overshoot_err_pp, rise_err_s
    Against the paper's ``[published]`` values: ``itae / itae_paper - 1``,
    ``overshoot - overshoot_paper`` (percentage points) and
    ``rise_time - rise_time_paper`` (s).
distance
    ``sqrt(itae_rel_err^2 + (overshoot_err_pp / overshoot_paper)^2 + (rise_err_s / rise_time_paper)^2)``:
    0 would be the paper's three numbers at once; NaN if unstable.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from ..metrics import step_metrics
from ..model_spec import Model
from ..plant import VARIANTS
from ..scenario import alpha_rad
from ..simulation import simulate

BACKLASH_READINGS = (("none", "-"), ("deadzone", "total"), ("deadzone", "half"), ("physical", "total"),
                     ("physical", "half"))
HORIZONS_S = (2.0, 5.0, 10.0)
METRICS = ("itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error",
           "peak_time_s", "settled", "n_switches", "chattering")


def published(model: Model) -> dict:
    """The paper's Table 3 ITAE, Fig. 4 overshoot (%) and rise time (s)."""
    p = model.published
    return {"itae": float(p["itae"]), "overshoot_pct": float(p["overshoot_pct"]),
            "rise_time_s": float(p["rise_time_s"])}


def time_to_level(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time (s) ``y`` reaches ``level``, linearly interpolated; NaN if never."""
    idx = np.flatnonzero(y >= level)
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - y[i - 1]) * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))


def distance_to_paper(itae, overshoot_pct, rise_time_s, pub: dict):
    """The three errors against the paper and their normalised combination."""
    e_itae = itae / pub["itae"] - 1.0
    e_os = overshoot_pct - pub["overshoot_pct"]
    e_rise = rise_time_s - pub["rise_time_s"]
    dist = np.sqrt(e_itae ** 2 + (e_os / pub["overshoot_pct"]) ** 2 + (e_rise / pub["rise_time_s"]) ** 2)
    return e_itae, e_os, e_rise, dist


def paper_gains_table(model: Model, gains=None, variants=VARIANTS, readings=BACKLASH_READINGS,
                      horizons=HORIZONS_S) -> pd.DataFrame:
    """Table 3's gains (or ``gains``) under every reading; one row per reading (see module doc)."""
    gains = tuple(model.published_gains if gains is None else gains)
    pub = published(model)
    deg = model.backlash_deg
    rows = []
    for variant in variants:
        for bm, play in readings:
            for T in horizons:
                r = simulate(model, variant=variant, gains=gains, backlash_model=bm, backlash_deg=deg,
                             horizon=T, play="total" if play == "-" else play)
                m = r.metrics
                alpha = 0.0 if bm == "none" else math.degrees(alpha_rad(deg, "total" if play == "-" else play))
                row = {"variant": variant, "backlash_model": bm, "play": play, "backlash_deg": deg if bm != "none"
                       else 0.0, "alpha_deg": alpha, "horizon_s": T, "stable": bool(m["stable"]),
                       "diverged": bool(m["diverged"]), "t_diverged_s": m.get("t_diverged_s")}
                row.update({k: m[k] for k in METRICS})
                row["time_to_r0_s"] = math.nan if m["diverged"] else time_to_level(r.t, r.wl, r.params["r0"])
                rows.append(row)
    df = pd.DataFrame(rows)
    for k in ("t_diverged_s", "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s",
              "steady_state_error", "peak_time_s"):
        df[k] = df[k].astype(float)
    e = distance_to_paper(df["itae"], df["overshoot_pct"], df["rise_time_s"], pub)
    df["itae_rel_err"], df["overshoot_err_pp"], df["rise_err_s"], df["distance"] = e
    df.loc[~df["stable"], "distance"] = np.nan
    return df


# -- can the paper's three numbers hold together? ---------------------------------------------------------------

def zeta_of_overshoot(overshoot_pct: float) -> float:
    """Damping ratio of the second-order prototype with this overshoot."""
    L = math.log(overshoot_pct / 100.0)
    return -L / math.sqrt(math.pi ** 2 + L ** 2)


def second_order_step(zeta: float, wn: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit step of ``wn^2/(s^2 + 2 zeta wn s + wn^2)`` (underdamped) and its slope at times ``t``."""
    wd = math.sqrt(1 - zeta ** 2)
    s = wn * t
    y = 1 - np.exp(-zeta * s) * (np.cos(wd * s) + zeta / wd * np.sin(wd * s))
    dy = wn * np.exp(-zeta * s) * np.sin(wd * s) / wd
    return y, dy


def second_order(zeta: float, wn: float, horizon: float, n: int = 100_001) -> dict:
    """SPEC metrics of the second-order unit step, on a fine grid with exact slopes."""
    t = np.linspace(0.0, horizon, n)
    return step_metrics(t, *second_order_step(zeta, wn, t), r0=1.0)


def first_order(tau: float, horizon: float, n: int = 100_001) -> dict:
    """SPEC metrics of ``1/(1 + tau s)``'s unit step."""
    t = np.linspace(0.0, horizon, n)
    return step_metrics(t, 1 - np.exp(-t / tau), np.exp(-t / tau) / tau, r0=1.0)


def consistency_table(model: Model) -> pd.DataFrame:
    """The ITAE implied by the paper's overshoot and rise time, for reference shapes and as a bound.

    Columns: ``case``, ``shape``, ``overshoot_pct``, ``rise_time_s``, ``itae``
    (over the model's horizon), ``itae_vs_paper`` (``itae`` over the paper's),
    ``note``, and the shape's parameters ``zeta``, ``wn_rad_s``, ``tau_s``
    (NaN where they do not apply). The rows:

    - ``bound``: any response whose 10-90 % rise takes ``tr``: the error is at
      least 0.1 r0 until ``t90 >= tr``, so ITAE >= 0.1 tr^2 / 2, whatever the
      shape or the overshoot;
    - ``ramp``: 10 % at t = 0+, a straight line to 90 % at ``tr``, then exactly
      ``r0`` (no overshoot, which could only add);
    - ``first_order``: a lag with that rise time (no overshoot);
    - ``second_order``: the prototype with the paper's overshoot and rise time;
    - ``second_order_at_paper_itae``: the prototype with the paper's overshoot
      whose ITAE is the paper's; its rise time is what the paper's ITAE implies.
    """
    pub = published(model)
    T = model.horizon
    tr, os_ = pub["rise_time_s"], pub["overshoot_pct"]
    rows = [{"case": "bound", "shape": "any response with this rise time", "overshoot_pct": math.nan,
             "rise_time_s": tr, "itae": 0.1 * tr ** 2 / 2,
             "note": "error >= 0.1 r0 until the 90 % crossing"}]
    # ramp: e(t) = 0.9 - 0.8 t / tr on [0, tr], 0 after: ITAE in closed form
    rows.append({"case": "ramp", "shape": "linear ramp 10 % (t = 0) to 90 % (t = tr), then r0",
                 "overshoot_pct": 0.0, "rise_time_s": tr, "itae": 0.9 * tr ** 2 / 2 - 0.8 * tr ** 2 / 3,
                 "note": "faster than any causal plant with a delay at the start"})
    tau = tr / math.log(9.0)
    m = first_order(tau, T)
    rows.append({"case": "first_order", "shape": f"first-order lag, tau = {tau:.4f} s", "overshoot_pct": 0.0,
                 "rise_time_s": m["rise_time_s"], "itae": m["itae"], "note": "no overshoot", "tau_s": tau})
    z = zeta_of_overshoot(os_)
    tr1 = second_order(z, 1.0, 40.0)["rise_time_s"]  # rise time at wn = 1 rad/s
    wn = tr1 / tr
    m = second_order(z, wn, T)
    rows.append({"case": "second_order", "shape": f"second order, zeta = {z:.4f}, wn = {wn:.4f} rad/s",
                 "overshoot_pct": m["overshoot_pct"], "rise_time_s": m["rise_time_s"], "itae": m["itae"],
                 "note": "the paper's overshoot and rise time together", "zeta": z, "wn_rad_s": wn})
    wn_p = brentq(lambda w: second_order(z, w, T)["itae"] - pub["itae"], wn, 50 * wn, xtol=1e-12)
    m = second_order(z, wn_p, T)
    rows.append({"case": "second_order_at_paper_itae", "shape": f"second order, zeta = {z:.4f}, "
                 f"wn = {wn_p:.4f} rad/s", "overshoot_pct": m["overshoot_pct"], "rise_time_s": m["rise_time_s"],
                 "itae": m["itae"], "note": "the rise time that the paper's ITAE implies at its overshoot", "zeta": z,
                 "wn_rad_s": wn_p})
    df = pd.DataFrame(rows)
    df["itae_vs_paper"] = df["itae"] / pub["itae"]
    return df


def engine_check_table(model: Model, variants=("pi", "parallel", "feedback")) -> pd.DataFrame:
    """Table 3's gains (physical, 1 deg total, the model's horizon) in the exact engine and in the
    independent CasADi cross-check engine (``erk`` with events, Pade(5) delay, tolerance 1e-9).

    Columns: ``variant``, ``metric``, ``exact``, ``casadi``, ``abs_diff``, ``rel_diff``.
    """
    from ..casadi_engine import simulate_casadi

    rows = []
    for v in variants:
        a = simulate(model, variant=v, gains=model.published_gains).metrics
        b = simulate_casadi(model, variant=v, gains=model.published_gains).metrics
        for k in ("itae", "iae", "ise", "overshoot_pct", "rise_time_s", "settling_time_s", "n_switches"):
            if a.get(k) is None or b.get(k) is None:
                continue
            d = abs(float(a[k]) - float(b[k]))
            rows.append({"variant": v, "metric": k, "exact": float(a[k]), "casadi": float(b[k]), "abs_diff": d,
                         "rel_diff": d / abs(float(b[k])) if b[k] else math.nan})
    return pd.DataFrame(rows)

"""The report's "Beyond the paper" stage (issue 9): limit cycles, robustness, robust and multi-objective tuning,
disturbance rejection, as tables ``beyond_*.csv`` and figures ``beyond_*.{png,svg}``.

Every analysis is one function returning a tidy DataFrame (columns in its
docstring); :func:`build_beyond` runs them all and writes the files that the
document stage reads. The gain sets are Table 3's (``[published]``) and each
variant's reproduced optimum (``best_known.csv`` of the ``tables`` stage), for
the variants of :data:`VARIANTS` (``series`` is unstable with Table 3's gains
and is left out). The sizes of the analyses are one :class:`BeyondConfig`;
:data:`FULL` is the report's, and the tests pass a smaller one.

=====================================  ===========================================================
``beyond_config``                      the sizes, seeds and budgets used (what the text quotes)
``beyond_gain_sets``                   the gain sets analysed
``beyond_margins``                     margins with the delay exact beside Pade(5)
``beyond_limit_cycles``                predicted against simulated limit cycles at the model's backlash
``beyond_limit_cycle_map``             the (kp, ki) maps of :data:`BeyondConfig.map_variants`
``beyond_backlash_sweep``              metrics against the backlash size
``beyond_backlash_limit``              the backlash at which the overshoot limit is first lost
``beyond_plant_sweeps``                metrics against Jl/Jm, k and Td (relative to Table 1)
``beyond_backlash_gain_map``           backlash x a common gain scale, pi with Table 3's gains
``beyond_monte_carlo``                 the seeded Monte Carlo of Table 1, one row per sample and set
``beyond_monte_carlo_summary``         its shares and ITAE statistics per set
``beyond_load_step``                   the recovery from a load-torque step
``beyond_robust_tuning``               nominal against robust GA tuning on a held-out sample
``beyond_margin_cost``                 the ITAE optimum under margin constraints
``beyond_pareto_front``                the NSGA-II fronts (ITAE against overshoot, delay margin)
``beyond_pareto_points``               the named gain sets placed on the fronts
=====================================  ===========================================================
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from .. import frequency, linear
from .. import limit_cycle as lc
from .. import pareto as po
from .. import robust_tuning as rt
from .. import robustness as rb
from ..atomic import atomic_write
from ..errors import StudyError
from ..ga import GASettings
from ..model_spec import Model
from ..objective import GENES
from ..scenario import LOAD_STEP_TIME_S, Scenario
from ..simulation import simulate
from . import limit_cycle_figures as lf
from . import robustness_figures as rf
from . import tuning_figures as tf
from .figures import STYLE, save

VARIANTS = ("pi", "parallel", "feedback")  # series: Table 3's gains make its contact loop unstable
TABLE3, OPTIMUM = "table3", "optimum"  # the names of the two gain sets of a variant
SET_LABELS = {TABLE3: "Table 3", OPTIMUM: "optimum"}
TUNING_VARIANT = "pi"  # the variant of the tuning studies (fastest; its optimum is the one the ledger quotes)
MC_SEED = 20260901  # the Monte Carlo of Table 1 (one seed, written here only)
MC_COLUMNS = ("itae", "overshoot_pct", "rise_time_s", "settling_time_s", "stable", "diverged", "n_switches",
              rb.MEETS)
SWEEP_COLUMNS = MC_COLUMNS + ("steady_state_error",)
PLANT_SWEEPS = ("inertia-ratio", "k", "Td")  # swept as factors of the nominal value (the ratio at a fixed total)
METRIC_COLUMNS = ("itae", "overshoot_pct", "rise_time_s", "settling_time_s", "stable", "diverged")
MARGIN_LIMITS = {  # name -> the constraint of the margin-constrained GA
    "unconstrained": rt.MarginLimits(),
    "PM >= 30 deg": rt.MarginLimits(phase_margin_deg=30.0),
    "GM >= 6 dB": rt.MarginLimits(gain_margin_db=6.0),
    "Ms <= 2": rt.MarginLimits(sensitivity_peak=2.0),
}
CONSTRAINED_POINT = "PM >= 30 deg"  # the margin-constrained optimum placed on the Pareto fronts
TABLE_NAMES = ("config", "gain_sets", "margins", "limit_cycles", "limit_cycle_map", "backlash_sweep",
               "backlash_limit", "plant_sweeps", "backlash_gain_map", "monte_carlo", "monte_carlo_summary",
               "load_step", "robust_tuning", "margin_cost", "pareto_front", "pareto_points")


@dataclass(frozen=True)
class BeyondConfig:
    """The sizes, seeds and budgets of the beyond stage (:data:`FULL` is the report's).

    Attributes
    ----------
    lc_horizon_s, lc_window_s : float
        Long simulation of a limit cycle and its measuring window at the end, s.
    map_size : int
        Grid points per axis of the (kp, ki) map (log-spaced over :data:`study.limit_cycle.MAP_SPAN` x Table 3).
    map_variants : tuple of str
        Variants mapped.
    backlash_sweep : (start, stop, step)
        Backlash sizes swept, deg (also the bracketing grid of the overshoot-limit backlash).
    plant_factors : (low, high, n)
        Factors of the nominal Jl/Jm, k and Td swept, log-spaced.
    gain_scales : (low, high, n)
        Common scales of the four gains in the backlash x gain heat map, log-spaced.
    mc_samples, mc_spread, mc_seed
        Monte Carlo of Table 1: samples, relative half-width, seed.
    load_step_nm, load_step_time_s
        The load-torque step (N m, opposing the motion) and when it is applied (s).
    ga_population, ga_generations
        Budget of every GA of the tuning studies (same seed :attr:`ga_seed`).
    n_tune, tuning_seed, n_holdout, holdout_seed
        The robust GA's plant sample and the held-out sample that judges it.
    pareto_population, pareto_generations, pareto_seed
        NSGA-II's budget and seed.
    workers : int
        Processes of the Monte Carlo (the table is bit-identical for any number).
    """

    lc_horizon_s: float = lc.HORIZON_S
    lc_window_s: float = lc.WINDOW_S
    map_size: int = lc.MAP_SIZE
    map_variants: tuple = ("pi", "parallel")
    backlash_sweep: tuple = rb.LIMIT_GRID
    plant_factors: tuple = (0.5, 2.0, 13)
    gain_scales: tuple = (0.5, 2.0, 9)
    mc_samples: int = 1000
    mc_spread: float = rb.DEFAULT_SPREAD
    mc_seed: int = MC_SEED
    load_step_nm: float = 2.0
    load_step_time_s: float = LOAD_STEP_TIME_S
    ga_population: int = 40
    ga_generations: int = 30
    ga_seed: int = 0
    n_tune: int = 8
    tuning_seed: int = 0
    n_holdout: int = 500
    holdout_seed: int = 1
    pareto_population: int = 40
    pareto_generations: int = 30
    pareto_seed: int = 0
    workers: int = 1

    def replace(self, **changes) -> BeyondConfig:
        return dataclasses.replace(self, **changes)

    def ga_settings(self, model: Model) -> GASettings:
        """The GA of the tuning studies: the model's ``[ga]`` (bounds, reading) at this budget."""
        return GASettings.from_model(model, population=self.ga_population, generations=self.ga_generations)

    def pareto_settings(self, model: Model) -> GASettings:
        return GASettings.from_model(model, population=self.pareto_population, generations=self.pareto_generations)


FULL = BeyondConfig()
CONFIG_DESCRIPTIONS = {
    "lc_horizon_s": "limit cycles: simulated time, s", "lc_window_s": "limit cycles: measuring window at the end, s",
    "map_size": "limit-cycle map: points per axis", "map_variants": "limit-cycle map: variants",
    "backlash_sweep": "backlash sweep: start, stop, step, deg", "plant_factors": "plant sweeps: factors low, high, count",
    "gain_scales": "heat map: gain scales low, high, count", "mc_samples": "Monte Carlo: samples",
    "mc_spread": "Monte Carlo: relative half-width", "mc_seed": "Monte Carlo: seed",
    "load_step_nm": "load step, N m", "load_step_time_s": "load step time, s",
    "ga_population": "tuning GA: population", "ga_generations": "tuning GA: generations", "ga_seed": "tuning GA: seed",
    "n_tune": "robust GA: plants in the tuning sample", "tuning_seed": "robust GA: seed of the tuning sample",
    "n_holdout": "held-out plants", "holdout_seed": "seed of the held-out sample",
    "pareto_population": "NSGA-II: population", "pareto_generations": "NSGA-II: generations",
    "pareto_seed": "NSGA-II: seed", "workers": "Monte Carlo: processes",
}


def config_table(config: BeyondConfig, model: Model) -> pd.DataFrame:
    """The configuration as ``name, value, description`` (value as text), plus the load's steady torque.

    ``steady_torque_nm`` is ``(bm + bl) r0``: the motor torque at the steady speed, N m.
    """
    rows = [{"name": f.name, "value": _text(getattr(config, f.name)), "description": CONFIG_DESCRIPTIONS[f.name]}
            for f in dataclasses.fields(config)]
    rows.append({"name": "steady_torque_nm", "value": _text((model.plant.bm + model.plant.bl) * model.r0),
                 "description": "motor torque at the steady speed, (bm + bl) r0, N m"})
    return pd.DataFrame(rows)


def _text(v) -> str:
    return ", ".join(map(_text, v)) if isinstance(v, (tuple, list)) else f"{v:g}" if isinstance(v, float) else str(v)


# ------------------------------------------------------------------------------------------------------ gain sets

def gain_sets(model: Model, best: pd.DataFrame, variants=VARIANTS) -> pd.DataFrame:
    """Table 3's gains and each variant's reproduced optimum (``best_known``; absent variants: Table 3 only).

    Columns: ``variant``, ``gains`` (:data:`TABLE3` or :data:`OPTIMUM`), ``kp, ki, kp1, kd1``.
    """
    bk = best.set_index("variant")
    rows = []
    for v in variants:
        rows.append({"variant": v, "gains": TABLE3, **dict(zip(GENES, map(float, model.published_gains)))})
        if v in bk.index:
            rows.append({"variant": v, "gains": OPTIMUM, **{g: float(bk.loc[v, g]) for g in GENES}})
    return pd.DataFrame(rows)


def sets_of(sets: pd.DataFrame, variant: str) -> dict[str, np.ndarray]:
    """Name -> (kp, ki, kp1, kd1) of one variant's gain sets."""
    d = sets[sets["variant"] == variant]
    return {r["gains"]: r[list(GENES)].to_numpy(float) for _, r in d.iterrows()}


def _per_variant(sets: pd.DataFrame, table) -> pd.DataFrame:
    """``table(variant, {name: gains})`` for each variant, stacked with ``variant`` as the first column."""
    frames = []
    for v in sets["variant"].unique():
        df = table(v, sets_of(sets, v))
        df.insert(0, "variant", v)
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


# -------------------------------------------------------------------------------------------------------- margins

def margins_table(model: Model, sets: pd.DataFrame) -> pd.DataFrame:
    """Contact-loop margins with the delay exact (:func:`study.frequency.margins`) beside Pade(5) (:func:`study.linear.margins`).

    Columns: ``variant, gains``, gains, ``stable_linear``, the exact-delay
    :data:`study.frequency.MARGIN_KEYS` (dB, deg, rad/s, s, ``sensitivity_peak`` -), the Pade(5) ones
    with the suffix ``_pade`` (no sensitivity peak), and ``phase_margin_diff_deg``,
    ``gain_margin_diff_db`` (exact minus Pade). NaN for a linearly unstable loop.
    """
    rows = []
    for _, s in sets.iterrows():
        g = s[list(GENES)].to_numpy(float)
        stable = bool(linear.max_real_poles(model.plant, s["variant"], g[None, :])[0] < 0)
        exact = frequency.margins(model.plant, s["variant"], g) if stable else dict.fromkeys(frequency.MARGIN_KEYS, math.nan)
        pade = linear.margins(model.plant, s["variant"], g) if stable else {}
        row = {**s.to_dict(), "stable_linear": stable, **exact}
        for k in frequency.MARGIN_KEYS[:5]:
            row[f"{k}_pade"] = pade.get(k, math.nan)
        row["phase_margin_diff_deg"] = row["phase_margin_deg"] - row["phase_margin_deg_pade"]
        row["gain_margin_diff_db"] = row["gain_margin_db"] - row["gain_margin_db_pade"]
        rows.append(row)
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------------- limit cycles

def limit_cycle_table(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL) -> pd.DataFrame:
    """Describing-function prediction against a long exact simulation, each gain set at the model's backlash.

    Columns: ``variant, gains``, gains, ``n_predicted`` (cycles of the harmonic balance),
    ``n_predicted_stable``, ``predicted_frequency_rad_s``, ``predicted_amplitude_rad`` (the smallest
    stable cycle; NaN if none), ``simulated_sustained``, ``simulated_frequency_rad_s``,
    ``simulated_amplitude_rad`` (NaN unless sustained), ``diverged``, ``window_start_s``,
    ``window_end_s``, ``class`` (:data:`study.limit_cycle.MAP_CLASSES`), ``frequency_error_pct``,
    ``amplitude_error_pct`` (predicted against simulated, where both exist).
    """
    rows = []
    for _, s in sets.iterrows():
        g = tuple(s[list(GENES)].to_numpy(float))
        cycles = lc.predict_limit_cycles(model, s["variant"], g)
        stable = [c for c in cycles if c.stable]
        first = min(stable, key=lambda c: c.amplitude_rad) if stable else None
        sim = lc.measure_limit_cycle(model, s["variant"], g, horizon=config.lc_horizon_s, window=config.lc_window_s)
        pf, pa = (first.frequency_rad_s, first.amplitude_rad) if first else (math.nan, math.nan)
        sf, sa = (sim.frequency_rad_s, sim.amplitude_rad) if sim.sustained else (math.nan, math.nan)
        rows.append({**s.to_dict(), "n_predicted": len(cycles), "n_predicted_stable": len(stable),
                     "predicted_frequency_rad_s": pf, "predicted_amplitude_rad": pa,
                     "simulated_sustained": sim.sustained, "simulated_frequency_rad_s": sf,
                     "simulated_amplitude_rad": sa, "diverged": sim.diverged, "window_start_s": sim.window_s[0],
                     "window_end_s": sim.window_s[1], "class": lc.classify(bool(stable), sim.sustained),
                     "frequency_error_pct": 100 * (pf / sf - 1), "amplitude_error_pct": 100 * (pa / sa - 1)})
    return pd.DataFrame(rows)


def limit_cycle_map_table(model: Model, config: BeyondConfig = FULL) -> pd.DataFrame:
    """:func:`study.limit_cycle.limit_cycle_map` of each variant of ``config.map_variants`` (kp1, kd1: Table 3's).

    Columns: ``variant``, then the map's (``kp, ki, predicted, simulated, class, contact_stable,
    diverged``, predicted and simulated frequency and amplitude).
    """
    pub = model.published_gains
    axis = np.geomspace(*lc.MAP_SPAN, config.map_size)
    frames = []
    for v in config.map_variants:
        df = lc.limit_cycle_map(model, v, kp=pub[0] * axis, ki=pub[1] * axis, horizon=config.lc_horizon_s,
                                window=config.lc_window_s)
        df.insert(0, "variant", v)
        frames.append(df)
    return pd.concat(frames, ignore_index=True)


# ------------------------------------------------------------------------------------------------------ robustness

def backlash_values(config: BeyondConfig) -> np.ndarray:
    start, stop, step = config.backlash_sweep
    return rb.parse_sweep(f"{rb.BACKLASH}={start!r}:{stop!r}:{step!r}")[1]


def backlash_sweep_table(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL) -> pd.DataFrame:
    """Each gain set over the backlash sizes of ``config.backlash_sweep`` (:func:`study.robustness.sweep`).

    Columns: ``variant, backlash_deg, gains``, :data:`SWEEP_COLUMNS`.
    """
    values = backlash_values(config)
    return _per_variant(sets, lambda v, g: rb.sweep(model, v, g, rb.BACKLASH, values)[
        ["backlash_deg", "gains", *SWEEP_COLUMNS]])


def backlash_limit_table(model: Model, sets: pd.DataFrame, sweep: pd.DataFrame) -> pd.DataFrame:
    """The backlash (deg) at which each gain set first breaks the overshoot limit, refined on the sweep's brackets.

    Columns: ``variant, gains``, gains, ``limit_backlash_deg`` (``inf``: met on the whole sweep; the
    sweep's start: not met even there), ``overshoot_at_model_pct`` (at the model's backlash, from the
    sweep; NaN if it is not on the grid).
    """
    rows = []
    for _, s in sets.iterrows():
        d = sweep[(sweep["variant"] == s["variant"]) & (sweep["gains"] == s["gains"])]
        g = s[list(GENES)].to_numpy(float)
        sc = Scenario.from_model(model, variant=s["variant"])
        at = d.loc[np.isclose(d["backlash_deg"], model.backlash_deg), "overshoot_pct"]
        rows.append({**s.to_dict(), "limit_backlash_deg": rb.limit_on_sweep(model, sc, g, d),
                     "overshoot_at_model_pct": float(at.iloc[0]) if len(at) else math.nan})
    return pd.DataFrame(rows)


def plant_factors(config: BeyondConfig) -> np.ndarray:
    lo, hi, n = config.plant_factors
    return np.array([float(f"{f:.6g}") for f in np.geomspace(lo, hi, int(n))])


def nominal_value(model: Model, name: str) -> float:
    """The nominal value of a swept plant quantity (``inertia-ratio``: Jl/Jm)."""
    P = model.plant
    return P.Jl / P.Jm if name == rb.INERTIA_RATIO else float(P.as_dict()[name])


def plant_sweep_table(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL) -> pd.DataFrame:
    """Each gain set over factors of the nominal Jl/Jm (total inertia kept), k and Td.

    Columns: ``variant, parameter`` (:data:`PLANT_SWEEPS`), ``factor`` (value / nominal), ``value``
    (-, N m/rad, s), ``gains``, :data:`SWEEP_COLUMNS`.
    """
    factors = plant_factors(config)
    frames = []
    for name in PLANT_SWEEPS:
        values = factors * nominal_value(model, name)

        def one(v, g, name=name, values=values):
            df = rb.sweep(model, v, g, name, values)
            col = rb.column_name(name)
            out = pd.DataFrame({"parameter": name, "factor": np.repeat(factors, len(g)), "value": df[col]})
            return pd.concat([out, df[["gains", *SWEEP_COLUMNS]]], axis=1)

        frames.append(_per_variant(sets, one))
    return pd.concat(frames, ignore_index=True)


def backlash_gain_map_table(model: Model, config: BeyondConfig = FULL, variant: str = "pi") -> pd.DataFrame:
    """:func:`study.robustness.backlash_gain_map` of Table 3's gains: backlash sweep x common gain scale.

    Columns: ``backlash_deg, gain_scale, gains``, :data:`SWEEP_COLUMNS`.
    """
    lo, hi, n = config.gain_scales
    scales = [float(f"{s:.4g}") for s in np.geomspace(lo, hi, int(n))]
    df = rb.backlash_gain_map(model, variant, None, backlash_values(config), scales)
    return df[["backlash_deg", "gain_scale", "gains", *SWEEP_COLUMNS]]


def monte_carlo_table(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL) -> pd.DataFrame:
    """The seeded Monte Carlo of Table 1 (:func:`study.robustness.monte_carlo`) for each variant's gain sets.

    Every variant meets the same plants (one seed). Columns: ``variant, sample``, the sampled
    :data:`study.robustness.PLANT_PARAMS` (SI), ``gains``, :data:`MC_COLUMNS`.
    """
    keep = ["sample", *rb.PLANT_PARAMS, "gains", *MC_COLUMNS]
    return _per_variant(sets, lambda v, g: rb.monte_carlo(model, v, g, config.mc_samples, config.mc_spread,
                                                          config.mc_seed, workers=config.workers)[keep])


def monte_carlo_summary_table(mc: pd.DataFrame) -> pd.DataFrame:
    """:func:`study.robustness.summarise_monte_carlo` per variant: ``variant``, then its columns (shares, ITAE, overshoot)."""
    frames = []
    for v, d in mc.groupby("variant", sort=False):
        s = rb.summarise_monte_carlo(d)
        s.insert(0, "variant", v)
        frames.append(s)
    return pd.concat(frames, ignore_index=True)


# ---------------------------------------------------------------------------------------------- load disturbance

def load_scenario(model: Model, variant: str, config: BeyondConfig = FULL) -> Scenario:
    return Scenario.from_model(model, variant=variant, load_step_nm=config.load_step_nm,
                               load_step_time_s=config.load_step_time_s)


def load_step_table(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL) -> pd.DataFrame:
    """The step response with a load-torque step (:attr:`BeyondConfig.load_step_nm` at ``load_step_time_s``).

    Columns: ``variant, gains``, gains, ``load_step_nm, load_step_time_s``, :data:`METRIC_COLUMNS`, the
    recovery metrics :data:`study.metrics.LOAD_METRIC_KEYS` (``load_dip_pct`` %, ``load_dip_time_s`` s,
    ``recovery_time_s`` s from the step to within 2 %, ``iae_load`` rad), ``peak_motor_torque_nm``.
    """
    from ..metrics import LOAD_METRIC_KEYS

    rows = []
    for _, s in sets.iterrows():
        r = simulate(model, gains=s[list(GENES)].to_numpy(float), scenario=load_scenario(model, s["variant"], config))
        m = {k: math.nan if r.metrics[k] is None else r.metrics[k] for k in (*METRIC_COLUMNS, *LOAD_METRIC_KEYS)}
        rows.append({**s.to_dict(), "load_step_nm": config.load_step_nm, "load_step_time_s": config.load_step_time_s,
                     **m, "peak_motor_torque_nm": float(np.max(np.abs(r.Tm)))})
    return pd.DataFrame(rows)


def fig_load_step(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL, before_s: float = 0.25):
    """The load speed ``wl`` around the load step, one line per gain set; the 2 % band about ``r0`` shaded."""
    t0 = config.load_step_time_s
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 4.0), constrained_layout=True)
        r0 = model.r0
        ax.axhspan(0.98 * r0, 1.02 * r0, color="0.92", lw=0, label="within 2 % of $r_0$")
        ax.axvline(t0, color="0.4", lw=0.8, ls=":", label=f"load step {config.load_step_nm:g} N m")
        for i, (_, s) in enumerate(sets.iterrows()):
            r = simulate(model, gains=s[list(GENES)].to_numpy(float), scenario=load_scenario(model, s["variant"], config))
            sel = r.t >= t0 - before_s
            ax.plot(r.t[sel], r.wl[sel], color=f"C{i % 10}", ls="-" if s["gains"] == TABLE3 else "--", lw=1.1,
                    label=f"{s['variant']}, {SET_LABELS[s['gains']]}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("load speed $w_l$ (rad/s)")
        ax.set_title("Recovery of the load speed from a load-torque step")
        ax.legend(fontsize=7, ncol=2)
    return fig


# -------------------------------------------------------------------------------------------------------- tuning

def robust_tuning_table(model: Model, sets: pd.DataFrame, config: BeyondConfig = FULL,
                        variant: str = TUNING_VARIANT) -> pd.DataFrame:
    """Nominal against robust (mean, worst ITAE) GA tuning, and the named sets, on a held-out sample.

    :func:`study.robust_tuning.robust_vs_nominal` at the budget of ``config``; Table 3's gains and the
    campaign optimum ride along. Columns: ``variant``, :data:`study.robust_tuning.HOLDOUT_COLUMNS`,
    ``tuned_objective``, ``n_simulations``, ``wall_s``.
    """
    others = {SET_LABELS[k]: g for k, g in sets_of(sets, variant).items()}
    df = rt.robust_vs_nominal(model, variant, config.ga_settings(model), config.ga_seed, config.n_tune,
                              config.tuning_seed, config.n_holdout, config.holdout_seed, config.mc_spread,
                              others=others)
    df.insert(0, "variant", variant)
    return df


def margin_cost_table(model: Model, config: BeyondConfig = FULL, variant: str = TUNING_VARIANT) -> pd.DataFrame:
    """The ITAE optimum under each of :data:`MARGIN_LIMITS` (:func:`study.robust_tuning.margin_cost`).

    Margins by Pade(5) (:func:`study.robust_tuning.loop_margins`), which agree with the exact delay
    (``beyond_margins``). Columns: ``variant``, those of ``margin_cost``, ``itae_cost_pct`` (ITAE above
    the unconstrained run's, %).
    """
    df = rt.margin_cost(model, variant, MARGIN_LIMITS, config.ga_settings(model), config.ga_seed)
    base = float(df.loc[df["name"] == "unconstrained", "itae"].iloc[0])
    df["itae_cost_pct"] = 100 * (df["itae"] / base - 1)
    df.insert(0, "variant", variant)
    return df


def pareto_tables(model: Model, sets: pd.DataFrame, margin_cost: pd.DataFrame, config: BeyondConfig = FULL,
                  variant: str = TUNING_VARIANT) -> tuple[pd.DataFrame, pd.DataFrame]:
    """NSGA-II fronts of ITAE against overshoot and against delay margin, with named gain sets placed.

    Returns ``(front, points)``. ``front``: ``variant, front`` (:data:`study.pareto.FRONTS`' keys),
    then :data:`study.pareto.FRONT_COLUMNS`, ``n_evaluated``, ``n_feasible``. ``points``: ``variant,
    front``, then :data:`study.pareto.PLACE_COLUMNS`, for Table 3's gains, the campaign optimum and the
    margin-constrained optimum (:data:`CONSTRAINED_POINT`).
    """
    named = {SET_LABELS[k]: g for k, g in sets_of(sets, variant).items()}
    c = margin_cost[margin_cost["name"] == CONSTRAINED_POINT]
    if len(c):
        named[CONSTRAINED_POINT] = c[list(GENES)].to_numpy(float)[0]
    points = po.point_metrics(model, variant, named)
    fronts, placed = [], []
    for against in po.FRONTS:
        f = po.pareto_front(model, variant, against, config.pareto_settings(model), config.pareto_seed)
        f.insert(0, "front", against)
        f["n_evaluated"], f["n_feasible"] = f.attrs["n_evaluated"], f.attrs["n_feasible"]
        p = po.place_on_front(f, points, against)
        p.insert(0, "front", against)
        fronts.append(f)
        placed.append(p)
    front, points = pd.concat(fronts, ignore_index=True), pd.concat(placed, ignore_index=True)
    front.insert(0, "variant", variant)
    points.insert(0, "variant", variant)
    return front, points


# --------------------------------------------------------------------------------------------------- the stage

def read_best_known(tables_dir: Path) -> pd.DataFrame:
    """``best_known.csv`` of the tables stage (a StudyError naming it when missing)."""
    path = Path(tables_dir) / "best_known.csv"
    if not path.exists():
        raise StudyError(f"missing input {path}: the beyond stage takes each variant's optimum from the tables stage; "
                         "run `make report` (it builds the stages in order)")
    return pd.read_csv(path)


def build_tables(model: Model, tables_dir: Path, config: BeyondConfig = FULL) -> dict[str, pd.DataFrame]:
    """Every ``beyond_*`` table (:data:`TABLE_NAMES`), computed; nothing written."""
    sets = gain_sets(model, read_best_known(tables_dir))
    out = {"config": config_table(config, model), "gain_sets": sets, "margins": margins_table(model, sets),
           "limit_cycles": limit_cycle_table(model, sets, config),
           "limit_cycle_map": limit_cycle_map_table(model, config),
           "backlash_sweep": backlash_sweep_table(model, sets, config)}
    out["backlash_limit"] = backlash_limit_table(model, sets, out["backlash_sweep"])
    out["plant_sweeps"] = plant_sweep_table(model, sets, config)
    out["backlash_gain_map"] = backlash_gain_map_table(model, config)
    out["monte_carlo"] = monte_carlo_table(model, sets, config)
    out["monte_carlo_summary"] = monte_carlo_summary_table(out["monte_carlo"])
    out["load_step"] = load_step_table(model, sets, config)
    out["robust_tuning"] = robust_tuning_table(model, sets, config)
    out["margin_cost"] = margin_cost_table(model, config)
    out["pareto_front"], out["pareto_points"] = pareto_tables(model, sets, out["margin_cost"], config)
    return out


def _labelled(df: pd.DataFrame) -> pd.DataFrame:
    """The table with ``gains`` as ``variant, Table 3`` / ``variant, optimum`` (one line per set in a figure)."""
    out = df.copy()
    out["gains"] = [f"{v}, {SET_LABELS[g]}" for v, g in zip(out["variant"], out["gains"])]
    return out


def figure_names(config: BeyondConfig = FULL) -> list[str]:
    """The figures :func:`build_figures` writes (each as PNG and SVG)."""
    return ([f"beyond_limit_cycle_map_{v}" for v in config.map_variants]
            + ["beyond_describing_function", "beyond_backlash_sweep"]
            + [f"beyond_sweep_{rb.column_name(p)}" for p in PLANT_SWEEPS]
            + ["beyond_backlash_gain_map"] + [f"beyond_monte_carlo_{v}" for v in VARIANTS]
            + ["beyond_load_step", "beyond_pareto_overshoot", "beyond_pareto_delay_margin"])


def build_figures(model: Model, t: dict[str, pd.DataFrame], out: Path, config: BeyondConfig = FULL) -> list[Path]:
    """Draw the beyond figures (:func:`figure_names`) from the tables ``t``."""
    limit = rb.overshoot_limit_pct(model)
    sets = t["gain_sets"]
    paths = []
    for v in config.map_variants:
        opt = sets[(sets.variant == v) & (sets.gains == OPTIMUM)]
        pts = [(f"{v} optimum", float(r.kp), float(r.ki)) for r in opt.itertuples()]
        m = t["limit_cycle_map"][t["limit_cycle_map"]["variant"] == v]
        paths += save(lf.fig_limit_cycle_map(m, model, pts, title=f"limit cycles over (kp, ki), {v}"), out,
                      f"beyond_limit_cycle_map_{v}")
    _, g = describing_function_case(sets, t["limit_cycle_map"])
    paths += save(lf.fig_describing_function_nyquist(model, TUNING_VARIANT, g), out, "beyond_describing_function")
    bl = t["backlash_limit"]
    limit_at = {f"{r.variant}, {SET_LABELS[r.gains]}": r.limit_backlash_deg for r in bl.itertuples()}
    paths += save(rf.fig_sweep(_labelled(t["backlash_sweep"]), rb.BACKLASH, limit, limit_at=limit_at), out,
                  "beyond_backlash_sweep")
    ps = t["plant_sweeps"]
    for p in PLANT_SWEEPS:
        d = _labelled(ps[ps["parameter"] == p]).rename(columns={"value": rb.column_name(p)})
        paths += save(rf.fig_sweep(d, p, limit), out, f"beyond_sweep_{rb.column_name(p)}")
    paths += save(rf.fig_heatmap(t["backlash_gain_map"], "backlash_deg", "gain_scale", "overshoot_pct", limit,
                                 marks={"Table 3": (model.backlash_deg, 1.0)}), out, "beyond_backlash_gain_map")
    mc = t["monte_carlo"]
    for v in VARIANTS:
        paths += save(rf.fig_monte_carlo(_labelled(mc[mc["variant"] == v]), limit), out, f"beyond_monte_carlo_{v}")
    paths += save(fig_load_step(model, sets, config), out, "beyond_load_step")
    for against in po.FRONTS:
        f = t["pareto_front"][t["pareto_front"]["front"] == against]
        p = t["pareto_points"][t["pareto_points"]["front"] == against]
        paths += save(tf.fig_pareto(f, p, against, limit, title=f"{TUNING_VARIANT}: ITAE against {against}"), out,
                      f"beyond_pareto_{against.replace('-', '_')}")
    return paths


def describing_function_case(gain_sets: pd.DataFrame, lc_map: pd.DataFrame) -> tuple[str, tuple]:
    """The gain set of the describing-function figure: ``(label, gains)``.

    The :data:`TUNING_VARIANT` map's cell nearest Table 3's (in log distance) where both the describing
    function and the simulation see a cycle, kp1 and kd1 Table 3's; without one, the variant's optimum
    (Table 3's gains if there is none).
    """
    d = lc_map[(lc_map["variant"] == TUNING_VARIANT) & (lc_map["class"] == "both")]
    pub = gain_sets[(gain_sets.variant == TUNING_VARIANT) & (gain_sets.gains == TABLE3)][list(GENES)].to_numpy(float)[0]
    if len(d):
        dist = np.log(d["kp"].to_numpy(float) / pub[0]) ** 2 + np.log(d["ki"].to_numpy(float) / pub[1]) ** 2
        r = d.iloc[int(np.argmin(dist))]
        return (f"{TUNING_VARIANT}, kp {r['kp']:.4g}, ki {r['ki']:.4g} (a cell of the map where both see a cycle)",
                (float(r["kp"]), float(r["ki"]), float(pub[2]), float(pub[3])))
    opt = gain_sets[(gain_sets.variant == TUNING_VARIANT) & (gain_sets.gains == OPTIMUM)]
    if len(opt):
        return f"{TUNING_VARIANT}, optimum", tuple(opt[list(GENES)].to_numpy(float)[0])
    return f"{TUNING_VARIANT}, Table 3", tuple(pub)


def build_beyond(model: Model, results: Path, tables_dir: Path, out_tables: Path, out_figures: Path,
                 config: BeyondConfig = FULL) -> dict[str, pd.DataFrame]:
    """Run every analysis; write ``out_tables/beyond_<name>.csv`` (:data:`TABLE_NAMES`) and the figures.

    ``results`` (the campaigns) is not read: the optima come from ``tables_dir/best_known.csv``. Each
    file is replaced atomically; a failure leaves the previous files as they were.
    """
    t = build_tables(model, Path(tables_dir), config)
    out_tables = Path(out_tables)
    for name, df in t.items():
        atomic_write(out_tables / f"beyond_{name}.csv", lambda tmp, df=df: df.to_csv(tmp, index=False), make_dirs=True)
    build_figures(model, t, Path(out_figures), config)
    return t

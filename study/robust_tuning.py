"""Robust and margin-constrained tuning (issue 9, item 3): objectives that plug into the GA, and a hold-out check.

The GA (:func:`study.ga.run_ga`) and the baselines (:func:`study.optimizers.run_optimizer`)
use three things of their objective ``f``, the :class:`TuningObjective` protocol:

- ``f(G)``: ``G`` of shape (n, 4), one gain set ``(kp, ki, kp1, kd1)`` per row, returns ``J`` of shape (n,),
  finite, lower is better;
- ``f.metrics(g)``: a dict with at least ``itae`` and ``overshoot_pct`` of an evaluated gain set
  (recorded in the run's history);
- ``f.n_simulations``: simulations so far (the budget's unit).

:class:`study.objective.CachedObjective` is one (one plant). This module adds

- :class:`RobustObjective`: the same J over a seeded sample of plants
  (:func:`study.robustness.sample_plants`). ``J = mean`` (or ``max``, the
  ``worst`` statistic) of the per-plant ITAE when the overshoot limit holds on
  every sample; otherwise the largest per-plant J, i.e. the penalties of
  :class:`study.objective.Objective` on the worst sample (``penalty_unstable``
  if any sample is unstable, else ``penalty_infeasible`` plus the largest
  overshoot excess).
- :class:`MarginObjective`: ITAE on the nominal plant subject to a phase
  margin, gain margin or sensitivity-peak limit (:class:`MarginLimits`) of the
  contact loop. A stable gain set that breaks a margin limit gets
  ``penalty_infeasible`` plus its relative shortfall (finite, capped), so it
  never beats a feasible one and is never ranked with the unstable ones.
- :func:`compare_on_holdout`: ITAE, overshoot and feasibility statistics of
  named gain sets on a fresh sample of plants (a seed other than the tuning
  sample's), as a tidy DataFrame.

The margins are those of :func:`study.linear.margins` (transport delay by a
Pade approximant) plus the sensitivity peak ``Ms = 1 / min|1 + L(jw)|`` of the
same loop. Every function takes the margins function as an argument
(``margins_of``), so :func:`study.frequency.margins` (the delay exact, about
ten times slower) can take its place.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import control as ct
import numpy as np
import pandas as pd

from . import linear
from .errors import StudyError
from .ga import GASettings, run_ga
from .model_spec import Model
from .objective import GENES, CachedObjective, Objective
from .robustness import DEFAULT_SPREAD, sample_plants
from .scenario import Scenario, check_choice, check_number
from .simulation import check_gains, evaluate

STATISTICS = ("mean", "worst")  # of the per-plant ITAE over the tuning sample
MAX_SHORTFALL = 1e3  # cap of a margin shortfall (relative), so that J stays finite and below penalty_unstable
MARGIN_KEYS = ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "sensitivity_peak",
               "gain_crossover_rad_s", "phase_crossover_rad_s")
HOLDOUT_COLUMNS = ("name", *GENES, "n_samples", "itae_mean", "itae_median", "itae_p95", "itae_worst",
                   "overshoot_pct_mean", "overshoot_pct_worst", "share_stable", "share_feasible")


class TuningObjective(Protocol):
    """What :func:`study.ga.run_ga` and :func:`study.optimizers.run_optimizer` need of an objective."""

    n_simulations: int

    def __call__(self, G: np.ndarray) -> np.ndarray: ...

    def metrics(self, g: np.ndarray) -> dict: ...


# --------------------------------------------------------------------------- robust objective


def robust_value(J: np.ndarray, statistic: str, objective: Objective) -> np.ndarray:
    """Aggregate per-plant objective values into the robust J.

    Parameters
    ----------
    J : ndarray, shape (n_samples, n)
        :class:`~study.objective.Objective` values of ``n`` gain sets on each sampled plant.
    statistic : {'mean', 'worst'}
        Mean or maximum of the per-plant ITAE (used when every sample is feasible).
    objective : Objective
        Its penalties tell feasible values apart.

    Returns
    -------
    ndarray, shape (n,)
        The statistic of ``J`` over the samples where all are feasible (there ``J`` is the ITAE),
        else the largest ``J`` (the penalty of the worst sample).
    """
    check_choice("robust statistic", statistic, STATISTICS)
    J = np.atleast_2d(np.asarray(J, dtype=float))
    all_feasible = objective.feasible(J).all(axis=0)
    stat = J.mean(axis=0) if statistic == "mean" else J.max(axis=0)
    return np.where(all_feasible, stat, J.max(axis=0))


@dataclass
class RobustObjective:
    """The GA's objective over a sample of plants (one :class:`~study.objective.CachedObjective` each).

    Attributes
    ----------
    per_plant : tuple of CachedObjective
        One per sampled plant, same scenario and :class:`~study.objective.Objective`.
    statistic : {'mean', 'worst'}
        See :func:`robust_value`.
    seed : int or None
        Seed of the plant sample (recorded so that a hold-out sample can avoid it).
    """

    per_plant: tuple
    statistic: str = "mean"
    seed: int | None = None

    def __post_init__(self):
        check_choice("robust statistic", self.statistic, STATISTICS)
        if not self.per_plant:
            raise StudyError("a robust objective needs at least one plant")
        self.per_plant = tuple(self.per_plant)

    @classmethod
    def for_sample(cls, model: Model, n: int, spread: float = DEFAULT_SPREAD, seed: int = 0, statistic: str = "mean",
                   engine="exact", **scenario) -> RobustObjective:
        """The robust objective on ``n`` plants of :func:`~study.robustness.sample_plants` (``spread``, ``seed``).

        ``scenario`` overrides the model's defaults (``variant``, ``backlash_deg``, ...); the overshoot
        limit and the penalties are the model's (:meth:`Objective.from_model`).
        """
        sc = Scenario.from_model(model, **scenario)
        objective = Objective.from_model(model)
        plants = sample_plants(model, n, spread=spread, seed=seed)
        return cls(tuple(CachedObjective(m, sc, objective, engine=engine) for m in plants), statistic, seed)

    @property
    def objective(self) -> Objective:
        return self.per_plant[0].objective

    @property
    def n_simulations(self) -> int:
        """Simulations so far: distinct gain sets times plants (pole-rejected ones included, as the GA counts)."""
        return sum(f.n_simulations for f in self.per_plant)

    def per_sample(self, G) -> np.ndarray:
        """J of each gain set on each plant, shape (n_samples, n)."""
        G = np.atleast_2d(np.asarray(G, dtype=float))
        return np.stack([f(G) for f in self.per_plant])

    def __call__(self, G) -> np.ndarray:
        return robust_value(self.per_sample(G), self.statistic, self.objective)

    def metrics(self, g) -> dict:
        """Robust metrics of an evaluated gain set.

        ``itae`` is the objective's statistic of the per-plant ITAE (NaN if a plant was unstable),
        ``itae_mean``, ``itae_worst``; ``overshoot_pct`` the worst overshoot, ``overshoot_pct_mean``;
        ``stable`` on every plant; ``n_samples`` and ``n_feasible`` (plants meeting the limit).
        """
        g = np.asarray(g, dtype=float)
        recs = [f.metrics(g) for f in self.per_plant]
        itae = np.array([r["itae"] for r in recs], float)
        os_ = np.array([r["overshoot_pct"] for r in recs], float)
        J = self.per_sample(g[None, :])[:, 0]  # cached: no new simulation
        return {
            "itae": float(itae.mean() if self.statistic == "mean" else itae.max()),
            "itae_mean": float(itae.mean()), "itae_worst": float(itae.max()),
            "overshoot_pct": float(os_.max()), "overshoot_pct_mean": float(os_.mean()),
            "stable": bool(all(r["stable"] for r in recs)),
            "n_samples": len(recs), "n_feasible": int(self.objective.feasible(J).sum()),
        }


# --------------------------------------------------------------------------- margins


def loop_margins(plant, variant: str, gains) -> dict:
    """Margins of the contact loop: :func:`study.linear.margins` plus the sensitivity peak.

    Returns
    -------
    dict
        ``gain_margin_db`` (dB), ``phase_margin_deg`` (deg), ``delay_margin_s`` (s), the crossover
        frequencies (rad/s) and ``sensitivity_peak`` ``Ms = max |1 / (1 + L(jw))|`` (-), delay by Pade.
    """
    out = linear.margins(plant, variant, gains)
    if "sensitivity_peak" not in out:  # linear.margins does not report it (yet): from python-control's stability margin
        sm = ct.stability_margins(linear.open_loop(plant, variant, gains))[2]
        out["sensitivity_peak"] = float(1.0 / sm) if sm > 0 else float("inf")
    return out


@dataclass(frozen=True)
class MarginLimits:
    """Margin constraints of the contact loop; ``None`` leaves one out.

    Attributes
    ----------
    phase_margin_deg : float, optional
        Minimum phase margin, deg (> 0).
    gain_margin_db : float, optional
        Minimum gain margin, dB (> 0).
    sensitivity_peak : float, optional
        Maximum sensitivity peak ``Ms`` (>= 1).
    """

    phase_margin_deg: float | None = None
    gain_margin_db: float | None = None
    sensitivity_peak: float | None = None

    def __post_init__(self):
        for name in ("phase_margin_deg", "gain_margin_db", "sensitivity_peak"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, check_number(f"margin limit {name}", v, positive=True))
        if self.sensitivity_peak is not None and self.sensitivity_peak < 1.0:
            raise StudyError(f"the sensitivity-peak limit must be >= 1 (Ms >= 1 for a proper loop), got {self.sensitivity_peak}")

    def label(self) -> str:
        """E.g. ``PM >= 30 deg, Ms <= 2`` (``unconstrained`` when no limit is set)."""
        parts = []
        if self.phase_margin_deg is not None:
            parts.append(f"PM >= {self.phase_margin_deg:g} deg")
        if self.gain_margin_db is not None:
            parts.append(f"GM >= {self.gain_margin_db:g} dB")
        if self.sensitivity_peak is not None:
            parts.append(f"Ms <= {self.sensitivity_peak:g}")
        return ", ".join(parts) or "unconstrained"

    def shortfall(self, margins: dict) -> float:
        """Sum of the relative violations of the limits (0 when all hold), capped at :data:`MAX_SHORTFALL`.

        A NaN margin counts as the cap; an infinite phase or gain margin (no crossover) holds.
        """
        terms = []
        if self.phase_margin_deg is not None:
            terms.append((self.phase_margin_deg - margins["phase_margin_deg"]) / self.phase_margin_deg)
        if self.gain_margin_db is not None:
            terms.append((self.gain_margin_db - margins["gain_margin_db"]) / self.gain_margin_db)
        if self.sensitivity_peak is not None:
            terms.append((margins["sensitivity_peak"] - self.sensitivity_peak) / self.sensitivity_peak)
        t = np.array(terms, float)
        t = np.where(np.isnan(t), MAX_SHORTFALL, np.maximum(t, 0.0))
        return float(min(t.sum(), MAX_SHORTFALL))


@dataclass
class MarginObjective:
    """ITAE on the nominal plant under the overshoot limit and margin limits (a :class:`TuningObjective`).

    ``J`` is :class:`~study.objective.CachedObjective`'s where the margins hold; a stable gain set
    that breaks one gets ``penalty_infeasible + shortfall`` (added to its overshoot penalty when that
    limit is broken too). Margins are computed once per gain set, only for linearly stable ones.
    """

    base: CachedObjective
    limits: MarginLimits
    margins_of: Callable = loop_margins
    margin_cache: dict = field(default_factory=dict)

    @classmethod
    def for_model(cls, model: Model, limits: MarginLimits, engine="exact", margins_of: Callable = loop_margins,
                  **scenario) -> MarginObjective:
        """The margin objective of ``model`` in the scenario of its defaults and the given overrides.

        ``margins_of(plant, variant, gains) -> dict`` gives the margins: :func:`loop_margins` (Pade
        delay, default) or e.g. :func:`study.frequency.margins` (exact delay, about ten times slower).
        """
        sc = Scenario.from_model(model, **scenario)
        return cls(CachedObjective(model, sc, engine=engine), limits, margins_of)

    @property
    def objective(self) -> Objective:
        return self.base.objective

    @property
    def n_simulations(self) -> int:
        return self.base.n_simulations

    def margins(self, g) -> dict:
        """The margins (:data:`MARGIN_KEYS`) of one gain set on the nominal plant, cached."""
        g = np.asarray(g, dtype=float)
        key = g.tobytes()
        if key not in self.margin_cache:
            self.margin_cache[key] = self.margins_of(self.base.model.plant, self.base.scenario.variant, g)
        return dict(self.margin_cache[key])

    def __call__(self, G) -> np.ndarray:
        G = np.atleast_2d(np.asarray(G, dtype=float))
        J = self.base(G).copy()
        obj = self.objective
        feasible = obj.feasible(J)
        for i in np.flatnonzero(J < obj.penalty_unstable):
            s = self.limits.shortfall(self.margins(G[i]))
            if s > 0:
                J[i] = (obj.penalty_infeasible if feasible[i] else J[i]) + s
        return J

    def metrics(self, g) -> dict:
        """The base metrics and, for a linearly stable gain set, the margins."""
        m = self.base.metrics(g)
        if m["stable"]:
            m.update(self.margins(g))
        return m


# --------------------------------------------------------------------------- hold-out comparison


def holdout_samples(model: Model, variant: str, gains_by_name: dict, n: int, spread: float = DEFAULT_SPREAD, seed: int = 1,
                    tuning_seed: int | None = None, engine="exact", **scenario) -> pd.DataFrame:
    """Every named gain set on each of ``n`` held-out plants: one row per (name, sample).

    Parameters
    ----------
    gains_by_name : dict
        ``name -> (kp, ki, kp1, kd1)``.
    n, spread, seed
        The held-out sample (:func:`~study.robustness.sample_plants`).
    tuning_seed : int, optional
        The tuning sample's seed; a hold-out with the same seed (and so the same plants) is refused.

    Returns
    -------
    pandas.DataFrame
        Columns ``name``, ``sample``, ``kp, ki, kp1, kd1``, ``itae`` (rad s; NaN if unstable or diverged),
        ``overshoot_pct``, ``stable``, ``feasible`` (stable and overshoot below the model's limit).
    """
    if tuning_seed is not None and int(tuning_seed) == int(seed):
        raise StudyError(f"the hold-out sample must not reuse the tuning seed {seed}; pick another --seed")
    if not gains_by_name:
        raise StudyError("no gain sets to compare; give at least one name -> (kp, ki, kp1, kd1)")
    names = list(gains_by_name)
    G = check_gains([gains_by_name[k] for k in names])
    sc = Scenario.from_model(model, variant=variant, **scenario)
    objective = Objective.from_model(model)
    frames = []
    for i, m in enumerate(sample_plants(model, n, spread=spread, seed=seed)):
        df = evaluate(m, gains=G, scenario=sc, engine=engine)
        frames.append(pd.DataFrame({
            "name": names, "sample": i, **{g: G[:, j] for j, g in enumerate(GENES)},
            "itae": df["itae"].to_numpy(float), "overshoot_pct": df["overshoot_pct"].to_numpy(float),
            "stable": df["stable"].to_numpy(bool), "feasible": objective.feasible(objective(df)),
        }))
    return pd.concat(frames, ignore_index=True)


def summarise_holdout(samples: pd.DataFrame) -> pd.DataFrame:
    """Statistics per name of a :func:`holdout_samples` table (columns :data:`HOLDOUT_COLUMNS`).

    ITAE and overshoot statistics are over the stable samples; ``share_stable`` and
    ``share_feasible`` over all of them.
    """
    rows = []
    for name, d in samples.groupby("name", sort=False):
        st = d[d["stable"] & np.isfinite(d["itae"])]
        itae, os_ = st["itae"].to_numpy(float), st["overshoot_pct"].to_numpy(float)
        have = itae.size > 0
        rows.append({
            "name": name, **{g: float(d[g].iloc[0]) for g in GENES}, "n_samples": len(d),
            "itae_mean": itae.mean() if have else np.nan, "itae_median": np.median(itae) if have else np.nan,
            "itae_p95": np.quantile(itae, 0.95) if have else np.nan, "itae_worst": itae.max() if have else np.nan,
            "overshoot_pct_mean": os_.mean() if have else np.nan, "overshoot_pct_worst": os_.max() if have else np.nan,
            "share_stable": float(d["stable"].mean()), "share_feasible": float(d["feasible"].mean()),
        })
    return pd.DataFrame(rows, columns=list(HOLDOUT_COLUMNS))


def compare_on_holdout(model: Model, variant: str, gains_by_name: dict, n: int = 200, spread: float = DEFAULT_SPREAD,
                       seed: int = 1, tuning_seed: int | None = None, engine="exact", **scenario) -> pd.DataFrame:
    """ITAE, overshoot and feasibility statistics of named gain sets on a held-out sample of plants.

    See :func:`holdout_samples` for the arguments and :func:`summarise_holdout` for the columns
    (:data:`HOLDOUT_COLUMNS`, one row per name, in the given order).
    """
    return summarise_holdout(holdout_samples(model, variant, gains_by_name, n, spread, seed, tuning_seed, engine,
                                             **scenario))


# --------------------------------------------------------------------------- studies


def robust_vs_nominal(model: Model, variant: str, settings: GASettings, seed: int = 0, n_tune: int = 8,
                      tuning_seed: int = 0, n_holdout: int = 200, holdout_seed: int = 1, spread: float = DEFAULT_SPREAD,
                      others: dict | None = None, engine="exact", **scenario) -> pd.DataFrame:
    """Tune on the nominal plant and on a sample of plants (mean and worst ITAE); compare on a hold-out sample.

    Parameters
    ----------
    settings : GASettings
        The GA's budget and bounds, the same for the three runs (GA seed ``seed``).
    n_tune, tuning_seed
        The tuning sample of :class:`RobustObjective` (``spread``).
    n_holdout, holdout_seed
        The hold-out sample of :func:`compare_on_holdout` (``holdout_seed != tuning_seed``).
    others : dict, optional
        More named gain sets to put on the hold-out sample (e.g. Table 3's).

    Returns
    -------
    pandas.DataFrame
        :data:`HOLDOUT_COLUMNS` for ``nominal``, ``robust-mean``, ``robust-worst`` and ``others``,
        plus ``tuned_objective`` (J on the tuning plant(s); NaN for ``others``), ``n_simulations``, ``wall_s``.
    """
    if int(holdout_seed) == int(tuning_seed):
        raise StudyError(f"the hold-out sample must not reuse the tuning seed {tuning_seed}")
    sc = dict(variant=variant, **scenario)
    objectives = {
        "nominal": CachedObjective(model, Scenario.from_model(model, **sc), engine=engine),
        **{f"robust-{stat}": RobustObjective.for_sample(model, n_tune, spread, tuning_seed, stat, engine, **sc)
           for stat in STATISTICS},
    }
    runs = {name: run_ga(f, settings, seed) for name, f in objectives.items()}
    gains = {name: r.gains for name, r in runs.items()} | dict(others or {})
    table = compare_on_holdout(model, variant, gains, n_holdout, spread, holdout_seed, tuning_seed, engine, **scenario)
    table["tuned_objective"] = [runs[k].objective if k in runs else np.nan for k in table["name"]]
    table["n_simulations"] = [runs[k].n_simulations if k in runs else 0 for k in table["name"]]
    table["wall_s"] = [runs[k].wall_s if k in runs else np.nan for k in table["name"]]
    return table


def margin_cost(model: Model, variant: str, limits: dict, settings: GASettings, seed: int = 0,
                engine="exact", margins_of: Callable = loop_margins, **scenario) -> pd.DataFrame:
    """The ITAE optimum under each set of margin limits, with its margins: what a constraint costs.

    Parameters
    ----------
    limits : dict
        ``name -> MarginLimits``; include ``MarginLimits()`` for the unconstrained optimum.
    settings : GASettings
        The GA's budget (population, generations) and bounds; the same seed for every constraint.
    margins_of : callable
        See :meth:`MarginObjective.for_model`.

    Returns
    -------
    pandas.DataFrame
        One row per name: ``name``, ``constraint`` (its label), ``kp, ki, kp1, kd1``, ``objective``,
        ``feasible``, ``itae`` (rad s), ``overshoot_pct``, the margins (:data:`MARGIN_KEYS`),
        ``n_simulations``, ``wall_s``.
    """
    rows = []
    for name, lim in limits.items():
        f = MarginObjective.for_model(model, lim, engine=engine, margins_of=margins_of, variant=variant, **scenario)
        res = run_ga(f, settings, seed)
        m = f.metrics(res.gains)
        rows.append({"name": name, "constraint": lim.label(), **dict(zip(GENES, map(float, res.gains))),
                     "objective": res.objective, "feasible": bool(f.objective.feasible(res.objective)),
                     "itae": m["itae"], "overshoot_pct": m["overshoot_pct"],
                     **{k: m.get(k, np.nan) for k in MARGIN_KEYS},
                     "n_simulations": res.n_simulations, "wall_s": res.wall_s})
    return pd.DataFrame(rows)

"""Pareto fronts of the tuning (issue 9, item 3): ITAE against overshoot, and against the delay margin.

The paper's GA returns one point, the ITAE optimum under the 20 % overshoot
limit. A front shows what the limit and the ITAE objective trade away. It is
found by pymoo's NSGA-II, seeded, within the GA's bounds
(:class:`study.ga.GASettings`: population, generations, ``lower``, ``upper``),
on the nominal plant, through the batched, memoised
:class:`study.objective.CachedObjective` (pole check before simulation).

``against``:

- ``overshoot``: minimise ``itae`` and ``overshoot_pct``; feasible = linearly stable and
  not diverged (the overshoot limit is not imposed: the front shows where it cuts).
- ``delay-margin``: minimise ``itae``, maximise ``delay_margin_s`` of the contact loop
  (:func:`study.robust_tuning.loop_margins`, delay by Pade); feasible = stable and the
  overshoot limit met (:meth:`study.objective.Objective.feasible`), with a finite delay margin.

The front is the non-dominated set of every feasible gain set evaluated in
the run (not only the last population), duplicates of a point removed.
:func:`place_on_front` says whether given gain sets (Table 3, GA optima) are
dominated by it and by how much.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .errors import StudyError
from .ga import GASettings
from .model_spec import Model
from .objective import GENES, CachedObjective, Objective
from .robust_tuning import MARGIN_KEYS, loop_margins
from .scenario import Scenario, check_choice
from .simulation import check_gains, evaluate

FRONTS = {"overshoot": "overshoot_pct", "delay-margin": "delay_margin_s"}  # against -> the second objective's column
SENSE = {"overshoot": 1.0, "delay-margin": -1.0}  # +1 minimised, -1 maximised
FRONT_COLUMNS = (*GENES, "itae", "overshoot_pct", *MARGIN_KEYS)
PLACE_COLUMNS = ("name", *GENES, "itae", "overshoot_pct", "delay_margin_s", "stable", "feasible", "dominated",
                 "n_dominating", "itae_gap", "itae_gap_pct", "second_gap")


def _pymoo():
    try:
        from pymoo.algorithms.moo.nsga2 import NSGA2
        from pymoo.core.problem import Problem
        from pymoo.optimize import minimize
        from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting
    except ImportError:
        raise StudyError("the Pareto front needs pymoo: install it into the virtualenv (pip install pymoo)") from None
    return NSGA2, Problem, minimize, NonDominatedSorting


class TradeOff:
    """Objectives and feasibility of gain sets for one front, with an archive of everything evaluated.

    Parameters
    ----------
    f : CachedObjective
        The nominal plant and scenario.
    against : {'overshoot', 'delay-margin'}
    margins_of : callable
        ``(plant, variant, gains) -> dict`` with ``delay_margin_s`` (default :func:`loop_margins`).
    """

    def __init__(self, f: CachedObjective, against: str, margins_of=loop_margins):
        self.f, self.against, self.margins_of = f, check_choice("front", against, tuple(FRONTS)), margins_of
        self.rows: list[dict] = []

    def record(self, g: np.ndarray, J: float) -> dict:
        obj: Objective = self.f.objective
        m = self.f.metrics(g)
        stable = J < obj.penalty_unstable and np.isfinite(m["itae"]) and np.isfinite(m["overshoot_pct"])
        row = {**dict(zip(GENES, map(float, g))), "itae": m["itae"], "overshoot_pct": m["overshoot_pct"]}
        if self.against == "overshoot":
            row["feasible"] = bool(stable)
        else:
            dm = self.margins_of(self.f.model.plant, self.f.scenario.variant, g)["delay_margin_s"] if stable else np.nan
            row["delay_margin_s"] = dm
            row["feasible"] = bool(stable and obj.feasible(J) and np.isfinite(dm))
        return row

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Objectives ``F`` (n, 2), minimised, and constraint ``G`` (n, 1), ``<= 0`` when feasible."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        J = self.f(X)
        rows = [self.record(g, j) for g, j in zip(X, J)]
        self.rows.extend(rows)
        big = self.f.objective.penalty_unstable
        col, sense = FRONTS[self.against], SENSE[self.against]
        F = np.array([[r["itae"], sense * r[col]] if r["feasible"] else [big, big] for r in rows])
        G = np.array([[0.0 if r["feasible"] else 1.0] for r in rows])
        return F, G


def non_dominated(df: pd.DataFrame, against: str) -> pd.DataFrame:
    """The non-dominated rows of ``df`` (columns ``itae`` and the second objective), duplicates removed, by ITAE."""
    *_, NonDominatedSorting = _pymoo()
    col = FRONTS[check_choice("front", against, tuple(FRONTS))]
    df = df.drop_duplicates(subset=["itae", col]).reset_index(drop=True)
    if df.empty:
        return df
    F = np.column_stack([df["itae"].to_numpy(float), SENSE[against] * df[col].to_numpy(float)])
    idx = NonDominatedSorting().do(F, only_non_dominated_front=True)
    return df.iloc[np.sort(idx)].sort_values("itae", kind="stable").reset_index(drop=True)


def pareto_front(model: Model, variant: str, against: str = "overshoot", settings: GASettings | None = None,
                 seed: int = 0, engine="exact", margins_of=loop_margins, **scenario) -> pd.DataFrame:
    """The Pareto front of ITAE against overshoot or delay margin, by NSGA-II.

    Parameters
    ----------
    model : Model
        The nominal plant.
    variant : str
        Controller structure.
    against : {'overshoot', 'delay-margin'}
        The second objective (see the module's docstring).
    settings : GASettings, optional
        Population, generations and bounds (default: the model's ``[ga]``).
    seed : int
        pymoo's seed: the same seed gives the same front.
    margins_of : callable
        Margins of a gain set (default :func:`study.robust_tuning.loop_margins`).
    scenario
        Overrides of the model's scenario (``backlash_deg``, ``horizon``, ...).

    Returns
    -------
    pandas.DataFrame
        One row per non-dominated gain set, by increasing ITAE: :data:`FRONT_COLUMNS`
        (gains, ``itae`` in rad s, ``overshoot_pct``, the margins of :data:`study.robust_tuning.MARGIN_KEYS`).
        ``attrs`` holds ``against``, ``variant``, ``seed``, ``n_evaluated`` and ``n_feasible``.
    """
    NSGA2, Problem, minimize, _ = _pymoo()
    check_choice("front", against, tuple(FRONTS))
    settings = GASettings.from_model(model) if settings is None else settings
    settings.validate()
    f = CachedObjective(model, Scenario.from_model(model, variant=variant, **scenario), engine=engine)
    trade = TradeOff(f, against, margins_of)
    lo, hi = np.array(settings.lower, float), np.array(settings.upper, float)

    class _Front(Problem):
        def __init__(self):
            super().__init__(n_var=len(GENES), n_obj=2, n_ieq_constr=1, xl=lo, xu=hi)

        def _evaluate(self, X, out, *args, **kwargs):
            out["F"], out["G"] = trade(X)

    minimize(_Front(), NSGA2(pop_size=settings.population), ("n_gen", max(1, settings.generations)),
             seed=int(seed), verbose=False)
    archive = pd.DataFrame(trade.rows)
    feasible = archive[archive["feasible"]]
    front = non_dominated(feasible, against)
    margins = [margins_of(model.plant, variant, front.loc[i, list(GENES)].to_numpy(float)) for i in front.index]
    for key in MARGIN_KEYS:
        front[key] = [m[key] for m in margins]
    front = front[list(FRONT_COLUMNS)]
    front.attrs.update(against=against, variant=variant, seed=int(seed), n_evaluated=len(archive),
                       n_feasible=len(feasible))
    return front


def point_metrics(model: Model, variant: str, gains_by_name: dict, engine="exact", margins_of=loop_margins,
                  **scenario) -> pd.DataFrame:
    """ITAE, overshoot, feasibility and delay margin of named gain sets on the nominal plant.

    Returns
    -------
    pandas.DataFrame
        ``name``, ``kp, ki, kp1, kd1``, ``itae`` (rad s), ``overshoot_pct``, ``delay_margin_s``
        (NaN when linearly unstable), ``stable``, ``feasible`` (the model's overshoot limit met).
    """
    if not gains_by_name:
        raise StudyError("no gain sets to place; give at least one name -> (kp, ki, kp1, kd1)")
    names = list(gains_by_name)
    G = check_gains([gains_by_name[k] for k in names])
    df = evaluate(model, gains=G, scenario=Scenario.from_model(model, variant=variant, **scenario), engine=engine)
    objective = Objective.from_model(model)
    stable = df["stable"].to_numpy(bool)
    dm = [margins_of(model.plant, variant, g)["delay_margin_s"] if s else np.nan for g, s in zip(G, stable)]
    return pd.DataFrame({"name": names, **{g: G[:, j] for j, g in enumerate(GENES)},
                         "itae": df["itae"].to_numpy(float), "overshoot_pct": df["overshoot_pct"].to_numpy(float),
                         "delay_margin_s": np.asarray(dm, float), "stable": stable,
                         "feasible": objective.feasible(objective(df))})


def place_on_front(front: pd.DataFrame, points: pd.DataFrame, against: str = "overshoot") -> pd.DataFrame:
    """Where named gain sets sit relative to a front: dominated or not, and by how much.

    Parameters
    ----------
    front : pandas.DataFrame
        From :func:`pareto_front` (columns ``itae`` and the second objective).
    points : pandas.DataFrame
        From :func:`point_metrics`.
    against : {'overshoot', 'delay-margin'}

    Returns
    -------
    pandas.DataFrame
        :data:`PLACE_COLUMNS`: the points plus ``dominated`` (some front point is at least as good in
        both objectives and better in one), ``n_dominating`` (how many front points), ``itae_gap``
        (rad s: the point's ITAE minus the lowest front ITAE at a second objective at least as good;
        > 0: the front is faster at no cost; NaN if no front point is that good), ``itae_gap_pct``
        (relative to the point's ITAE), ``second_gap`` (the second objective the front gains at an ITAE
        at least as low: overshoot points (%) or delay margin (s); NaN likewise). Points with no finite
        objectives (unstable) get NaN and ``dominated`` False.
    """
    col = FRONTS[check_choice("front", against, tuple(FRONTS))]
    sense = SENSE[against]
    fi, fs = front["itae"].to_numpy(float), sense * front[col].to_numpy(float)
    out = []
    for _, p in points.iterrows():
        pi_, ps = float(p["itae"]), sense * float(p[col])
        row = {k: p[k] for k in PLACE_COLUMNS[:10]}
        if not (np.isfinite(pi_) and np.isfinite(ps)):
            out.append({**row, "dominated": False, "n_dominating": 0, "itae_gap": np.nan, "itae_gap_pct": np.nan,
                        "second_gap": np.nan})
            continue
        dom = (fi <= pi_) & (fs <= ps) & ((fi < pi_) | (fs < ps))
        at_second, at_itae = fs <= ps, fi <= pi_
        gap = pi_ - fi[at_second].min() if at_second.any() else np.nan
        out.append({**row, "dominated": bool(dom.any()), "n_dominating": int(dom.sum()), "itae_gap": gap,
                    "itae_gap_pct": 100.0 * gap / pi_ if pi_ > 0 else np.nan,
                    "second_gap": ps - fs[at_itae].min() if at_itae.any() else np.nan})
    return pd.DataFrame(out, columns=list(PLACE_COLUMNS))

"""The optimisation objective: ITAE under the overshoot limit, with finite penalties.

``J = itae`` for a stable response with overshoot below the limit;
``J = penalty_infeasible + (overshoot_pct - limit)`` when the limit is broken
(so an infeasible candidate never beats a feasible one, and among infeasible
ones less overshoot is better); ``J = penalty_unstable`` for a linearly
unstable or diverging candidate. Never NaN, never an exception.

A :class:`CachedObjective` evaluates a whole population in one batched call to
:func:`study.evaluate` and never simulates a genome twice. A genome whose
linearised loop is unstable gets ``penalty_unstable`` from the pole check
alone, without a simulation: its J would be the same (``stable`` is false
either way), and such runs are a quarter to two fifths of a GA's simulation
time. Its recorded metrics are then NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .linear import max_real_poles
from .model_spec import Model
from .simulation import evaluate

GENES = ("kp", "ki", "kp1", "kd1")
RECORD = ("itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s",
          "steady_state_error", "peak_time_s", "stable", "settled", "n_switches")
# what is recorded for a genome that the pole check rejects (not simulated)
UNSTABLE_RECORD = {**{k: float("nan") for k in RECORD}, "stable": False, "settled": False, "n_switches": 0}


@dataclass(frozen=True)
class Problem:
    """What is optimised: the scenario, the limit and the penalties."""

    model: Model
    variant: str = "pi"
    backlash_model: str = "physical"
    backlash_deg: float = 1.0
    play: str = "total"
    horizon: float = 5.0
    r0: float = 1.0
    overshoot_limit_pct: float = 20.0
    penalty_infeasible: float = 1e5
    penalty_unstable: float = 1e7

    @classmethod
    def from_model(cls, model: Model, **overrides) -> Problem:
        ga = model.ga
        kw = dict(
            backlash_model=model.backlash_model, backlash_deg=model.backlash_deg, horizon=model.horizon, r0=model.r0,
            overshoot_limit_pct=ga.get("overshoot_limit_pct", 20.0),
            penalty_infeasible=ga.get("penalty_infeasible", 1e5), penalty_unstable=ga.get("penalty_unstable", 1e7),
        )
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(model=model, **kw)

    def objective(self, df: pd.DataFrame) -> np.ndarray:
        """J of each row of an :func:`study.evaluate` table."""
        itae = df["itae"].to_numpy(float)
        os_ = df["overshoot_pct"].to_numpy(float)
        ok = df["stable"].to_numpy(bool) & np.isfinite(itae) & np.isfinite(os_)
        J = np.full(len(df), self.penalty_unstable)
        feas = ok & (os_ < self.overshoot_limit_pct)
        J[feas] = itae[feas]
        inf = ok & ~feas
        J[inf] = self.penalty_infeasible + (os_[inf] - self.overshoot_limit_pct)
        return J


@dataclass
class CachedObjective:
    """Batched, memoised evaluation of gain sets.

    ``n_simulations`` counts the distinct gain sets evaluated (the budget's
    unit), ``n_rejected_unstable`` those of them settled by the pole check.
    """

    problem: Problem
    cache: dict = field(default_factory=dict)
    n_simulations: int = 0
    n_chattering: int = 0
    n_rejected_unstable: int = 0

    def __call__(self, G: np.ndarray) -> np.ndarray:
        G = np.atleast_2d(np.asarray(G, dtype=float))
        keys = [g.tobytes() for g in G]
        todo, seen = [], set()
        for i, k in enumerate(keys):
            if k not in self.cache and k not in seen:
                todo.append(i)
                seen.add(k)
        if todo:
            P = self.problem
            idx = np.array(todo)
            lin_ok = max_real_poles(P.model.plant, P.variant, G[idx]) < 0.0
            for i in idx[~lin_ok]:
                self.cache[keys[i]] = (float(P.penalty_unstable), dict(UNSTABLE_RECORD))
            sim = idx[lin_ok]
            if sim.size:
                df = evaluate(P.model, P.variant, G[sim], P.backlash_model, P.backlash_deg, P.horizon, P.r0, P.play)
                J = P.objective(df)
                recs = df[list(RECORD)].to_dict("records")
                for i, j, rec in zip(sim, J, recs):
                    self.cache[keys[i]] = (float(j), rec)
                self.n_chattering += int(df["chattering"].sum())
            self.n_simulations += len(todo)
            self.n_rejected_unstable += int((~lin_ok).sum())
        return np.array([self.cache[k][0] for k in keys])

    def metrics(self, g: np.ndarray) -> dict:
        """The recorded metrics of an evaluated genome."""
        return dict(self.cache[np.asarray(g, dtype=float).tobytes()][1])

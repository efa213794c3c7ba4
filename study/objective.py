"""The optimisation objective: ITAE under the overshoot limit, with finite penalties.

``J = itae`` for a stable response with overshoot below the limit;
``J = penalty_infeasible + (overshoot_pct - limit)`` when the limit is broken
(so an infeasible candidate never beats a feasible one, and among infeasible
ones less overshoot is better); ``J = penalty_unstable`` for a linearly
unstable or diverging candidate. Never NaN, never an exception.

What is optimised is a :class:`study.Scenario` (the setting) and an
:class:`Objective` (the limit and the penalties, from the model file's
``[ga]``). A :class:`CachedObjective` evaluates a whole population in one
batched call to :func:`study.evaluate` and never simulates a genome twice. A
genome whose linearised loop is unstable gets ``penalty_unstable`` from the
pole check alone, without a simulation: its J would be the same (``stable``
is false either way), and such runs are a quarter to two fifths of a GA's
simulation time. Its recorded metrics are then NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .model_spec import Model
from .plant import GAIN_NAMES
from .scenario import Scenario
from .simulation import evaluate_columns, linear_stable

GENES = GAIN_NAMES  # the genome: one gene per gain
RECORD = ("itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s",
          "steady_state_error", "peak_time_s", "stable", "settled", "n_switches")
# what is recorded for a genome that the pole check rejects (not simulated)
UNSTABLE_RECORD = {**{k: float("nan") for k in RECORD}, "stable": False, "settled": False, "n_switches": 0}
_UNSTABLE_VALUES = tuple(UNSTABLE_RECORD[k] for k in RECORD)


@dataclass(frozen=True)
class Objective:
    """The overshoot limit (%) and the finite penalties of J."""

    overshoot_limit_pct: float = 20.0
    penalty_infeasible: float = 1e5
    penalty_unstable: float = 1e7

    @classmethod
    def from_model(cls, model: Model) -> Objective:
        ga = model.ga
        return cls(overshoot_limit_pct=ga.get("overshoot_limit_pct", 20.0),
                   penalty_infeasible=ga.get("penalty_infeasible", 1e5),
                   penalty_unstable=ga.get("penalty_unstable", 1e7))

    def __call__(self, df: pd.DataFrame | dict) -> np.ndarray:
        """J of each row of an :func:`study.evaluate` table (or of its columns, :func:`study.simulation.evaluate_columns`)."""
        itae = np.asarray(df["itae"], dtype=float)
        os_ = np.asarray(df["overshoot_pct"], dtype=float)
        ok = np.asarray(df["stable"], dtype=bool) & np.isfinite(itae) & np.isfinite(os_)
        J = np.full(itae.shape, self.penalty_unstable)
        feas = ok & (os_ < self.overshoot_limit_pct)
        J[feas] = itae[feas]
        inf = ok & ~feas
        J[inf] = self.penalty_infeasible + (os_[inf] - self.overshoot_limit_pct)
        return J

    def feasible(self, J) -> np.ndarray:
        """Which values of J belong to a feasible candidate."""
        return np.asarray(J) < self.penalty_infeasible


@dataclass
class CachedObjective:
    """Batched, memoised evaluation of gain sets.

    ``n_simulations`` counts the distinct gain sets evaluated (the budget's
    unit), ``n_rejected_unstable`` those of them settled by the pole check.
    ``cache`` maps a genome's bytes to its J and its :data:`RECORD` values (a
    tuple: :meth:`metrics` makes the dict, so a generation builds none).
    """

    model: Model
    scenario: Scenario
    objective: Objective = None
    engine: object = "exact"
    cache: dict = field(default_factory=dict)
    n_simulations: int = 0
    n_chattering: int = 0
    n_rejected_unstable: int = 0

    def __post_init__(self):
        if self.objective is None:
            self.objective = Objective.from_model(self.model)

    @classmethod
    def for_model(cls, model: Model, **scenario) -> CachedObjective:
        """The objective of ``model`` in the scenario of its defaults and the given overrides."""
        return cls(model, Scenario.from_model(model, **scenario))

    def __call__(self, G: np.ndarray) -> np.ndarray:
        G = np.ascontiguousarray(np.atleast_2d(np.asarray(G, dtype=float)))
        blob, row = G.tobytes(), G.shape[1] * G.itemsize
        keys = [blob[i * row:(i + 1) * row] for i in range(G.shape[0])]  # each row's tobytes(), from one call
        todo, seen = [], set()
        for i, k in enumerate(keys):
            if k not in self.cache and k not in seen:
                todo.append(i)
                seen.add(k)
        if todo:
            idx = np.array(todo)
            lin_ok = linear_stable(self.model, self.scenario.variant, G[idx])
            for i in idx[~lin_ok].tolist():
                self.cache[keys[i]] = (float(self.objective.penalty_unstable), _UNSTABLE_VALUES)
            sim = idx[lin_ok]
            if sim.size:
                cols = evaluate_columns(self.model, self.scenario, G[sim], engine=self.engine,
                                        stable_lin=np.ones(sim.size, bool))  # the pole check above passed them
                J = self.objective(cols)
                values = [cols[k].tolist() if isinstance(cols[k], np.ndarray) else cols[k] for k in RECORD]
                for i, j, vals in zip(sim.tolist(), J.tolist(), zip(*values)):
                    self.cache[keys[i]] = (j, vals)
                self.n_chattering += int(np.sum(cols["chattering"]))
            self.n_simulations += len(todo)
            self.n_rejected_unstable += int((~lin_ok).sum())
        return np.array([self.cache[k][0] for k in keys])

    def metrics(self, g: np.ndarray) -> dict:
        """The recorded metrics of an evaluated genome."""
        return dict(zip(RECORD, self.cache[np.asarray(g, dtype=float).tobytes()][1]))

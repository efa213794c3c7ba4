"""Optimisers at the same budget as the GA: the yardstick for the paper's result.

Every optimiser sees the same :class:`~study.objective.CachedObjective`
(same bounds, same penalties) and a budget of simulations (4000 by default,
Table 2's population times generations). All are seeded from
``SeedSequence(seed)``.

The budget is a hard limit on the baselines: the objective's
``n_simulations`` (distinct gain sets evaluated) never exceeds it; a batch
that would go past it is cut to the simulations left, and the run ends there.
The GA is not budgeted: its cost is set by its settings, at most
``population * (generations + 1)`` simulations (Table 2: 4040).

========================  ==========================================================
``ga``                    the paper's GA (:mod:`study.ga`), reading ``haupt`` or ``matlab``
``de``                    ``scipy.optimize.differential_evolution``, 40 per generation, batched
``nelder-mead``           multi-start Nelder-Mead (scipy), 10 uniform starts, budget split
``cma``                   CMA-ES (``cma`` package), population 40, in bound-normalised gains
``pymoo-ga``              pymoo's single-objective GA, population 40
========================  ==========================================================
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from .errors import StudyError
from .ga import GAResult, GASettings, history_row, run_ga
from .objective import GENES, CachedObjective

OPTIMIZERS = ("ga", "de", "nelder-mead", "cma", "pymoo-ga")


class _Budget(Exception):
    pass


class _Tracker:
    """Wraps the objective: enforces the budget, keeps the best and a history per batch.

    A batch of more gain sets than simulations left is cut to its first ones
    (each costs at most one simulation), evaluated, and the run stopped.
    """

    def __init__(self, f: CachedObjective, budget: int, lo, hi):
        self.f, self.budget, self.lo, self.hi = f, budget, lo, hi
        self.best_J, self.best_g, self.rows = np.inf, None, []

    def __call__(self, G):
        G = np.clip(np.atleast_2d(np.asarray(G, dtype=float)), self.lo, self.hi)
        left = self.budget - self.f.n_simulations
        if left <= 0:
            raise _Budget
        cut = G.shape[0] > left
        J = self.f(G[:left])
        i = int(np.argmin(J))
        if J[i] < self.best_J:
            self.best_J, self.best_g = float(J[i]), G[i].copy()
        self.rows.append(history_row(len(self.rows), J, self.best_g, self.best_J, self.f))
        if cut:
            raise _Budget
        return J


def run_optimizer(name: str, f: CachedObjective, settings: GASettings, seed: int, budget: int = 4000,
                  progress=None) -> GAResult:
    """Run optimiser ``name`` on ``f`` within ``budget`` simulations (the GA: its own settings); a GAResult.
    ``progress``: the GA's callback of each generation done (:func:`study.ga.run_ga`)."""
    if name not in OPTIMIZERS:
        raise StudyError(f"unknown optimiser {name!r}; use one of {', '.join(OPTIMIZERS)}")
    if name == "ga":
        return run_ga(f, settings, seed, progress)
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise StudyError(f"the budget must be a whole number of simulations >= 1, got {budget!r}")
    t0 = time.perf_counter()
    lo, hi = np.array(settings.lower, float), np.array(settings.upper, float)
    tr = _Tracker(f, budget, lo, hi)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed)))
    try:
        if name == "de":
            from scipy.optimize import differential_evolution

            npop = settings.population
            differential_evolution(
                lambda X: tr(X.T), list(zip(lo, hi)), popsize=max(1, npop // len(GENES)),
                maxiter=max(1, -(-budget // npop)), seed=rng, polish=False, vectorized=True, updating="deferred",
                init="random", tol=0.0, atol=0.0,
            )
        elif name == "nelder-mead":
            from scipy.optimize import minimize

            starts = 10
            for x0 in lo + (hi - lo) * rng.random((starts, len(GENES))):
                minimize(lambda x: float(tr(x)[0]), x0, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                         options={"maxfev": max(1, budget // starts), "xatol": 1e-10, "fatol": 1e-12})
        elif name == "cma":
            import cma

            es = cma.CMAEvolutionStrategy(
                np.full(len(GENES), 0.5), 0.3,
                {"popsize": settings.population, "bounds": [0, 1], "seed": int(rng.integers(1, 2**31 - 1)),
                 "maxfevals": budget, "verbose": -9, "tolfun": 0, "tolx": 1e-14},
            )
            while not es.stop():
                X = np.array(es.ask())
                es.tell(list(X), list(tr(lo + (hi - lo) * X)))
        elif name == "pymoo-ga":
            from pymoo.algorithms.soo.nonconvex.ga import GA
            from pymoo.core.problem import Problem as PymooProblem
            from pymoo.optimize import minimize as pymoo_minimize

            class _P(PymooProblem):
                def __init__(self):
                    super().__init__(n_var=len(GENES), n_obj=1, xl=lo, xu=hi)

                def _evaluate(self, X, out, *args, **kwargs):
                    out["F"] = tr(X)

            pymoo_minimize(_P(), GA(pop_size=settings.population, eliminate_duplicates=True),
                           ("n_evals", budget), seed=int(rng.integers(1, 2**31 - 1)), verbose=False)
    except _Budget:
        pass
    if tr.best_g is None:
        raise StudyError(f"optimiser {name} evaluated nothing")
    return GAResult(
        gains=tr.best_g, objective=tr.best_J, metrics=f.metrics(tr.best_g), history=pd.DataFrame(tr.rows),
        n_simulations=f.n_simulations, wall_s=time.perf_counter() - t0, seed=int(seed),
    )

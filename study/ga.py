"""The paper's GA (Table 2), in two readings, seeded and recorded per generation.

``haupt`` (default): the continuous GA of Haupt and Haupt, *Practical Genetic
Algorithms* (2nd ed., ch. 3), whose knobs are exactly Table 2's:

- population ``Npop`` = 40, uniform within the bounds;
- natural selection at rate 0.5: the best ``Nkeep`` = 20 are kept;
- pairing by rank-weighted roulette among the kept,
  ``P_n = (Nkeep - n + 1) / sum(1..Nkeep)``;
- single-point blend crossover: a random gene ``a`` and ``beta ~ U(0, 1)``;
  the children take ``p_m - beta (p_m - p_d)`` and ``p_d + beta (p_m - p_d)``
  at ``a`` and swap the genes to its right; they replace the discarded half;
- mutation at rate 0.2 of all genes: ``ceil((Npop - 1) * Nvar * 0.2)`` genes of
  rows 2..Npop reset uniformly within their bounds (the best is never mutated);
- 100 generations; the kept, unmutated genomes are not simulated again.

``matlab``: MATLAB's ``ga`` defaults with uniform mutation: 2 elites, crossover
fraction 0.8, rank fitness scaling, stochastic uniform selection, scattered
crossover, uniform mutation of each gene with probability 0.2.

Ties in the objective keep the earlier individual (a stable sort). Every run
draws from ``numpy.random.default_rng(SeedSequence(seed))`` only, so the same
seed gives bit-identical results in any process.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .errors import StudyError
from .objective import GENES, CachedObjective
from .simulation import MAX_GAIN

READINGS = ("haupt", "matlab")


# a population or a number of generations above this is a typo: 1e5 x 100 is already 1e7 simulations (hours), and
# a population of 1e8 first allocated its genomes for minutes without a word
MAX_GA_SIZE = 100_000


@dataclass(frozen=True)
class GASettings:
    """Table 2 and the project's documented choices (``[ga]`` of the model file)."""

    reading: str = "haupt"
    population: int = 40
    selection_rate: float = 0.5
    mutation_rate: float = 0.2
    generations: int = 100
    lower: tuple = (0.01, 0.01, 0.01, 0.001)
    upper: tuple = (100.0, 200.0, 20.0, 2.0)
    initial: str = "uniform"
    elite_count: int = 2
    crossover_fraction: float = 0.8

    @classmethod
    def from_model(cls, model, **overrides) -> GASettings:
        ga = model.ga
        kw = {}
        for name in ("reading", "initial"):
            if name in ga:
                kw[name] = str(ga[name])
        for name in ("population", "generations"):
            if name in ga:
                kw[name] = int(ga[name])
        for name in ("selection_rate", "mutation_rate"):
            if name in ga:
                kw[name] = float(ga[name])
        if "lower" in ga:
            kw["lower"] = tuple(ga["lower"])
        if "upper" in ga:
            kw["upper"] = tuple(ga["upper"])
        if "matlab_elite_count" in ga:
            kw["elite_count"] = int(ga["matlab_elite_count"])
        if "matlab_crossover_fraction" in ga:
            kw["crossover_fraction"] = float(ga["matlab_crossover_fraction"])
        kw.update({k: v for k, v in overrides.items() if v is not None})
        s = cls(**kw)
        s.validate()
        return s

    def validate(self) -> None:
        if self.reading not in READINGS:
            raise StudyError(f"unknown GA reading {self.reading!r}; use one of {', '.join(READINGS)}")
        if self.initial != "uniform":
            raise StudyError(f"unknown initial population {self.initial!r}; only 'uniform' is implemented")
        if self.population < 2:
            raise StudyError(f"GA population must be at least 2, got {self.population}")
        if self.generations < 0:
            raise StudyError(f"GA generations must be >= 0, got {self.generations}")
        if self.population > MAX_GA_SIZE or self.generations > MAX_GA_SIZE:
            raise StudyError(f"GA population and generations must be at most {MAX_GA_SIZE} each (Table 2: 40 and 100), "
                             f"got {self.population} and {self.generations}")
        if not 0.0 <= self.mutation_rate <= 1.0:
            raise StudyError(f"GA mutation rate must be in [0, 1], got {self.mutation_rate}")
        if not 0.0 < self.selection_rate < 1.0:
            raise StudyError(f"GA selection rate must be in (0, 1), got {self.selection_rate}")
        if self.reading == "matlab" and not 0 <= self.elite_count < self.population:
            raise StudyError(f"GA elite count (matlab_elite_count) must be in [0, population), got {self.elite_count} "
                             f"for a population of {self.population}")
        if not 0.0 <= self.crossover_fraction <= 1.0:
            raise StudyError(f"GA crossover fraction must be in [0, 1], got {self.crossover_fraction}")
        lo, hi = np.array(self.lower, float), np.array(self.upper, float)
        if lo.shape != (4,) or hi.shape != (4,):
            raise StudyError("GA bounds need 4 values each (kp, ki, kp1, kd1)")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo >= 0)):
            raise StudyError("GA bounds must be finite and >= 0 (gains are positive)")
        if np.any(hi > MAX_GAIN):
            raise StudyError(f"GA upper bounds must be at most {MAX_GAIN:g} (the largest gain simulated), got {hi.tolist()}")
        if np.any(lo >= hi):
            raise StudyError(f"GA bounds reversed or empty: lower {lo.tolist()} must be below upper {hi.tolist()}")
        if self.reading == "haupt" and round(self.selection_rate * self.population) < 2:
            raise StudyError("GA selection keeps fewer than 2 individuals; raise population or selection rate")


@dataclass(frozen=True)
class GAResult:
    """The best genome, its objective and metrics, and the per-generation record.

    ``history`` columns: ``generation``, ``best_objective``, ``median_objective``,
    ``worst_objective``, ``kp, ki, kp1, kd1`` (the best), ``itae`` and
    ``overshoot_pct`` of the best, ``n_simulations`` (cumulative).
    """

    gains: np.ndarray
    objective: float
    metrics: dict
    history: pd.DataFrame
    n_simulations: int
    wall_s: float
    seed: int


def median(x: np.ndarray) -> float:
    """``numpy.median`` of a 1-D array without NaN, the same value (the mean of the two middle values of an even
    count, ``(a + b) / 2`` as ``numpy.mean`` forms it), from one sort: 1.3 us where numpy's takes 18-25 us, a
    generation's largest cost outside the simulations."""
    s = np.sort(x)
    n = s.size
    return float(s[n // 2]) if n % 2 else float((s[n // 2 - 1] + s[n // 2]) / 2.0)


def history_row(gen, cost, best_g, best_J, f) -> dict:
    """One row of a run's history (the columns of :class:`GAResult`)."""
    m = f.metrics(best_g)
    cost = np.asarray(cost, dtype=float)
    return {
        "generation": gen, "best_objective": float(best_J), "median_objective": median(cost),
        "worst_objective": float(cost.max()), **dict(zip(GENES, map(float, best_g))),
        "itae": m["itae"], "overshoot_pct": m["overshoot_pct"], "n_simulations": f.n_simulations,
    }


def _record(gen, pop, cost, f: CachedObjective, rows):
    i = int(np.argmin(cost))
    rows.append(history_row(gen, cost, pop[i], cost[i], f))


def _haupt_generation(rng, pop, cost, lo, hi, s: GASettings):
    npop, nvar = pop.shape
    nkeep = int(round(s.selection_rate * npop))
    order = np.argsort(cost, kind="stable")
    pop = pop[order].copy()
    prob = np.arange(nkeep, 0, -1, dtype=float) / (nkeep * (nkeep + 1) / 2)
    odds = np.cumsum(prob)
    odds[-1] = 1.0
    nmate = math.ceil((npop - nkeep) / 2)
    ma = np.searchsorted(odds, rng.random(nmate), side="right")
    pa = np.searchsorted(odds, rng.random(nmate), side="right")
    xp = rng.integers(0, nvar, nmate)
    beta = rng.random(nmate)
    # pair ic: mom's genes left of its crossover gene a, dad's right of it (the second child the other way), and
    # the blend at a: all pairs at once
    pair = np.arange(nmate)
    mom, dad = pop[ma], pop[pa]
    left = np.arange(nvar)[None, :] < xp[:, None]
    pm, pd_ = mom[pair, xp], dad[pair, xp]
    children = np.empty((2 * nmate, nvar))
    children[0::2] = np.where(left, mom, dad)
    children[1::2] = np.where(left, dad, mom)
    children[0::2][pair, xp] = pm - beta * (pm - pd_)
    children[1::2][pair, xp] = pd_ + beta * (pm - pd_)
    pop[nkeep:] = children[: npop - nkeep]
    nmut = math.ceil((npop - 1) * nvar * s.mutation_rate)
    rows = rng.integers(1, npop, nmut)
    cols = rng.integers(0, nvar, nmut)
    pop[rows, cols] = lo[cols] + (hi[cols] - lo[cols]) * rng.random(nmut)
    return pop


def _matlab_generation(rng, pop, cost, lo, hi, s: GASettings):
    npop, nvar = pop.shape
    order = np.argsort(cost, kind="stable")
    pop, cost = pop[order], cost[order]
    ne = min(s.elite_count, npop)
    nxo = int(round(s.crossover_fraction * (npop - ne)))
    nmu = npop - ne - nxo
    nparents = 2 * nxo + nmu
    # rank scaling (fitscalingrank): expectation proportional to 1/sqrt(rank)
    expect = 1.0 / np.sqrt(np.arange(1, npop + 1))
    expect *= nparents / expect.sum()
    # stochastic uniform selection (selectionstochunif)
    wheel = np.cumsum(expect)
    step = wheel[-1] / nparents
    marks = rng.random() * step + step * np.arange(nparents)
    parents = np.minimum(np.searchsorted(wheel, marks, side="right"), npop - 1)
    parents = parents[rng.permutation(nparents)]
    new = np.empty_like(pop)
    new[:ne] = pop[:ne]
    for i in range(nxo):  # scattered crossover
        p1, p2 = pop[parents[2 * i]], pop[parents[2 * i + 1]]
        new[ne + i] = np.where(rng.random(nvar) < 0.5, p1, p2)
    for i in range(nmu):  # uniform mutation
        child = pop[parents[2 * nxo + i]].copy()
        mask = rng.random(nvar) < s.mutation_rate
        child[mask] = lo[mask] + (hi[mask] - lo[mask]) * rng.random(int(mask.sum()))
        new[ne + nxo + i] = child
    return new


def run_ga(f: CachedObjective, settings: GASettings, seed: int, progress=None) -> GAResult:
    """Run one seeded GA on a cached objective.

    Parameters
    ----------
    f : CachedObjective
    settings : GASettings
    seed : int
        Entropy of ``numpy.random.SeedSequence``; the run draws from nothing else.
    progress : callable, optional
        Called with the generation number after each generation.
    """
    settings.validate()
    t0 = time.perf_counter()
    rng = np.random.default_rng(np.random.SeedSequence(int(seed)))
    lo, hi = np.array(settings.lower, float), np.array(settings.upper, float)
    pop = lo + (hi - lo) * rng.random((settings.population, len(GENES)))
    cost = f(pop)
    rows = []
    _record(0, pop, cost, f, rows)
    step = _haupt_generation if settings.reading == "haupt" else _matlab_generation
    for gen in range(1, settings.generations + 1):
        pop = step(rng, pop, cost, lo, hi, settings)
        cost = f(pop)
        _record(gen, pop, cost, f, rows)
        if progress is not None:
            progress(gen)
    i = int(np.argmin(cost))
    return GAResult(
        gains=pop[i].copy(), objective=float(cost[i]), metrics=f.metrics(pop[i]), history=pd.DataFrame(rows),
        n_simulations=f.n_simulations, wall_s=time.perf_counter() - t0, seed=int(seed),
    )

"""One run of a campaign: a :class:`RunSpec` in, a result row out, and the hash that identifies it.

This module is everything of a campaign that computes a result, so it is one
of the :data:`NUMERICAL_MODULES` a stored run's hash covers; the executors,
the file handling and the error messages (``campaign``) are not, and editing
them keeps every stored run.

Result row (:data:`RESULT_COLUMNS`): the run's grid point (``variant``,
``backlash_model``, ``backlash_deg``, ``play``, ``ga``, ``optimizer``,
``seed``), the best gains (``kp``, ``ki``, ``kp1``, ``kd1``), its
``objective`` and whether it is ``feasible``, its metrics (SPEC section 7,
SI units), ``n_simulations``, ``wall_s`` (the run's wall time, s; the only
column that varies between identical runs) and ``key``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .ga import GASettings
from .model_spec import load_model
from .objective import GENES, CachedObjective, Objective
from .optimizers import run_optimizer
from .scenario import Scenario

RESULT_COLUMNS = (
    "variant", "backlash_model", "backlash_deg", "play", "ga", "optimizer", "seed",
    "kp", "ki", "kp1", "kd1", "objective", "feasible",
    "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error",
    "peak_time_s", "stable", "settled", "n_switches", "n_simulations", "wall_s", "key",
)

# what computes a run: model file -> plant -> maps -> kernel -> metrics -> objective -> optimiser -> row
NUMERICAL_MODULES = ("model_spec", "scenario", "plant", "discretise", "kernel", "accumulator", "engine", "linear",
                     "routh", "memo", "metrics", "simulation", "objective", "ga", "optimizers", "run")


@dataclass(frozen=True)
class RunSpec:
    """One task of a campaign; everything a worker needs, and nothing else."""

    model_path: str
    variant: str
    backlash_model: str
    backlash_deg: float
    play: str
    ga: str
    optimizer: str
    seed: int
    horizon: float
    budget: int
    r0: float = 1.0

    @property
    def key(self) -> str:
        deg = f"{self.backlash_deg:g}".replace(".", "p")
        opt = self.ga if self.optimizer == "ga" else self.optimizer
        return f"{self.variant}-{self.backlash_model}-{deg}deg-{self.play}-{opt}-s{self.seed}"


def code_hash(folder: Path | None = None) -> str:
    """Hash of the modules that compute a run's result (:data:`NUMERICAL_MODULES`, read from ``folder``,
    by default this package): a changed engine or optimiser invalidates the stored runs.

    Help texts (cli), the executors and file handling (campaign), plotting and the report are left out,
    so editing them keeps every stored run.
    """
    here = Path(__file__).resolve().parent if folder is None else Path(folder)
    h = hashlib.sha256()
    for name in NUMERICAL_MODULES:
        p = here / f"{name}.py"
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def run_hash(spec: RunSpec, model_fingerprint: str, settings: GASettings, code: str) -> str:
    """The hash a run is stored under: its spec (not the model file's path), the model, the settings, the code."""
    blob = json.dumps({"spec": asdict(spec) | {"model_path": None}, "model": model_fingerprint, "ga": asdict(settings),
                       "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def execute_run(spec: RunSpec, settings: GASettings) -> dict:
    """Run one task: pure in its arguments, so any worker gives the same result."""
    model = load_model(spec.model_path)
    scenario = Scenario.from_model(model, variant=spec.variant, backlash_model=spec.backlash_model,
                                   backlash_deg=spec.backlash_deg, play=spec.play, horizon=spec.horizon, r0=spec.r0)
    objective = Objective.from_model(model)
    s = GASettings(**{**asdict(settings), "reading": spec.ga})
    res = run_optimizer(spec.optimizer, CachedObjective(model, scenario, objective), s, spec.seed, spec.budget)
    row = {
        "variant": spec.variant, "backlash_model": spec.backlash_model, "backlash_deg": spec.backlash_deg,
        "play": spec.play, "ga": spec.ga, "optimizer": spec.optimizer, "seed": spec.seed,
        **dict(zip(GENES, map(float, res.gains))), "objective": res.objective,
        "feasible": bool(objective.feasible(res.objective)),
        **{k: res.metrics[k] for k in ("itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s",
                                       "settling_time_s", "steady_state_error", "peak_time_s", "stable",
                                       "settled", "n_switches")},
        "n_simulations": res.n_simulations, "wall_s": res.wall_s, "key": spec.key,
    }
    row = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}
    return {"row": row, "history": res.history.to_dict("list")}

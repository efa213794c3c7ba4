"""backlash-study: an open, exact and fast reproduction of a GA-tuned PI + PD speed
controller for a two-mass drive with gear backlash.

The pipeline, one module per stage::

    model_spec  (models/*.toml -> Model)
    plant       (CasADi symbolic hybrid closed loop)
    discretise  (exact per-mode maps)      linear (python-control), routh (its compiled pole check)
    scenario    (what is simulated: variant, backlash reading, horizon, r0)
    kernel      (numba, named pieces)      accumulator (SPEC metrics, every engine)
    engine      (exact, casadi by name)    casadi_engine (cross-check)
    simulation  (simulate / evaluate -> Response / DataFrame)
    objective, ga, optimizers, run, campaign  (tuning, seeded and resumable; workers: their processes)
    frequency, limit_cycle, robustness     (after the paper: margins, limit cycles, sweeps, Monte Carlo)
    robust_tuning, pareto                  (tuning over plant samples, with margins, multi-objective)
    report      (paper_gains, tables, figures, document: `make report`)
    cli         (backlash-study ...)
"""

import importlib
import os

from .errors import StudyError

# Every matrix of the study is at most 19 x 19: BLAS threads only add their wake-ups. Measured on this project's
# 2-core machine under load: scipy.linalg.expm of a 19 x 19 map took 4.4 ms with OpenBLAS's threads and 0.041 ms
# with one, and a new plant (maps, poles, one simulation) 43 ms against 9 ms. Set before numpy is first imported;
# a value the user has set wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
del _var

__version__ = "0.1.0"

# the public names, imported when first used: `backlash-study --help` then needs neither numba nor
# python-control, scipy or pandas (PEP 562)
_LAZY = {
    "Model": "model_spec", "PlantParams": "model_spec", "load_model": "model_spec",
    "Scenario": "scenario", "alpha_rad": "scenario",
    "Response": "simulation", "evaluate": "simulation", "simulate": "simulation",
}
__all__ = ["Model", "PlantParams", "Response", "Scenario", "StudyError", "alpha_rad", "evaluate", "load_model",
           "simulate"]


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

"""backlash-study: an open, exact and fast reproduction of a GA-tuned PI + PD speed
controller for a two-mass drive with gear backlash.

The pipeline, one module per stage::

    model_spec  (models/*.toml -> Model)
    plant       (CasADi symbolic hybrid closed loop)
    discretise  (exact per-mode maps)      linear (python-control)
    scenario    (what is simulated: variant, backlash reading, horizon, r0)
    kernel      (numba, named pieces)      accumulator (SPEC metrics, every engine)
    engine      (exact, casadi by name)    casadi_engine (cross-check)
    simulation  (simulate / evaluate -> Response / DataFrame)
    objective, ga, optimizers, campaign    (tuning, seeded and resumable)
    report      (paper_gains, tables, figures, document: `make report`)
    cli         (backlash-study ...)
"""

import importlib

from .errors import StudyError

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

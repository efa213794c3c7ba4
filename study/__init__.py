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

from .errors import StudyError
from .model_spec import Model, PlantParams, load_model
from .scenario import Scenario, alpha_rad
from .simulation import Response, evaluate, simulate

__all__ = ["Model", "PlantParams", "Response", "Scenario", "StudyError", "alpha_rad", "evaluate", "load_model",
           "simulate"]
__version__ = "0.1.0"

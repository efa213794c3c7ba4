"""Robustness of a tuning to the real plant: parameter sweeps and a seeded Monte Carlo of Table 1.

The paper judges its gains on one nominal plant. This module varies the plant
(:func:`study.model_spec.with_plant`) and the backlash and collects the SPEC
section 7 metrics of each variation.
"""

from __future__ import annotations

import numpy as np

from .errors import StudyError
from .model_spec import PLANT_KEYS, Model, with_plant

PLANT_PARAMS = tuple(PLANT_KEYS)  # Jm, Jl, bm, bl, k, b, Td, Tc


def sample_plants(model: Model, n: int, spread: float = 0.2, seed: int = 0) -> list[Model]:
    """``n`` models whose Table 1 parameters are each drawn uniformly within +-``spread`` of ``model``'s.

    Seeded (``numpy.random.default_rng(seed)``), one row of draws per sample in
    :data:`PLANT_PARAMS` order, so sample ``i`` does not depend on ``n``.

    Examples
    --------
    >>> from study import load_model
    >>> ms = sample_plants(load_model(), 3, spread=0.2, seed=1)
    >>> all(0.8 * 3300 <= m.plant.k <= 1.2 * 3300 for m in ms)
    True
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise StudyError(f"the number of samples must be a whole number >= 1, got {n!r}")
    if not (0.0 <= float(spread) < 1.0):
        raise StudyError(f"spread must be in [0, 1) (relative, e.g. 0.2 for +-20 %), got {spread!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise StudyError(f"seed must be a whole number >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    nominal = model.plant.as_dict()
    factors = rng.uniform(1.0 - spread, 1.0 + spread, size=(int(n), len(PLANT_PARAMS)))
    return [with_plant(model, **{p: nominal[p] * f for p, f in zip(PLANT_PARAMS, row)}) for row in factors]

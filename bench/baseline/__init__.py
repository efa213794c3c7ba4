"""Today's engine before issue 8 (commit dd5d800), frozen so that `make bench` measures the ratio in one run.

``engine_v1`` and ``discretise_v1`` are verbatim copies of ``study/engine.py`` and
``study/discretise.py`` at that commit; :func:`evaluate_v1` is the old
``study.simulation._run`` + ``run_population`` path, metrics as the raw accumulator.
"""

from __future__ import annotations

import math

import numpy as np

from study.plant import controller_rows, param_vector

from . import discretise_v1, engine_v1


def evaluate_v1(model, variant, G, backlash_model, alpha, horizon, r0=1.0):
    """Run gain sets ``G`` (n, 4) through the old kernel; return (acc (n, 12), flags, n_switches)."""
    p = param_vector(model.plant, alpha)
    h = model.numerics.h
    dyn = backlash_model if alpha > 0 else "none"
    D = discretise_v1.discretise(p, dyn, h, r0)
    n_steps = max(1, math.ceil(horizon / h - 1e-9))
    Ca, Da, Cb, Db, _ = controller_rows(dyn, variant, p, G)
    n = G.shape[0]
    acc, flags, nsw = np.zeros((n, engine_v1.N_ACC)), np.zeros(n, np.int64), np.zeros(n, np.int64)
    engine_v1.run_population(
        D.Phi, D.GamH, D.aff, D.A, D.B, D.c, D.PX, D.K, D.ng, D.G, D.g0, D.target, D.reset, D.GT,
        D.Ts_row, D.Ts0, D.H5, h, D.m, r0, n_steps, horizon, 2 if dyn == "none" else 1,
        model.numerics.divergence_bound * r0, model.numerics.max_switches_per_step,
        Ca, Da, Cb, Db, model.plant.Tc, acc, flags, nsw,
    )
    return acc, flags, nsw


ITAE = engine_v1.I_ITAE

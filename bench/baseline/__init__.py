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
    Ca, Da, Cb, Db = controller_rows(dyn, variant, p, G)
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


class V1Engine:
    """The old kernel behind the engine interface (populations only), accumulators in today's slot layout."""

    name = "exact-v1"

    @staticmethod
    def run_many(model, scenario, G):
        acc, flags, nsw = evaluate_v1(model, scenario.variant, G, scenario.backlash_model, scenario.alpha,
                                      scenario.horizon, scenario.r0)
        keep = [engine_v1.I_ITAE, engine_v1.I_IAE, engine_v1.I_ISE, engine_v1.I_ITSE, engine_v1.I_WMAX,
                engine_v1.I_TPEAK, engine_v1.I_T10, engine_v1.I_T90, engine_v1.I_TLAST, engine_v1.I_EEND,
                engine_v1.I_TDIV]  # today's order (study.accumulator), without the old I_TEND
        return acc[:, keep], flags, nsw

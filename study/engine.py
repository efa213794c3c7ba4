"""The engines behind :func:`study.simulate` and :func:`study.evaluate`, chosen by name.

An engine turns ``(model, scenario, gains)`` into a :class:`Trace`: the raw
metric accumulator of :mod:`study.accumulator`, the engine's flags and switch
count, and, when asked, the trajectory. Everything else (checking the gains,
the linear stability test, the metrics of SPEC section 7, the response's
parameters) is done once, in :mod:`study.simulation`, for every engine.

========  ====================================================================
name      engine
========  ====================================================================
exact     the default: exact per-mode maps (:mod:`study.discretise`), every
          switch located in its step, the delay exact; many gain sets at once
          as SIMD lanes (:mod:`study.kernel`)
casadi    the cross-check: CasADi's integrator with zero-crossing events,
          delay by Pade (:mod:`study.casadi_engine`); one gain set at a time
========  ====================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import kernel
from .accumulator import N_ACC, TRUNCATED
from .discretise import discretise
from .errors import StudyError
from .plant import controller_rows, param_vector

ENGINE_NAMES = ("exact", "casadi")
CHUNK = 64  # lanes advanced together at most: a chunk's state stays in the L2 cache
LANE_BLOCK = 16  # a chunk's width is a multiple of this (SIMD width x unroll): no scalar remainder loop
MAX_STEPS = 10**8  # steps of one simulation (memory stays constant without a trajectory)
MAX_TRAJECTORY_POINTS = 5 * 10**6  # a kept trajectory costs about 100 bytes a point


@dataclass(frozen=True)
class Trace:
    """What an engine returns for one gain set.

    ``acc``: the accumulator (:mod:`study.accumulator` slots); ``flags``:
    DIVERGED, CHATTER; ``signals``: ``t``, ``x`` (n, 6), ``mode``, ``Ts``,
    ``Tm``, ``u`` (empty without a trajectory); ``extra``: engine-specific
    entries for the response's ``params``.
    """

    acc: np.ndarray
    flags: int
    n_switches: int
    signals: dict = field(default_factory=dict)
    switch_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    switch_modes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    extra: dict = field(default_factory=dict)


def get_engine(name: str):
    """The engine module registered under ``name`` (``exact`` or ``casadi``)."""
    if name == "exact":
        return ExactEngine
    if name == "casadi":
        from . import casadi_engine

        return casadi_engine.CasadiEngine
    raise StudyError(f"unknown engine {name!r}; use one of {', '.join(ENGINE_NAMES)}")


@lru_cache(maxsize=64)
def _maps(params_key: tuple, dynamics: str, h: float, r0: float):
    D = discretise(np.array(params_key), dynamics, h, r0)
    MapC, MapP = (np.ascontiguousarray(np.hstack([D.Phi[s], D.GamH[s]])) for s in (kernel.CONTACT, kernel.PLAY))
    DerC, DerP = (np.ascontiguousarray(np.hstack([D.A[s], D.B[s]])) for s in (kernel.CONTACT, kernel.PLAY))
    return D, kernel.Maps(D.Phi, D.GamH, D.aff, D.A, D.B, D.c, D.PX, D.K, D.ng, D.G, D.g0, D.target, D.reset,
                          D.GT, D.Ts_row, D.Ts0, D.H5, MapC, MapP, DerC, DerP)


def _setup(model, scenario):
    """The shared maps and the run's settings."""
    p = param_vector(model.plant, scenario.alpha)
    h = model.numerics.h
    n_steps = max(1, math.ceil(scenario.horizon / h - 1e-9))
    if n_steps > MAX_STEPS:
        raise StudyError(f"horizon {scenario.horizon:g} s is {n_steps:.3g} steps of {h:g} s, above the limit of "
                         f"{MAX_STEPS:.0e}; shorten --horizon")
    D, M = _maps(tuple(float(v) for v in p), scenario.dynamics, h, scenario.r0)
    settings = kernel.Settings(
        h=h, m=int(D.m), r0=scenario.r0, n_steps=n_steps, t_end=scenario.horizon,
        slot0=2 if scenario.dynamics == "none" else 1, bound=model.numerics.divergence_bound * scenario.r0,
        cap=int(model.numerics.max_switches_per_step), Tc=model.plant.Tc, has_b=scenario.variant != "pi",
    )
    return p, D, M, settings


def _rows(scenario, p, D, G, n_chunks, width):
    """Controller rows of gain sets G (n, 4), chunk-major and lanes last: (n_chunks, ..., width)."""
    Ca, Da, Cb, Db, _ = controller_rows(scenario.dynamics, scenario.variant, p, G)
    n = G.shape[0]
    pad = n_chunks * width - n

    def lanes(a):  # (n, ...) -> (n_chunks, ..., width); padding lanes have zero gains
        a = np.concatenate([a, np.zeros((pad,) + a.shape[1:])]) if pad else a
        a = a.reshape((n_chunks, width) + a.shape[1:])
        return np.ascontiguousarray(np.moveaxis(a, 1, -1))

    CaA = np.einsum("nj,sji->nsi", Ca, D.A)  # curvature rows Ca A[s], per mode slot
    CbA = np.einsum("nj,sji->nsi", Cb, D.A)
    CaB = np.einsum("nj,sjk->nsk", Ca, D.B)
    CbB = np.einsum("nj,sjk->nsk", Cb, D.B)
    r0 = scenario.r0
    return kernel.Rows(lanes(Ca), lanes(Cb), lanes(Da * r0), lanes(Db * r0), lanes(CaA), lanes(CbA), lanes(CaB),
                       lanes(CbB))


class ExactEngine:
    """The default engine (see the module docstring)."""

    name = "exact"

    @staticmethod
    def run_many(model, scenario, G: np.ndarray):
        """Accumulators (n, N_ACC), flags and switch counts of gain sets G (n, 4), no trajectories."""
        n = G.shape[0]
        p, D, M, S = _setup(model, scenario)
        n_chunks = _ceil_div(n, CHUNK)
        width = _ceil_to(_ceil_div(n, n_chunks), LANE_BLOCK)
        Rw = _rows(scenario, p, D, G, n_chunks, width)
        acc = np.zeros((n_chunks, N_ACC, width))
        flags = np.zeros((n_chunks, width), np.int64)
        nsw = np.zeros((n_chunks, width), np.int64)
        kernel.run_population(M, S, Rw, acc, flags, nsw)
        acc = np.moveaxis(acc, 2, 1).reshape(-1, N_ACC)[:n]
        return acc, flags.reshape(-1)[:n], nsw.reshape(-1)[:n]

    @staticmethod
    def run_one(model, scenario, gains: np.ndarray, trajectory: bool = True) -> Trace:
        """One gain set (4,), with its trajectory at the grid and at every switch when ``trajectory``."""
        p, D, M, S = _setup(model, scenario)
        Rw = _rows(scenario, p, D, gains[None, :], 1, 1)
        R1 = kernel.Rows(*(a[0] for a in Rw))
        if not trajectory:
            acc = np.zeros((N_ACC, 1))
            flags, nsw, _ = kernel.run_chunk(M, S, R1, acc, _record(0, 0))
            return Trace(acc[:, 0].copy(), int(flags[0]), int(nsw[0]))
        if S.n_steps + 1 > MAX_TRAJECTORY_POINTS:
            raise StudyError(f"a trajectory of {S.n_steps:.3g} steps is above the limit of {MAX_TRAJECTORY_POINTS:.0e} "
                             "points; shorten --horizon, or ask for the metrics only (--json without --csv/--plot)")
        extra = 2 * S.n_steps + 64  # room for the switches; grown and rerun in the rare case it is short
        while True:
            rec = _record(S.n_steps + 1 + extra, extra)
            acc = np.zeros((N_ACC, 1))
            flags, nsw, nrec = kernel.run_chunk(M, S, R1, acc, rec)
            if not (flags[0] & TRUNCATED or nsw[0] > extra) or extra > 10**8:
                break
            extra *= 8
        ns = min(int(nsw[0]), extra)
        signals = {"t": rec.t[:nrec].copy(), "x": rec.x[:nrec].copy(), "mode": rec.mode[:nrec].copy(),
                   "Ts": rec.Ts[:nrec].copy(), "Tm": rec.Tm[:nrec].copy(), "u": rec.u[:nrec].copy()}
        return Trace(acc[:, 0].copy(), int(flags[0]) & ~TRUNCATED, int(nsw[0]), signals, rec.sw_t[:ns].copy(),
                     rec.sw_mode[:ns].copy(), {"h_s": model.numerics.h})


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def _ceil_to(a: int, b: int) -> int:
    return _ceil_div(a, b) * b


def _record(n: int, n_sw: int) -> kernel.Record:
    return kernel.Record(np.zeros(n), np.zeros((n, 6)), np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros(n),
                         np.zeros(n_sw), np.zeros(n_sw, np.int64))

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
          switch located in its step, the delay exact (:mod:`study.kernel`);
          a population in one compiled call
casadi    the cross-check: CasADi's integrator with zero-crossing events,
          delay by Pade (:mod:`study.casadi_engine`); one gain set at a time
========  ====================================================================
"""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from functools import lru_cache
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from . import kernel
from .accumulator import N_ACC, TRUNCATED
from .discretise import discretise
from .errors import StudyError, ToolError
from .memo import last_result
from .plant import param_vector, stacked_controller_rows

ENGINE_NAMES = ("exact", "casadi")
MAX_STEPS = 10**8  # steps of one simulation (memory stays constant without a trajectory)
MAX_TRAJECTORY_POINTS = 5 * 10**6  # a kept trajectory costs about 100 bytes a point


class Trace(NamedTuple):
    """What an engine returns for one gain set.

    ``acc``: the accumulator (:mod:`study.accumulator` slots); ``flags``:
    DIVERGED, CHATTER; ``signals``: ``t``, ``x`` (n, 6), ``mode``, ``Ts``,
    ``Tm``, ``u`` (empty without a trajectory); ``switch_times``,
    ``switch_modes``: every switch (None without a trajectory); ``extra``:
    engine-specific entries for the response's ``params``; ``controller_rows``:
    the rows of ``a`` and ``b`` on the state, ``(Ca, Cb)`` of shapes (1, 6), if
    the engine computed them (:func:`study.plant.stacked_controller_rows`), for
    the pole test to reuse.

    A NamedTuple, as a frozen dataclass with new empty arrays took 3 of a simulation's 75 us of Python: its
    defaults are immutable and shared.
    """

    acc: np.ndarray
    flags: int
    n_switches: int
    signals: Mapping = MappingProxyType({})
    switch_times: np.ndarray | None = None
    switch_modes: np.ndarray | None = None
    extra: Mapping = MappingProxyType({})
    controller_rows: tuple | None = None


def get_engine(name):
    """The engine registered under ``name`` (``exact`` or ``casadi``), or ``name`` itself if it is an engine.

    An engine is any object with ``name``, ``run_one(model, scenario, gains, trajectory)``
    and ``run_many(model, scenario, G)`` (the bench passes the kernel as it was before issue 8).
    """
    if not isinstance(name, str) and hasattr(name, "run_many"):
        return name
    if name == "exact":
        return ExactEngine
    if name == "casadi":
        from . import casadi_engine

        return casadi_engine.CasadiEngine
    raise StudyError(f"unknown engine {name!r}; use one of {', '.join(ENGINE_NAMES)}")


@lru_cache(maxsize=64)
def _maps(params_key: tuple, dynamics: str, h: float, r0: float, load_nm: float):
    D = discretise(np.array(params_key), dynamics, h, r0, load_nm)
    # a guard's slope G x' = G (A x + B u + c) from the state and the inputs, per slot (the quiet step's rows)
    GA = np.einsum("sgj,sji->sgi", D.G, D.A)
    GB = np.einsum("sgj,sjk->sgk", D.G, D.B)
    Gc = np.einsum("sgj,sj->sg", D.G, D.c)
    # wl'' = A1 x' + B1 u' with A1, B1 row 1 of A, B; the inputs act on the motor side (B1 = 0, checked), so
    # wl'' = A1 (A x + B u + c): the rows of the quiet step's curvature of wl (study.accumulator: quintic pieces)
    if np.any(D.B[:, 1, :] != 0.0):
        raise ToolError("the exact engine needs inputs that do not act on wl directly (row 1 of B zero)")
    WLA = np.einsum("sj,sji->si", D.A[:, 1, :], D.A)
    WLB = np.einsum("sj,sjk->sk", D.A[:, 1, :], D.B)
    WLc = np.einsum("sj,sj->s", D.A[:, 1, :], D.c)
    rows = kernel.slot_rows(D.Phi, D.GamH, D.aff, D.A, D.B, D.c, D.G, D.g0, GA, GB, Gc, WLA, WLB, WLc)
    M = kernel.Maps(D.Phi, D.GamH, D.aff, D.A, D.B, D.c, D.K, D.ng, D.G, D.g0, D.target, D.reset, D.Ts_row,
                    D.Ts0, D.H5, *(np.ascontiguousarray(a) for a in (GA, GB, Gc, WLA, WLB, WLc)), rows,
                    *kernel.slot_moves(rows))
    return D, M, _row_transform(D)


def _row_transform(D) -> np.ndarray:
    """The map ``T`` (6, S * kernel.DERIVED_WIDTH) with ``C @ T`` every derived row of :func:`_rows` in every
    slot at once, side by side: ``A, B, c, A A, A B, A c`` (``kernel.DERIVED``), each ``S * width`` columns,
    slot by slot. One product of the (2n, 6) rows: six cost a simulation about 4 us more, six ``einsum`` calls
    15 us."""
    c = D.c[:, :, None]
    parts = [a.transpose(1, 0, 2).reshape(a.shape[1], -1) for a in (D.A, D.B, c, D.A @ D.A, D.A @ D.B, D.A @ c)]
    assert tuple(t.shape[1] // D.A.shape[0] for t in parts) == kernel.DERIVED
    T = np.ascontiguousarray(np.concatenate(parts, axis=1))
    T.setflags(write=False)  # cached: shared by every call
    return T


def step_s(model, scenario) -> float:
    """The exact engine's step (s) for a scenario: the model's step for its variant (``Numerics.step``), or
    the model's step ``h`` where a load step does not fall on that grid (the load step must, to stay exact)."""
    return _step_s(model.numerics, scenario)


def _step_s(numerics, scenario) -> float:
    h = numerics.step(scenario.variant)
    if scenario.has_load_step and not _on_grid(scenario.load_step_time_s, h):
        return numerics.h
    return h


def _on_grid(t: float, h: float) -> bool:
    return abs(round(t / h) * h - t) <= 1e-9 * max(h, t)


@last_result  # a GA's, a campaign's, a loop's same objects: without the cache's hashing (2 of this call's 3 us)
def _setup(model, scenario):
    """The parameters, the shared maps, the row transform (:func:`_row_transform`) and the run's settings."""
    return _setup_for(model.plant, model.numerics, scenario)


@lru_cache(maxsize=64)
def _setup_for(plant, numerics, scenario):
    # what a run takes from the model: its plant and numerics (frozen, hashable), so the setup is cached per scenario
    p = param_vector(plant, scenario.alpha)
    p.setflags(write=False)
    h = _step_s(numerics, scenario)
    n_steps = max(1, math.ceil(scenario.horizon / h - 1e-9))
    if n_steps > MAX_STEPS:
        raise StudyError(f"horizon {scenario.horizon:g} s is {n_steps:.3g} steps of {h:g} s, above the limit of "
                         f"{MAX_STEPS:.0e}; shorten --horizon (or the model file's [scenario] horizon)")
    D, M, T = _maps(tuple(float(v) for v in p), scenario.dynamics, h, scenario.r0, scenario.load_step_nm)
    k_load = _load_step_index(scenario, h)
    slot0 = 2 if scenario.dynamics == "none" else 1
    settings = kernel.Settings(
        h=h, m=int(D.m), r0=scenario.r0, n_steps=n_steps, t_end=scenario.horizon,
        slot0=slot0 + kernel.LOADED if k_load == 0 else slot0, bound=numerics.divergence_bound * scenario.r0,
        cap=int(numerics.max_switches_per_step), Tc=plant.Tc, has_b=scenario.variant != "pi",
        k_load=k_load,
    )
    return p, D, M, T, settings


def _load_step_index(scenario, h: float) -> int:
    """The grid point of the load step (-1: none); the step must fall on the grid, so that it stays exact."""
    if not scenario.has_load_step:
        return -1
    k = round(scenario.load_step_time_s / h)
    if not _on_grid(scenario.load_step_time_s, h):
        raise StudyError(f"the load step time {scenario.load_step_time_s:g} s is not a multiple of the exact engine's "
                         f"step h = {h:g} s; use e.g. {k * h:g}")
    return int(k)


def _rows(scenario, p, T, G) -> kernel.Rows:
    """Controller rows of gain sets G (n, 4), one row each, with their slope and curvature rows per mode slot.

    With ``x' = A x + B u + c`` in slot s: ``a' = CaA x + CaB u + Cac`` and
    ``CaA x' = CaAA x + CaAB u + CaAc`` (the same for b), so that the quiet step
    gets the delayed signals' slopes and curvatures from the new state directly.
    ``T`` is :func:`_row_transform`'s: one product gives every derived row, in
    the layout of ``kernel.Rows.Pa`` (the kernel takes its parts as views).
    """
    C, direct = stacked_controller_rows(scenario.dynamics, scenario.variant, p, G)  # a's rows, then b's
    n = G.shape[0]
    P = np.dot(C, T)  # one product for both signals (BLAS's dgemm as C @ T, without the ufunc's 1 us of set-up)
    direct *= scenario.r0
    return kernel.Rows(C[:n], C[n:], direct[:n], direct[n:], P[:n], P[n:])


def kernel_inputs(model, scenario, G: np.ndarray):
    """The kernel's arguments for gain sets G (n, 4): shared maps, settings, controller rows (``kernel.Maps``,
    ``kernel.Settings``, ``kernel.Rows``); ``bench/bench_kernel.py`` times the kernel on them."""
    p, _D, M, T, S = _setup(model, scenario)
    return M, S, _rows(scenario, p, T, G)


class ExactEngine:
    """The default engine (see the module docstring)."""

    name = "exact"

    @staticmethod
    def run_many(model, scenario, G: np.ndarray):
        """Accumulators (n, N_ACC), flags and switch counts of gain sets G (n, 4), no trajectories."""
        n = G.shape[0]
        M, S, Rw = kernel_inputs(model, scenario, G)
        acc = np.zeros((n, N_ACC))
        flags = np.zeros(n, np.int64)
        nsw = np.zeros(n, np.int64)
        run_kernel(M, S, Rw, _block(S, M), acc, flags, nsw, NO_RECORD)
        return acc, flags, nsw

    @staticmethod
    def run_one(model, scenario, gains: np.ndarray, trajectory: bool = True) -> Trace:
        """One gain set (4,), with its trajectory at the grid and at every switch when ``trajectory``."""
        M, S, Rw = kernel_inputs(model, scenario, gains[None, :])
        block = _block(S, M)
        acc, flags, nsw = np.zeros((1, N_ACC)), np.zeros(1, np.int64), np.zeros(1, np.int64)
        if not trajectory:
            run_kernel(M, S, Rw, block, acc, flags, nsw, NO_RECORD)
            return Trace(acc[0], int(flags[0]), int(nsw[0]), controller_rows=(Rw.Ca, Rw.Cb))
        if S.n_steps + 1 > MAX_TRAJECTORY_POINTS:
            raise StudyError(f"a trajectory of {S.n_steps:.3g} steps is above the limit of {MAX_TRAJECTORY_POINTS:.0e} "
                             "points; shorten --horizon (simulate without --csv/--plot keeps no trajectory, and has "
                             "no such limit)")
        extra = 2 * S.n_steps + 64  # room for the switches; grown and rerun in the rare case it is short
        while True:
            rec = new_record(S.n_steps + 1 + extra, extra)
            nrec = run_kernel(M, S, Rw, block, acc, flags, nsw, rec)  # acc, flags, nsw are rewritten
            if not (flags[0] & TRUNCATED or nsw[0] > extra) or extra > 10**8:
                break
            extra *= 8
        ns = min(int(nsw[0]), extra)
        signals = {"t": rec.t[:nrec].copy(), "x": rec.x[:nrec].copy(), "mode": rec.mode[:nrec].copy(),
                   "Ts": rec.Ts[:nrec].copy(), "Tm": rec.Tm[:nrec].copy(), "u": rec.u[:nrec].copy()}
        return Trace(acc[0], int(flags[0]) & ~TRUNCATED, int(nsw[0]), signals, rec.sw_t[:ns].copy(), rec.sw_mode[:ns].copy(),
                     {"h_s": S.h}, (Rw.Ca, Rw.Cb))


_kernel_entry = None  # the compiled kernel's entry point, once the first call has picked it (run_kernel)


def run_kernel(M, S, Rw, block, acc, flags, nsw, rec) -> int:
    """``kernel.run_population`` on the arguments this module builds (:func:`kernel_inputs`, :func:`_block`,
    :func:`new_record`); returns the number of trajectory points recorded.

    numba's dispatcher types every argument of every call to pick the compiled version, and a NamedTuple has
    no fast path there: about 10 us a call for the kernel's 63 arrays, against 3.7 us for the whole call of a
    one-step run by the compiled entry point. The arguments built here have the same types in every call (the
    same dtypes, dimensions and layouts, whatever the model and scenario:
    ``tests/test_engine.py::test_the_kernel_takes_arguments_of_one_type_signature`` checks it), so after the
    first call, which goes through the dispatcher (it loads or compiles the kernel), the entry point of the
    version it picked is called directly. Code that builds its own arguments calls ``kernel.run_population``.
    """
    global _kernel_entry
    use_cached_kernel()
    entry = _kernel_entry
    if entry is not None:
        return entry(M, S, Rw, block, acc, flags, nsw, rec)
    n = kernel.run_population(M, S, Rw, block, acc, flags, nsw, rec)
    _kernel_entry = _entry_point(kernel.run_population, (M, S, Rw, block, acc, flags, nsw, rec))
    return n


def _entry_point(dispatcher, args):
    """The compiled entry point the dispatcher picks for ``args`` (the dispatcher itself where numba's internals
    differ from 0.68's)."""
    try:
        return dispatcher.overloads[tuple(dispatcher.typeof_pyval(a) for a in args)].entry_point
    except (AttributeError, KeyError, TypeError):
        return dispatcher


def kernel_is_cached() -> bool | None:
    """Whether numba's cache holds the exact engine's kernel (False on a fresh clone: the first run compiles it,
    about 1.5 min on a 2-core machine); None where numba's cache index cannot be found (a numba of other
    internals)."""
    try:
        load_index = kernel.run_population._cache._cache_file._load_index
    except AttributeError:
        return None
    return bool(load_index())  # empty where there is none, or it is stale (its source's time stamp has moved)


# The kernel's code, freshly compiled, and the same code loaded from numba's cache can differ in the last bits:
# measured (2026-12-22), one gain set in 387 (feedback, physical backlash, within +-30 % of Table 3) had its
# integrals 7e-16 apart, from the polynomial root search (kernel._poly_root and the functions it calls),
# compiled as separate libraries and linked into the full step. So that a result never depends on whether
# its process compiled the kernel or found it cached (a fresh clone's first run, a campaign's workers), a
# process that does not find it cached compiles it in a child and then loads it, as every later process does.
_kernel_loaded = False
_kernel_lock = threading.Lock()
_compile_notices: list = []  # callables told before this process has the kernel compiled (compile_notice)


@contextlib.contextmanager
def compile_notice(notice):
    """Within the block, ``notice()`` is called just before the kernel's first compile starts, if it does (the
    command line's one line on standard error): after the run's checks, so bad input gets its error alone."""
    _compile_notices.append(notice)
    try:
        yield
    finally:
        _compile_notices.remove(notice)


def use_cached_kernel() -> None:
    """Before this process first runs the kernel: compile it into numba's cache in a child process if the cache
    lacks it (one process at a time, by a lock file in the cache), so that this process loads it from there.
    The engines call it; code that runs ``kernel.run_population`` directly (the bench, tests) calls it first."""
    global _kernel_loaded
    if _kernel_loaded:
        return
    with _kernel_lock:
        if not _kernel_loaded:
            if kernel_is_cached() is False:
                with _cache_lock():
                    if kernel_is_cached() is False:
                        for notice in list(_compile_notices):
                            notice()
                        _compile_in_child()
            _kernel_loaded = True


@contextlib.contextmanager
def _cache_lock():
    try:
        import fcntl

        from .jitcache import cache_folder

        f = open(os.path.join(cache_folder("kernel"), "compile.lock"), "a")
    except (ImportError, OSError):  # no locks here (Windows) or no folder: each process compiles its own
        yield
        return
    with f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def _compile_in_child() -> None:
    """Run :func:`compile_kernel` in a child Python (the package from where this one imported it); a child that
    fails leaves the compile to this process, as before."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
    subprocess.run([sys.executable, "-c", "from study.engine import compile_kernel; compile_kernel()"], env=env,
                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)


def compile_kernel() -> None:
    """Compile the exact engine's kernel into numba's cache: one short run of the paper's model compiles every
    piece (both block widths; every scenario and model passes the same argument types). Exits with its parent."""
    global _kernel_loaded
    _kernel_loaded = True  # this process compiles: no child of its own
    parent = os.getppid()

    def orphaned():  # the parent killed: no compile left running behind it
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=orphaned, daemon=True).start()
    from .model_spec import load_model
    from .scenario import Scenario

    model = load_model()
    scenario = Scenario.from_model(model, variant="pi", backlash_model="physical", horizon=0.05)
    ExactEngine.run_many(model, scenario, np.array([model.published_gains]))


_blocks = threading.local()  # one kernel.Block per thread: the kernel runs without the GIL


def _block(S, M) -> kernel.Block:
    """This thread's work arrays for the kernel, allocated on first use for these sizes (the kernel resets every
    lane it runs), since allocating them took about a sixth of a single simulation's Python time."""
    key = (S.m, S.cap, max(M.K.tolist()))  # numpy's max of a few degrees took 3 us a call
    cache = getattr(_blocks, "by_size", None)
    if cache is None:
        cache = _blocks.by_size = {}
    if key not in cache:
        if len(cache) > 8:  # models with other delays or degrees: keep a few
            cache.clear()
        cache[key] = kernel.new_block(*key)
    return cache[key]


def new_record(n: int, n_sw: int) -> kernel.Record:
    """Room for a trajectory of n points and n_sw switches (0, 0: none kept)."""
    return kernel.Record(np.zeros(n), np.zeros((n, 6)), np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros(n),
                         np.zeros(n_sw), np.zeros(n_sw, np.int64))


NO_RECORD = new_record(0, 0)  # no trajectory kept: empty arrays, never written, shared by every run

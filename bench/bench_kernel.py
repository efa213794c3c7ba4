"""Where a simulation's time goes in the exact kernel (``make bench``).

The kernel (:mod:`study.kernel`) runs most steps as quiet steps, those of 8
gain sets at once as SIMD lanes, and the rest (a switch in the step, the echo
of a switch ``Td`` later, the right limits at ``t = Td``) as a full step of
one gain set, whose slow part redoes the step by Taylor series. This bench measures, in one run, on the workload of
``bench_simulate.py`` (pi, physical backlash 1 degree, 5 s; Table 3's gains
and 40 gain sets within +-30 % of them):

1. the counts per simulation (switches, full steps, slow steps), read from the
   kernel's own counters (``kernel.S_NFULL``, ``kernel.S_NSLOW``);
2. the time of a quiet step (a run without backlash, where all but a handful
   of steps are quiet), for gain sets in blocks of 8 SIMD lanes and for one
   alone, and from it what a full step costs on average;
3. the pieces of a slow step alone, per mode slot (Taylor series, switch
   search, advance), from a state near a contact switch, with the degree its
   series stops at (``kernel.series`` stops early where the state's own terms
   are negligible) and the slot's largest;
4. what numba charges to pass arrays into a compiled function: ten arrays as
   arguments, the same ten taken from a NamedTuple, one 2-D array holding
   them, and the NamedTuple again in a function compiled without numba's
   memory manager (``_nrt=False``, as the kernel is): the reference counts that
   made a full step cost 3.5 us instead of 2.0 us; and the NamedTuple passed
   by reference (``kernel.by_ref``), as the kernel's full step takes it;
5. two pieces of a block's quiet step alone, on the rows a population of 40
   left in its block: the quiet test (``kernel.lanes_quiet``) and the metric
   piece (``kernel.lanes_metric``), per block step and per lane. The two are
   not idempotent (the metric moves each piece's start) or too small to be
   timed by running them twice inside the kernel.

Writes ``bench/results/kernel.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numba as nb
import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

from bench_simulate import FLOPS_PER_STEP, HORIZON, VARIANT, timeit  # noqa: E402

import study  # noqa: E402
from study import kernel  # noqa: E402
from study.accumulator import N_ACC  # noqa: E402
from study.engine import kernel_inputs, new_record, use_cached_kernel  # noqa: E402
from study.scenario import Scenario  # noqa: E402

jit = nb.njit(fastmath={"reassoc", "contract"}, error_model="numpy")
jit_free = nb.njit(fastmath={"reassoc", "contract"}, error_model="numpy", _nrt=False)  # as study.kernel
N_CALLS = 200_000


def population_run(model, backlash_model, G):
    """Median time per simulation of ``kernel.run_population`` on gain sets G (blocks of ``kernel.W_BLOCK`` in
    lock step, the rest one by one), and the mean counters per simulation: switches, full steps, slow steps."""
    scenario = Scenario(variant=VARIANT, backlash_model=backlash_model, horizon=HORIZON)
    M, S, Rw = kernel_inputs(model, scenario, G)
    block = kernel.new_block(S.m, S.cap, int(M.K.max()))
    n = G.shape[0]
    acc, flags, nsw = np.zeros((n, N_ACC)), np.zeros(n, np.int64), np.zeros(n, np.int64)
    rec = new_record(0, 0)
    t, _, _ = timeit(lambda: kernel.run_population(M, S, Rw, block, acc, flags, nsw, rec), repeat=9)
    counts = np.zeros(3)
    for i in range(n):  # a gain set alone takes the same decisions as in a block (same bits)
        _, _, Ri = kernel_inputs(model, scenario, G[i:i + 1])
        kernel.run_population(M, S, Ri, block, acc[:1], flags[:1], nsw[:1], rec)
        ist = block.lanes.ist[0]
        counts += (nsw[0], ist[kernel.S_NFULL], ist[kernel.S_NSLOW])
    return t / n, counts / n, S.n_steps, M


@jit
def _series_loop(M, s, z, h, X, n):
    t = 0.0
    for _ in range(n):
        z[0] += 1e-15  # a new input each pass, so nothing is hoisted
        K = kernel.series(M.A, M.B, M.c, M.K, s, z, h, X)
        t += X[K, 0]
    return t


@jit
def _locate_loop(M, s, X, K, coef, pts, n):
    t = 0.0
    for _ in range(n):
        X[0, 0] += 1e-18
        best, _gi = kernel.locate_switch(M.G, M.g0, M.ng, s, X, K, 1.0, coef, pts)
        t += best
    return t


@jit
def _advance_loop(X, K, z, out, n):
    t = 0.0
    for _ in range(n):
        X[0, 0] += 1e-18
        kernel.advance(X, K, z, 0.37, out)
        t += out[0]
    return t


def slow_pieces(M, h):
    """ns per call of the slow step's pieces in each mode slot, from a state near a contact switch."""
    rng = np.random.default_rng(1)
    z = np.zeros(kernel.NZ)
    z[: kernel.NX] = rng.normal(size=kernel.NX) * 1e-3
    z[kernel.IA: kernel.IA + kernel.NC] = rng.normal(size=kernel.NC) * 0.1
    z[-1] = 1.0
    X = np.zeros((int(M.K.max()) + 1, kernel.NX))
    coef = np.zeros(int(M.K.max()) + 1)
    pts = np.zeros(3 * kernel.PTS)
    out = np.zeros(kernel.NZ)
    rows = []
    for s in range(3):
        _series_loop(M, s, z, h, X, 10)
        K = int(kernel.series(M.A, M.B, M.c, M.K, s, z, h, X))  # this state's degree, at most the slot's M.K[s]
        for piece, fn, args in (("Taylor series", _series_loop, (M, s, z, h, X)),
                                ("switch search", _locate_loop, (M, s, X, K, coef, pts)),
                                ("advance", _advance_loop, (X, K, z, out))):
            fn(*args, 10)
            t, _, _ = timeit(lambda fn=fn, args=args: fn(*args, N_CALLS), repeat=3)
            rows.append({"what": f"slot {s} (mode {s - 1}), degree {K} of {M.K[s]}: {piece}", "value": t / N_CALLS * 1e9,
                         "unit": "ns"})
    return rows


class Ten(NamedTuple):
    a0: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    a3: np.ndarray
    a4: np.ndarray
    a5: np.ndarray
    a6: np.ndarray
    a7: np.ndarray
    a8: np.ndarray
    a9: np.ndarray


@jit
def _body_args(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, k):
    v = a0[0] * a1[0] + a2[0] * a3[0] + a4[0] * a5[0] + a6[0] * a7[0] + a8[0] * a9[0]
    if k % 7 == 0:
        v += a0[1] + a9[1]
    a0[0] = v * 1e-9
    return v


@jit
def _body_tuple(t, k):
    return _body_args(t.a0, t.a1, t.a2, t.a3, t.a4, t.a5, t.a6, t.a7, t.a8, t.a9, k)


@jit
def _body_one(a, k):
    v = a[0, 0] * a[1, 0] + a[2, 0] * a[3, 0] + a[4, 0] * a[5, 0] + a[6, 0] * a[7, 0] + a[8, 0] * a[9, 0]
    if k % 7 == 0:
        v += a[0, 1] + a[9, 1]
    a[0, 0] = v * 1e-9
    return v


@jit
def _calls_args(t, n):
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9 = t
    s = 0.0
    for k in range(n):
        s += _body_args(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, k)
    return s


@jit
def _calls_tuple(t, n):
    s = 0.0
    for k in range(n):
        s += _body_tuple(t, k)
    return s


_body_args_free = jit_free(_body_args.py_func)


@jit_free
def _body_tuple_free(t, k):
    return _body_args_free(t.a0, t.a1, t.a2, t.a3, t.a4, t.a5, t.a6, t.a7, t.a8, t.a9, k)


@jit_free
def _calls_tuple_free(t, n):
    s = 0.0
    for k in range(n):
        s += _body_tuple_free(t, k)
    return s


@jit_free
def _body_ref_free(ref, k):
    t = kernel.deref(ref)
    return _body_args_free(t.a0, t.a1, t.a2, t.a3, t.a4, t.a5, t.a6, t.a7, t.a8, t.a9, k)


@jit_free
def _calls_ref_free(t, n):
    ref = kernel.by_ref(t)  # once, before the loop (as kernel.run_block)
    s = 0.0
    for k in range(n):
        s += _body_ref_free(ref, k)
    return s


@jit
def _calls_one(a, n):
    s = 0.0
    for k in range(n):
        s += _body_one(a, k)
    return s


lanes_jit = nb.njit(fastmath={"contract"}, error_model="numpy", _nrt=False)  # as kernel.run_block (jit_lanes)


@lanes_jit
def _quiet_loop(F, reg, h, bound, n, lanes):
    s = 0.0
    for k in range(n):
        kernel.lanes_quiet(F, reg, 1, 5, k, 4, h, bound, True, lanes)
        s += F[kernel.L_Q * len(lanes)]
    return s


@lanes_jit
def _metric_loop(F, t1, h, r0, n, lanes):
    s = 0.0
    for k in range(n):
        kernel.lanes_metric(F, t1 + (k + 1) * h, r0, lanes)
        s += F[kernel.L_SPLIT * len(lanes)]
    return s


def quiet_pieces(model, G):
    """ns per block step (and per lane) of the quiet test and the metric piece, on the rows that a population
    of ``G`` (pi, physical, blocks of 8) left in its last block."""
    scenario = Scenario(variant=VARIANT, backlash_model="physical", horizon=HORIZON)
    M, S, Rw = kernel_inputs(model, scenario, G)
    block = kernel.new_block(S.m, S.cap, int(M.K.max()))
    n = G.shape[0]
    acc, flags, nsw = np.zeros((n, N_ACC)), np.zeros(n, np.int64), np.zeros(n, np.int64)
    kernel.run_population(M, S, Rw, block, acc, flags, nsw, new_record(0, 0))
    W = kernel.W_BLOCK
    F0 = block.F[: kernel.N_LROWS * W].copy()
    rows = []
    for what, fn, args in (("the quiet test (lanes_quiet)", _quiet_loop, (block.reg, S.h, S.bound)),
                           ("the metric piece (lanes_metric)", _metric_loop, (S.t_end, S.h, S.r0))):
        F = F0.copy()
        fn(F, *args, 10, kernel.LANES_BLOCK)
        t, _, _ = timeit(lambda fn=fn, args=args: fn(F0.copy(), *args, N_CALLS, kernel.LANES_BLOCK), repeat=3)
        rows += [{"what": f"block of {W}, {what}: a block step", "value": t / N_CALLS * 1e9, "unit": "ns"},
                 {"what": f"block of {W}, {what}: a lane", "value": t / N_CALLS / W * 1e9, "unit": "ns"}]
    return rows


def call_overhead():
    """ns per call of a compiled function doing ten multiply-adds on ten arrays, by how the arrays come in."""
    t = Ten(*(np.random.default_rng(i).random(4) for i in range(10)))
    a = np.stack(list(t))
    rows = []
    for what, fn, arg in (("ten arrays as arguments", _calls_args, t), ("ten arrays in a NamedTuple", _calls_tuple, t),
                          ("one 2-D array", _calls_one, a),
                          ("ten arrays in a NamedTuple, without numba's memory manager", _calls_tuple_free, t),
                          ("the NamedTuple by reference (kernel.by_ref), without numba's memory manager",
                           _calls_ref_free, t)):
        fn(arg, 10)
        dt, _, _ = timeit(lambda fn=fn, arg=arg: fn(arg, N_CALLS * 5), repeat=3)
        rows.append({"what": f"call of a compiled function, {what}", "value": dt / (N_CALLS * 5) * 1e9, "unit": "ns"})
    return rows


def main():
    use_cached_kernel()  # the kernel is run directly below: the code the engine runs, from numba's cache
    model = study.load_model()
    gains = np.array(model.published_gains)
    G40 = gains * np.random.default_rng(2024).uniform(0.7, 1.3, (40, 4))
    rows = []
    t_quiet = {}
    for label, G in (("40 gain sets, blocks of 8 lanes", G40), ("one gain set alone", gains[None, :])):
        t_none, _, n_steps, _ = population_run(model, "none", G)
        t_quiet[G.shape[0] > 1] = t_none / n_steps
        rows.append({"what": f"quiet step, no backlash, {label}", "value": t_none / n_steps * 1e9, "unit": "ns"})
        rows.append({"what": f"quiet step, no backlash, {label}: GFlop/s", "value": FLOPS_PER_STEP / t_none * n_steps / 1e9,
                     "unit": "GFlop/s"})
    M = None
    for label, G in (("Table 3's gains", gains[None, :]), ("40 gain sets", G40)):
        t, (nsw, nfull, nslow), _, M = population_run(model, "physical", G)
        per_full = (t - (n_steps - nfull) * t_quiet[G.shape[0] > 1]) / nfull
        rows += [
            {"what": f"physical, {label}: time per simulation", "value": t * 1e3, "unit": "ms"},
            {"what": f"physical, {label}: switches", "value": nsw, "unit": "per simulation"},
            {"what": f"physical, {label}: full steps", "value": nfull, "unit": "per simulation"},
            {"what": f"physical, {label}: slow steps", "value": nslow, "unit": "per simulation"},
            {"what": f"physical, {label}: a full step, on average", "value": per_full * 1e6, "unit": "us"},
            {"what": f"physical, {label}: share of the time in full steps", "value": 100 * per_full * nfull / t,
             "unit": "%"},
        ]
    rows += slow_pieces(M, model.numerics.step("pi"))
    rows += call_overhead()
    rows += quiet_pieces(model, G40)
    df = pd.DataFrame(rows)
    study.atomic.atomic_write(ROOT / "bench" / "results" / "kernel.csv", lambda tmp: df.to_csv(tmp, index=False),
                              make_dirs=True)
    print()
    print(f"where the exact kernel's time goes ({VARIANT}, {HORIZON} s, {n_steps} steps)")
    print()
    print("| what | value | unit |")
    print("|---|---|---|")
    for _, r in df.iterrows():
        print(f"| {r.what} | {r.value:.4g} | {r.unit} |")


if __name__ == "__main__":
    main()

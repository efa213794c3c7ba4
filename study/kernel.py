"""The exact engine's compiled kernel, in named pieces.

The arrays come in typed structures (NamedTuples, built by :mod:`study.engine`):

* :class:`Maps`, shared by every gain set: the exact per-mode step maps of
  :mod:`study.discretise` (they do not depend on the gains), indexed by the
  mode slot ``mode + 1``;
* :class:`Rows`, one row per gain set: the controller rows that map the state
  to the two delayed signals ``a = Ca x + Da r0`` and ``b = Cb x + Db r0``,
  and the rows of their slopes and curvatures; :class:`Gain` is one gain
  set's row, what the pieces of a step take;
* :class:`Settings`: the step ``h``, the delay ``m`` in steps, the horizon, the
  divergence bound and the chatter cap.

The kernel is compiled without numba's memory manager (``_nrt=False``; only
:func:`new_block` allocates): with it, every array that a piece took from a
structure, or that was passed under a condition, cost an atomic reference
count, and a full step touches about 60 arrays (measured: 3.5 us a full step
with them, 2.0 us without; ``bench/bench_kernel.py``). So the pieces may take
the structures freely. The pieces are inlined; the two functions of a full
step that are compiled on their own take the structures by reference
(:func:`by_ref`, :func:`deref`): numba would copy their arrays at every call.

:func:`run_population` runs the gain sets in blocks of ``W_BLOCK`` = 8 in lock
step (:func:`run_block`; the rest one by one, as blocks of one), one grid step
at a time:

1. the quiet step of every lane as SIMD vectors: each lane holds its own copy
   of the rows it needs (its mode slot's maps, its gain set's controller rows)
   in one flat array ``F``, so the lanes run the same multiply-adds;
   :func:`lanes_map` reads the delayed interval's data from the block's
   registers (lane innermost) and gives the end state
   ``x+ = Phi x + GamH U + aff``, the guards' values and slopes, the slope and
   curvature of ``wl`` (as a third guard), and writes every lane's register
   entries in place (emitted code, :func:`_quiet_rows`; a lane that is not
   quiet overwrites its own in its full step);
   :func:`lanes_quiet` tests which lanes' steps stay quiet (the guards' Hermite
   cubic test :func:`graze`, no echo of a past switch, smooth delayed signals);
   :func:`lanes_metric` adds the metric piece;
2. lane by lane, a lane whose step is not quiet runs :func:`full_step` for that step:
   :func:`fast_step` and :func:`guard_test`; where the delayed interval holds
   one past switch, :func:`echo_step` (the map of one input piece extended
   over the step, plus the response to the other's difference from it, from
   zero at the kink); and :func:`slow_step` where the step may hold a switch,
   or the echo step cannot take it: the state's
   Taylor series in the step (:func:`series`), the switch located on the
   guard's polynomial (:func:`locate_switch`), the switch itself
   (:func:`take_switch`), the rest of the step in the new mode; where the
   delayed interval holds a past switch, the inputs' kink there is stored as
   a kink of its own (:func:`_store_echo`), for one delay later;
   :func:`push_register` and the right limits where the delayed signals kink;
   :func:`close_step`, the metric piece and the divergence test.

A lane's sequence of operations does not depend on the block's width or on
its place in it, so a gain set gets the same bits alone or in a population.

The register of the delayed signals (values, one-sided slopes and curvatures)
is a ring of ``m + 2`` entries, so that memory does not grow with the horizon.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic
from numba.np.arrayobj import make_view

from .accumulator import (
    BAND,
    CHATTER,
    DIVERGED,
    I_EEND,
    I_IAE,
    I_ISE,
    I_ITAE,
    I_ITSE,
    I_TDIV,
    I_TLAST,
    I_TMIN,
    I_TPEAK,
    I_WMAX,
    I_WMIN,
    N_ACC,
    TRUNCATED,
    acc_init,
    accumulate,
    add_split,
    bump,
    cubic_slope,
    herm,
    is_calm,
    is_quiet,
    mark_load_step,
    piece_range,
    quiet_terms,
)
from .discretise import TAYLOR_TOL
from .jitcache import njit

# reassociation lets LLVM overlap the short dot products (deterministic for one build: a gain set runs the
# same code alone or in a population, so it gets the same bits); no finite-math flags, so NaN tests stay
# valid; error_model "numpy": a division by zero gives inf/NaN (caught as divergence), never an exception
jit = njit(fastmath={"reassoc", "contract"}, nogil=True, error_model="numpy", _nrt=False)
# the pieces of a step are inlined in numba's IR: each array argument of a call is passed as seven machine
# words, and a call of the fast step with its seventeen arrays cost more than the step (measured)
jit_step = njit(fastmath={"reassoc", "contract"}, nogil=True, error_model="numpy", inline="always",
                _nrt=False)
# allocating the work arrays needs numba's memory manager
jit_alloc = njit()
# the lanes' loops: contraction (FMA) but no reassociation, so that a lane's sequence of operations is the same
# at every block width and place (the scalar pieces they call are compiled on their own, as above)
jit_lanes = njit(fastmath={"contract"}, nogil=True, error_model="numpy", _nrt=False)

@intrinsic(prefer_literal=True)
def _copy_vector(typingctx, dst, doff, src, soff, width):
    """``dst[doff:doff + width] = src[soff:soff + width]`` as one vector load and store (``width`` a literal).

    LLVM does not vectorise such copies between two arrays itself: it cannot
    prove that they do not overlap, and copied them one double at a time.
    """
    n = width.literal_value

    def codegen(context, builder, sig, args):
        d, do, s, so, _ = args
        dptr = builder.gep(context.make_array(sig.args[0])(context, builder, d).data, [do])
        sptr = builder.gep(context.make_array(sig.args[2])(context, builder, s).data, [so])
        vec = ir.VectorType(ir.DoubleType(), n).as_pointer()
        builder.store(builder.load(builder.bitcast(sptr, vec), align=8), builder.bitcast(dptr, vec), align=8)
        return context.get_dummy_value()

    return types.void(dst, doff, src, soff, width), codegen


@intrinsic
def by_ref(typingctx, val):
    """A pointer to a copy of the structure ``val`` in the calling function's frame, for :func:`deref`.

    numba passes a NamedTuple by value, seven to eleven machine words for each
    of its arrays: a full step's structures (the maps, the gain sets' rows, the
    lanes, the record) are some 600 words a call, copied onto the stack at
    every call of a function compiled on its own (measured: about 0.2 us of a
    full step's 1.24 us for each of its two calls). A pointer is one word.

    The pointer is valid until the calling function returns, and the
    structure must not change while it is used (its arrays' contents may):
    take it once, before the loops (:func:`run_block`).
    """
    def codegen(context, builder, sig, args):
        ptr = cgutils.alloca_once_value(builder, args[0])
        return builder.bitcast(ptr, context.get_value_type(sig.return_type))

    return types.CPointer(val)(val), codegen


@intrinsic
def deref(typingctx, ref):
    """The structure that ``ref`` (from :func:`by_ref`) points to.

    The load is marked invariant (the structure does not change while it is
    used), so LLVM loads each field where it is used, and only the fields used.
    """
    def codegen(context, builder, sig, args):
        ptr = builder.bitcast(args[0], context.get_value_type(sig.return_type).as_pointer())
        val = builder.load(ptr)
        val.set_metadata("invariant.load", builder.module.add_metadata([]))
        return val

    return ref.dtype(ref), codegen


@intrinsic
def _matrix_view(typingctx, P, off, n, w):
    """``P[off:off + n * w]`` (a C-contiguous vector) as an (n, w) matrix: a view, as ``reshape`` gives it,
    without ``reshape``'s checks, which inlined in the full step made a population 1.1-1.5x as slow
    (measured, alternated processes)."""
    ret = types.Array(types.float64, 2, "C")

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        item = context.get_constant(types.intp, 8)
        data = builder.gep(ary.data, [args[1]])
        view = make_view(context, builder, aryty, ary, ret, data, [args[2], args[3]], [builder.mul(args[3], item), item])
        return impl_ret_borrowed(context, builder, ret, view._getvalue())

    return ret(P, types.intp, types.intp, types.intp), codegen


VEC = 4  # lanes in one SIMD vector of a block's rows (AVX2: four doubles), for the copies and the emitted code


@njit(inline="always", _nrt=False)
def copy_lanes(dst, doff, src, soff, lanes):
    """``len(lanes)`` consecutive doubles from ``src[soff]`` to ``dst[doff]``: SIMD copies for a block.

    In vectors of VEC: a row that the lanes' code has just written in vectors of
    four is then read back from the store buffer; one load of eight spanning two
    such stores cannot be (measured: a block 4 % slower).
    """
    if len(lanes) == W_BLOCK:
        for half in range(0, W_BLOCK, VEC):
            _copy_vector(dst, doff + half, src, soff + half, VEC)
    else:
        for l in range(len(lanes)):
            dst[doff + l] = src[soff + l]


# layout of the augmented state z (see study.discretise): x, the two quintic inputs, 1
NX = 6
NC = 6  # coefficients per delayed signal
IA = NX
IB = NX + NC
NZ = NX + 2 * NC + 1
# register columns per grid point: value, slope h*f' (left, right), curvature h^2 f'' (left, right)
RV, RFL, RFR, RSL, RSR = range(5)
N_RCOL = 5
# kink columns: t, then for a and for b: value, slope left, slope right, curvature left, curvature right; then
# the kink's generation: 1 at a switch, 2 at its echo Td later, where the delayed inputs' kinks reach a and b
# through the plant (their curvature jumps where the inputs' slopes do: _store_echo)
N_KINK = 12
K_GEN = 11
# integer and float state of a lane between the pieces; S_NFULL, S_NSLOW count the full and slow steps
# (where a simulation's time goes: bench/bench_kernel.py)
S_MODE, S_KQ, S_KN, S_FLAGS, S_NSW, S_NREC, S_NFULL, S_NSLOW = range(8)
N_IST = 8
LOADED = 3  # mode slots under a load step: slot + LOADED (study.discretise)
# a lane's metric piece: its start (time, wl, slope and curvature right of it), and the next echo of a switch
F_TPREV, F_YPREV, F_DYPREV, F_DDYPREV, F_KNEXT = range(5)
N_FST = 5


class Maps(NamedTuple):
    """The exact per-mode maps, shared by every gain set (see :class:`study.discretise.Discretisation`)."""

    Phi: np.ndarray
    GamH: np.ndarray
    aff: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    K: np.ndarray
    ng: np.ndarray
    G: np.ndarray
    g0: np.ndarray
    target: np.ndarray
    reset: np.ndarray
    Ts_row: np.ndarray
    Ts0: np.ndarray
    H5: np.ndarray
    GA: np.ndarray  # (S, 2, 6) a guard's slope from the state: G x' = GA x + GB u + Gc
    GB: np.ndarray  # (S, 2, 2)
    Gc: np.ndarray  # (S, 2)
    WLA: np.ndarray  # (S, 6) the curvature of wl from the state: wl'' = WLA x + WLB u + WLc (study.engine)
    WLB: np.ndarray  # (S, 2)
    WLc: np.ndarray  # (S,)
    slot_rows: np.ndarray  # (S, N_SLOT_ROWS) a lane's rows of each slot, in F's order (slot_rows, load_slot)
    slot_moves: np.ndarray  # (S + 1, S, 2, N_SLOT_ROWS) the rows load_slot copies (slot_moves)
    n_moves: np.ndarray  # (S + 1, S, 2) how many


class Rows(NamedTuple):
    """Controller rows, one per gain set: ``a = Ca x + Dar``, and per mode slot s (``study.engine``) the rows
    of its slope and curvature side by side in ``Pa`` (:data:`DERIVED`): ``a' = CaA[s] x + CaB[s] u + Cac[s]``
    with ``CaA[s] = Ca A[s]``, ``CaB[s] = Ca B[s]``, ``Cac[s] = Ca c[s]``, and
    ``CaA[s] x' = CaAA[s] x + CaAB[s] u + CaAc[s]`` with ``CaAA[s] = Ca A[s] A[s]`` and so on (the rows of
    :class:`Gain`); the same for b in ``Cb``, ``Dbr``, ``Pb``."""

    Ca: np.ndarray  # (n, 6)
    Cb: np.ndarray  # (n, 6)
    Dar: np.ndarray  # (n,)  Da r0
    Dbr: np.ndarray  # (n,)
    Pa: np.ndarray  # (n, S * DERIVED_WIDTH): CaA, CaB, Cac, CaAA, CaAB, CaAc, each S slots of its width
    Pb: np.ndarray


# the widths of the derived rows in Rows.Pa per slot, in their order there: A, B, c, A A, A B, A c; their
# offsets (times the number of slots) and the total
DERIVED = (NX, 2, 1, NX, 2, 1)
D_A, D_B, D_C, D_AA, D_AB, D_AC, DERIVED_WIDTH = (0, *itertools.accumulate(DERIVED))

# one gain set's rows (row i of Rows; Dar and Dbr scalars there, Pa and Pb split into their parts, (S, width)
# or (S,) for the widths of 1): what the pieces of a step take
Gain = NamedTuple("Gain", [(f, float if f in ("Dar", "Dbr") else np.ndarray) for f in (
    "Ca", "Cb", "Dar", "Dbr", "CaA", "CbA", "CaB", "CbB", "Cac", "Cbc", "CaAA", "CbAA", "CaAB", "CbAB", "CaAc",
    "CbAc")])


class Settings(NamedTuple):
    h: float  # step, s
    m: int  # delay in steps, Td = m h
    r0: float  # step amplitude, rad/s
    n_steps: int
    t_end: float  # horizon, s
    slot0: int  # mode slot at t = 0
    bound: float  # divergence bound on |wm|, |wl|, rad/s
    cap: int  # switches per step
    Tc: float  # actuator lag, s (for the recorded command u)
    has_b: bool  # the variant has a derivative path (b is not identically 0)
    k_load: int  # grid point of the load step (t = k_load h), -1 for none


class Record(NamedTuple):
    """Where one gain set's trajectory goes (length 0: not kept)."""

    t: np.ndarray
    x: np.ndarray  # (n, 6)
    mode: np.ndarray
    Ts: np.ndarray
    Tm: np.ndarray
    u: np.ndarray
    sw_t: np.ndarray
    sw_mode: np.ndarray


class Lane(NamedTuple):
    """One gain set's state and work arrays (views of a :class:`Block`'s lanes, reset per gain set by :func:`_start`)."""

    x: np.ndarray  # state at the step's start
    xn: np.ndarray  # state at the step's end
    xd: np.ndarray  # its slope (left limit)
    xdR: np.ndarray  # slope right of the step's start
    ue: np.ndarray  # a, b and their slopes at the step's end (left limits)
    # (m + 3, 5) register of a for the full steps; the last entry stays zero (t < 0). The block's ``reg`` holds
    # every entry; a full step loads the ones it reads and stores the one it writes (lane_full_step)
    ra: np.ndarray
    rb: np.ndarray
    kinks: np.ndarray  # (KR, N_KINK) the delayed signals at each recent switch and echo (a ring)
    ist: np.ndarray  # S_MODE, S_KQ, S_KN, S_FLAGS, S_NSW, S_NREC, S_NFULL, S_NSLOW
    fst: np.ndarray  # F_TPREV, F_YPREV, F_DYPREV, F_DDYPREV, F_KNEXT
    z: np.ndarray  # work of the slow step: augmented state, ...
    z2: np.ndarray
    tmp: np.ndarray
    coef: np.ndarray  # a guard's polynomial
    pts: np.ndarray  # its search's samples: points, values, slopes (3 PTS)
    data: np.ndarray  # Hermite data of the delayed interval
    xdd: np.ndarray
    bp: np.ndarray  # breakpoints of the inputs in a step
    pdat: np.ndarray  # Hermite data of each input piece
    X: np.ndarray  # (K + 1, 6) the state's Taylor coefficients


@jit_step
def _derived(P, S, o, w):
    """The (S, w) part at offset ``o * S`` of a gain set's derived rows ``P`` (``Rows.Pa``, ``Rows.Pb``)."""
    return _matrix_view(P, o * S, S, w)


@jit_step
def gain_rows(Rw, i):
    """Gain set i of ``Rw`` as a :class:`Gain` (views, no copy)."""
    S = Rw.Pa.shape[1] // DERIVED_WIDTH
    pa, pb = Rw.Pa[i], Rw.Pb[i]
    return Gain(Rw.Ca[i], Rw.Cb[i], Rw.Dar[i], Rw.Dbr[i], _derived(pa, S, D_A, NX), _derived(pb, S, D_A, NX),
                _derived(pa, S, D_B, 2), _derived(pb, S, D_B, 2), pa[D_C * S:D_AA * S], pb[D_C * S:D_AA * S],
                _derived(pa, S, D_AA, NX), _derived(pb, S, D_AA, NX), _derived(pa, S, D_AB, 2),
                _derived(pb, S, D_AB, 2), pa[D_AC * S:DERIVED_WIDTH * S], pb[D_AC * S:DERIVED_WIDTH * S])


@jit_step
def mode_of(s):
    """The backlash mode (-1, 0, +1) of a mode slot, with or without the load."""
    return s % LOADED - 1


@jit_step
def _dot(r, x):
    v = 0.0
    for j in range(NX):
        v += r[j] * x[j]
    return v


@jit_step
def _copy(src, dst, n):
    """dst[:n] = src[:n], written out: a slice copy would need numba's memory manager, which the kernel runs without."""
    for q in range(n):
        dst[q] = src[q]


@jit_step
def _dot_row(T, s, r, x):
    """Row r of slot s of a per-slot matrix T (n_slots, n_rows, 6) times x (a guard of G, a row of A)."""
    v = 0.0
    for j in range(NX):
        v += T[s, r, j] * x[j]
    return v


@jit_step
def _deriv(A, B, c, s, x, u0, u1, out):
    """out = dx/dt in mode slot s (the first 6 entries of x are used)."""
    for i in range(NX):
        v = c[s, i] + B[s, i, 0] * u0 + B[s, i, 1] * u1
        for j in range(NX):
            v += A[s, i, j] * x[j]
        out[i] = v


@jit_step
def _end_slopes(A, B, c, s, x, u0, u1, du0, du1, xd, xdd):
    """x' and x'' where the inputs are (u0, u1) with slopes (du0, du1)."""
    _deriv(A, B, c, s, x, u0, u1, xd)
    for i in range(NX):
        v = B[s, i, 0] * du0 + B[s, i, 1] * du1
        for j in range(NX):
            v += A[s, i, j] * xd[j]
        xdd[i] = v


@jit_step
def _wl_curvature(A, B, s, xd, du0, du1):
    """wl'' in mode slot s from the state's slope ``xd`` and the inputs' slopes (row 1 of :func:`_end_slopes`)."""
    v = B[s, 1, 0] * du0 + B[s, 1, 1] * du1
    for j in range(NX):
        v += A[s, 1, j] * xd[j]
    return v


@jit
def _poly_fd(coef, K, x):
    """p(x) and p'(x) of ``coef[:K + 1]`` by Horner, the two recurrences side by side: they are independent
    chains of K multiply-adds, so the pair costs one chain's latency."""
    v = coef[K]
    d = K * coef[K]
    for k in range(K - 1, 0, -1):
        v = v * x + coef[k]
        d = d * x + k * coef[k]
    if K > 0:
        v = v * x + coef[0]
    return v, d


@jit
def _poly_root(coef, K, lo, hi, x0):
    """Root of a polynomial bracketed by p(lo) < 0 <= p(hi): safeguarded Newton from ``x0`` in (lo, hi].

    Returns ``hi`` with ``p(hi) >= 0`` once ``hi - lo <= 1e-15 max(1, hi)``.
    Newton converges from one side, so the bracket's other end stays where
    it was: once its step falls below the tolerance, the next point is half a
    tolerance across, which closes the bracket. (Without that probe, the
    stalled step fell back to bisection from the far end: 21 evaluations a
    root on average, 51 at worst, instead of about 5.)
    """
    x = x0
    for _ in range(100):
        f, d = _poly_fd(coef, K, x)  # the slope with the value: the same latency
        if f >= 0.0:
            hi = x
        else:
            lo = x
        tol = 1e-15 * max(1.0, hi)
        if hi - lo <= tol:
            return hi
        xn = x - f / d if d != 0.0 else 0.5 * (lo + hi)
        if abs(xn - x) <= tol:
            xn = x - 0.5 * tol if f >= 0.0 else x + 0.5 * tol
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        x = xn
    return hi


N_SAMPLES = 8  # intervals of the sampled search of a guard's first crossing
PTS = 16  # the search's work (Lane.pts): points, values and slopes in rows of PTS >= N_SAMPLES + 1 entries


def _splat(builder, x, n):
    """Emitted code: the scalar ``x`` (a double or a boolean) in every lane of a vector of n."""
    ty = ir.VectorType(x.type, n)
    v = builder.insert_element(ir.Constant(ty, ir.Undefined), x, ir.Constant(ir.IntType(32), 0))
    return builder.shuffle_vector(v, ir.Constant(ty, ir.Undefined), ir.Constant(ir.VectorType(ir.IntType(32), n), [0] * n))


N_POINT_VECS = 3  # the sampled search's points in SIMD vectors of VEC (the last one's spare lanes at dmax)
assert N_SAMPLES + 1 <= N_POINT_VECS * VEC <= PTS, "the search's points fill whole vectors of its rows"


@intrinsic
def _horner_points(typingctx, coef, K, pts):
    """:func:`_poly_at`'s recurrences, emitted as SIMD vectors of VEC points (``llvm.fma.v4f64``): per degree,
    ``v = v x + c_k`` and ``d = d x + k c_k`` for every point, each lane the scalar fused multiply-add of
    :func:`_poly_fd` (the same bits). The values are carried in registers from degree to degree."""
    assert coef.layout == "C" and pts.layout == "C" and coef.ndim == pts.ndim == 1, "contiguous vectors"

    def codegen(context, builder, sig, args):
        f64, i64 = ir.DoubleType(), ir.IntType(64)
        vt = ir.VectorType(f64, VEC)
        fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt] * 3), f"llvm.fma.v{VEC}f64")
        cptr = context.make_array(sig.args[0])(context, builder, args[0]).data
        pptr = context.make_array(sig.args[2])(context, builder, args[2]).data
        K_ = context.cast(builder, args[1], sig.args[1], types.int64)

        def row(off):  # pts[off:off + VEC] as a vector's address
            return builder.bitcast(builder.gep(pptr, [ir.Constant(i64, off)]), vt.as_pointer())

        def splat(x):
            return _splat(builder, x, VEC)

        def coef_at(k):
            return builder.load(builder.gep(cptr, [k]))

        def step(slots, c):  # slot = slot x + c, every vector of points
            for slot, x in zip(slots, xs):
                builder.store(builder.call(fma, [builder.load(slot), x, c]), slot)

        xs = [builder.load(row(VEC * j), align=8) for j in range(N_POINT_VECS)]
        top = coef_at(K_)
        v = [cgutils.alloca_once_value(builder, splat(top)) for _ in xs]  # promoted to registers by LLVM
        d = [cgutils.alloca_once_value(builder, splat(builder.fmul(builder.sitofp(K_, f64), top))) for _ in xs]
        with cgutils.for_range_slice(builder, builder.sub(K_, ir.Constant(i64, 1)), ir.Constant(i64, 0),
                                     ir.Constant(i64, -1), inc=False) as (k, _):
            ck = coef_at(k)
            step(v, splat(ck))
            step(d, splat(builder.fmul(builder.sitofp(k, f64), ck)))
        with builder.if_then(builder.icmp_signed(">", K_, ir.Constant(i64, 0))):
            step(v, splat(coef_at(ir.Constant(i64, 0))))
        for j in range(N_POINT_VECS):
            builder.store(builder.load(v[j]), row(PTS + VEC * j), align=8)
            builder.store(builder.load(d[j]), row(2 * PTS + VEC * j), align=8)
        return context.get_dummy_value()

    return types.void(coef, K, pts), codegen


@jit_step
def _poly_at(coef, K, pts):
    """p and p' at the N_SAMPLES + 1 points ``pts[:N_SAMPLES + 1]`` into the rows ``pts[PTS:]`` and ``pts[2 PTS:]``.

    The recurrences of the points run side by side: one after the other, each
    is a chain of K dependent multiply-adds (K is about 30 in the play), and
    the search's time was that latency. They run as SIMD vectors of points
    (:func:`_horner_points`): numba's scalar code for the nine points' pairs of
    recurrences, carried in tuples, spilled its registers (README). Each point
    gets the same operations as :func:`_poly_fd`, so the same bits.
    """
    for q in range(N_SAMPLES + 1, N_POINT_VECS * VEC):
        pts[q] = pts[N_SAMPLES]
    _horner_points(coef, K, pts)


@jit_step
def _cubic_root(a, b, fa, fb, da, db):
    """A start for Newton on a bracket ``[a, b]`` (``fa < 0 <= fb``, slopes ``da``, ``db``): the root of the
    cubic Hermite through its ends, by two Newton steps from the secant's; ``b`` where a step leaves it."""
    w = b - a
    ma, mb = w * da, w * db
    t = fa / (fa - fb)
    for _ in range(2):
        qa, qb = cubic_slope(fa, fb, ma, mb)
        d = (qa * t + qb) * t + ma
        tn = t - herm(t, fa, fb, ma, mb) / d if d != 0.0 else -1.0
        if not (0.0 < tn <= 1.0):
            return b
        t = tn
    return a + t * w


@jit
def _first_crossing(coef, K, dmax, eps, pts):
    """First ``x`` in (eps, dmax] where the guard polynomial reaches zero, or -1 (``pts``: work, 3 PTS entries).

    The polynomial is sampled at N_SAMPLES + 1 points; the first sample at or
    above zero, or the first interval with an interior maximum that may reach
    zero, brackets the crossing.
    """
    pts[0] = eps
    for q in range(1, N_SAMPLES + 1):
        pts[q] = eps + (dmax - eps) * q / N_SAMPLES
    _poly_at(coef, K, pts)
    if pts[PTS] >= 0.0:
        return eps
    for q in range(1, N_SAMPLES + 1):
        xp, vp, dp = pts[q - 1], pts[PTS + q - 1], pts[2 * PTS + q - 1]
        x, v, d = pts[q], pts[PTS + q], pts[2 * PTS + q]
        if v >= 0.0:
            return _poly_root(coef, K, xp, x, _cubic_root(xp, x, vp, v, dp, d))
        # an interior maximum: does it reach zero? (skip when the Hermite bound is far below)
        w = x - xp
        if dp > 0.0 and d < 0.0 and max(vp, v) + 0.5 * w * (dp - d) >= 0.0:
            lo, hi = xp, x
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                if _poly_fd(coef, K, mid)[1] > 0.0:
                    lo = mid
                else:
                    hi = mid
            xm = 0.5 * (lo + hi)
            if _poly_fd(coef, K, xm)[0] >= 0.0:
                return _poly_root(coef, K, xp, xm, xm)
    return -1.0


# --------------------------------------------------------------------------
# 1. the fast step


@jit_step
def map_data(Phi, GamH, aff, s, x, data, has_b, xn):
    """The exact map of mode slot s over one step, from state ``x`` and the delayed interval's Hermite data
    ``data`` (:func:`_step_data`'s): the end state ``xn``.

    The multiply-adds run in the order of a lane's quiet step (:func:`lanes_map`: the affine part, input a's
    six, the state's, input b's six): one map for the full step and the echo step.
    """
    for i in range(NX):
        v = aff[s, i]
        for jj in range(NC):
            v += GamH[s, i, jj] * data[jj]
        for j in range(NX):
            v += Phi[s, i, j] * x[j]
        if has_b:
            for jj in range(NC):
                v += GamH[s, i, NC + jj] * data[NC + jj]
        xn[i] = v


@jit_step
def fast_step(Phi, GamH, aff, A, B, c, s, x, ra, rb, ja, jb, h, has_b, data, xn, xd, ue):
    """The exact map of mode slot s over one step (:func:`map_data`): the end state ``xn``, its slope ``xd``
    and the inputs there ``ue`` (the full step).

    ``ja``, ``jb``: register entries at the ends of the delayed interval (right limits at its start, left
    limits at its end), read into ``data``.
    """
    _step_data(ra, rb, ja, jb, data)
    map_data(Phi, GamH, aff, s, x, data, has_b, xn)
    _end_inputs(ra, rb, jb, h, ue)
    _deriv(A, B, c, s, xn, ue[0], ue[1], xd)


@jit_step
def _end_inputs(ra, rb, jb, h, ue):
    """The inputs a, b and their slopes at the step's end (left limits of register entry ``jb``) into ue."""
    ue[0] = ra[jb, RV]
    ue[1] = rb[jb, RV]
    ue[2] = ra[jb, RFL] / h
    ue[3] = rb[jb, RFL] / h


@jit_step
def graze(gs, ge, gds, gde, h):
    """Does the Hermite cubic of a guard (ends ``gs < 0``, ``ge < 0``, slopes ``gds``, ``gde``) touch zero?"""
    if not (gds > 0.0 and gde < 0.0):
        return False
    ha = 6 * gs + 3 * h * gds - 6 * ge + 3 * h * gde
    hb = -6 * gs - 4 * h * gds + 6 * ge - 2 * h * gde
    hc = h * gds
    disc = hb * hb - 4 * ha * hc
    if not (disc >= 0.0 and ha != 0.0):
        return False
    sq = math.sqrt(disc)
    tol = -1e-12 * (abs(gs) + abs(ge)) - 1e-300
    for root in ((-hb - sq) / (2 * ha), (-hb + sq) / (2 * ha)):
        if 0.0 < root < 1.0 and herm(root, gs, ge, h * gds, h * gde) >= tol:
            return True
    return False


@jit_step
def guard_test(G, g0, ng, s, x, xn, xd, xdR, h):
    """May the step hold a switch? End past a guard of mode slot s, or a graze inside the step."""
    for gi in range(ng[s]):
        ge = g0[s, gi]
        gs = g0[s, gi]
        gde = 0.0
        gds = 0.0
        for j in range(NX):
            r = G[s, gi, j]
            ge += r * xn[j]
            gs += r * x[j]
            gde += r * xd[j]
            gds += r * xdR[j]
        if ge >= 0.0 or graze(gs, ge, gds, gde, h):
            return True
    return False


# --------------------------------------------------------------------------
# 2. the slow step


@jit_step
def _hermite5(d, o, H5, z, zo):
    """Quintic coefficients from Hermite data d[o:o+6] = (f0, F0, S0, f1, F1, S1) into z[zo:zo+6]."""
    for i in range(6):
        v = 0.0
        for jj in range(6):
            v += H5[i, jj] * d[o + jj]
        z[zo + i] = v


@jit_step
def _step_data(ra, rb, ja, jb, data):
    """Hermite data of the delayed interval: right limits at its start, left at its end."""
    for sig in range(2):
        r = ra if sig == 0 else rb
        o = sig * NC
        data[o] = r[ja, RV]
        data[o + 1] = r[ja, RFR]
        data[o + 2] = r[ja, RSR]
        data[o + 3] = r[jb, RV]
        data[o + 4] = r[jb, RFL]
        data[o + 5] = r[jb, RSL]


@jit_step
def _delayed_kinks(kinks, ist, tj, h, bp):
    """Breakpoints (fractions of the step) of the past switches inside the delayed interval (tj, tj + h)."""
    KR = kinks.shape[0]
    while ist[S_KQ] < ist[S_KN] and kinks[ist[S_KQ] % KR, 0] <= tj:
        ist[S_KQ] += 1
    nb_ = 0
    q = ist[S_KQ]
    while q < ist[S_KN] and kinks[q % KR, 0] < tj + h and nb_ < bp.shape[0]:
        bp[nb_] = (kinks[q % KR, 0] - tj) / h
        nb_ += 1
        q += 1
    return nb_


@jit_step
def _piece_data(kinks, kq, data, h, nb_, pdat):
    """Physical Hermite data (f0, f0', f0'', f1, f1', f1'') of a and b on each input piece."""
    KR = kinks.shape[0]
    for sig in range(2):
        o = sig * NC
        pdat[0, o + 0] = data[o + 0]
        pdat[0, o + 1] = data[o + 1] / h
        pdat[0, o + 2] = data[o + 2] / (h * h)
        pdat[nb_, o + 3] = data[o + 3]
        pdat[nb_, o + 4] = data[o + 4] / h
        pdat[nb_, o + 5] = data[o + 5] / (h * h)
    for q in range(nb_):
        kk = (kq + q) % KR
        for sig in range(2):
            o = sig * NC
            ko = 1 + 5 * sig
            # left of the switch ends piece q, right of it starts piece q + 1
            pdat[q, o + 3] = kinks[kk, ko]
            pdat[q, o + 4] = kinks[kk, ko + 1]
            pdat[q, o + 5] = kinks[kk, ko + 3]
            pdat[q + 1, o + 0] = kinks[kk, ko]
            pdat[q + 1, o + 1] = kinks[kk, ko + 2]
            pdat[q + 1, o + 2] = kinks[kk, ko + 4]


@jit_step
def _set_piece(pdat, ip, length, H5, h, z, tmp):
    """Moving input coefficients of piece ``ip`` (``length`` in steps) into z."""
    L = length * h
    for sig in range(2):
        o = sig * NC
        tmp[0] = pdat[ip, o + 0]
        tmp[1] = pdat[ip, o + 1] * L
        tmp[2] = pdat[ip, o + 2] * L * L
        tmp[3] = pdat[ip, o + 3]
        tmp[4] = pdat[ip, o + 4] * L
        tmp[5] = pdat[ip, o + 5] * L * L
        zo = IA if sig == 0 else IB
        scale = 1.0
        for i in range(6):
            v = 0.0
            for jj in range(6):
                v += H5[i, jj] * tmp[jj]
            z[zo + i] = v * scale  # coefficient of ((tau - tau_a) / h)^i
            scale /= length


@jit_step
def series(A, B, c, K, s, z, h, X):
    """Taylor coefficients ``X[k]`` of the state in powers of the step fraction, from z, in mode slot s.

    ``x(sigma) = sum_k X[k] sigma^k`` is the exact solution in the step
    (``exp(M h sigma) z`` of :mod:`study.discretise`), by its recurrence
    ``(k + 1) X[k+1] = h (A X[k] + B U[k] + c [k = 0])`` with ``U[k]`` the inputs'
    quintic coefficients in z: ``36 K`` multiply-adds, the rows of the augmented
    map are never formed. Returns the degree: ``K[s]`` at most (every term of the slot's map below
    ``discretise.TAYLOR_TOL`` over a whole step), less where this z's own terms fall below ``TAYLOR_TOL``
    of its largest entry two in a row once the inputs have entered (the play's stiff mode, theta_d -
    theta_b relaxing at k/c, sets the slot's degree, but has died out a few steps after a switch).
    """
    Ks = K[s]
    scale = 0.0
    for i in range(NZ):
        scale = max(scale, abs(z[i]))
    for i in range(NX):
        X[0, i] = z[i]
    last = _input_terms(A, B, c, s, z, X, min(NC, Ks), h, True)
    return _free_terms(A[s], X, NC, Ks, h, TAYLOR_TOL * scale, last) if Ks > NC else Ks


@jit_step
def _input_row(A, B, s, i, v, za, zb, x, inv):
    """Entry i of a term while the inputs' quintics enter: ``inv (v + B U + A x)`` (``U = (za, zb)``)."""
    v += B[s, i, 0] * za + B[s, i, 1] * zb
    for j in range(NX):
        v += A[s, i, j] * x[j]
    return v * inv


@jit_step
def _input_terms(A, B, c, s, z, X, n, h, with_c):
    """Terms 1 to n of the series while the inputs' quintics (in z) enter, into X:
    ``(k + 1) X[k+1] = h (A X[k] + B U[k] + c [k = 0, with_c])``; returns the last one's largest entry.
    The term is carried in a tuple from one degree to the next, as in :func:`_free_terms`."""
    x = (X[0, 0], X[0, 1], X[0, 2], X[0, 3], X[0, 4], X[0, 5])
    top = 0.0
    for k in range(n):
        inv = h / (k + 1)
        za, zb = z[IA + k], z[IB + k]
        w = k == 0 and with_c
        x = (_input_row(A, B, s, 0, c[s, 0] if w else 0.0, za, zb, x, inv),
             _input_row(A, B, s, 1, c[s, 1] if w else 0.0, za, zb, x, inv),
             _input_row(A, B, s, 2, c[s, 2] if w else 0.0, za, zb, x, inv),
             _input_row(A, B, s, 3, c[s, 3] if w else 0.0, za, zb, x, inv),
             _input_row(A, B, s, 4, c[s, 4] if w else 0.0, za, zb, x, inv),
             _input_row(A, B, s, 5, c[s, 5] if w else 0.0, za, zb, x, inv))
        top = 0.0
        for i in range(NX):
            X[k + 1, i] = x[i]
            top = max(top, abs(x[i]))
    return top


@jit_step
def _row_term(a, i, x, inv):
    """Entry i of the next free term, ``inv A x``."""
    v = 0.0
    for j in range(NX):
        v += a[i, j] * x[j]
    return v * inv


@jit_step
def _free_terms(a, X, k0, Ks, h, cut, last):
    """The series' terms from degree ``k0`` on, past the inputs' degree: ``(k + 1) X[k+1] = h A X[k]``; two
    negligible terms in a row (below ``cut``) end it. Returns the degree.

    The term is carried in a tuple (registers) from one degree to the next: read back from X, each degree
    waited for its own stores (about 20 % of the series' time).
    """
    x = (X[k0, 0], X[k0, 1], X[k0, 2], X[k0, 3], X[k0, 4], X[k0, 5])  # NX entries, written out (a tuple)
    for k in range(k0, Ks):
        inv = h / (k + 1)
        x = (_row_term(a, 0, x, inv), _row_term(a, 1, x, inv), _row_term(a, 2, x, inv), _row_term(a, 3, x, inv),
             _row_term(a, 4, x, inv), _row_term(a, 5, x, inv))
        top = 0.0
        for i in range(NX):
            X[k + 1, i] = x[i]
            top = max(top, abs(x[i]))
        if top + last <= cut:
            return k + 1
        last = top
    return Ks


assert NX == 6, "_free_terms writes the state's six entries out"


@jit_step
def advance(X, K, z, delta, out):
    """The augmented state ``delta`` steps on: the state from its series X, the inputs by a polynomial shift.

    The six Horner recurrences run side by side (the degree outside, the state's entries inside): each is a
    chain of K dependent multiply-adds, so one after the other took their latency six times.
    """
    _state_at(X, K, delta, out)
    for o in (IA, IB):
        _shift(z, o, delta, out)
    out[NZ - 1] = z[NZ - 1]


@jit_step
def _state_at(X, K, delta, out):
    """The state's series X (degree K) at fraction ``delta`` of the step, into ``out[:NX]``: Horner, the six
    recurrences side by side."""
    for i in range(NX):
        out[i] = X[K, i]
    for k in range(K - 1, -1, -1):
        for i in range(NX):
            out[i] = out[i] * delta + X[k, i]


@jit_step
def _shift(z, o, delta, out):
    """The moving coefficients ``z[o:o + NC]`` (powers of the step fraction) re-expanded ``delta`` later, into
    out: ``d_i(delta) = sum_j C(j, i) c_j delta^(j - i)``."""
    for i in range(NC):
        v = 0.0
        binom = 1.0
        dp = 1.0
        for j in range(i, NC):
            v += binom * z[o + j] * dp
            dp *= delta
            binom = binom * (j + 1) / (j + 1 - i)
        out[o + i] = v


@jit_step
def _stays_negative(coef, K, lo, hi, cmax):
    """A cheap proof that the guard's polynomial stays below zero on [lo, hi], so it needs no search.

    For ``0 <= x <= hi``: ``p(x) = c0 + x (c1 + sum_k c_k x^(k-1)) <= c0 + x s`` with
    ``s = c1 + sum_k max(c_k, 0) hi^(k-1)``, whose largest value on [lo, hi] is at
    ``lo`` when ``s < 0`` (a guard that starts at zero and moves away, as right
    after its switch) and at ``hi`` otherwise. Many guards of a slow step pass it
    (the far side of the gap): the search (:func:`_first_crossing`, 18
    evaluations of the polynomial) is then skipped, with the same result. The
    margin keeps the proof clear of the search's rounding.
    """
    sl = coef[1]
    r = 1.0
    for k in range(2, K + 1):
        r *= hi
        if coef[k] > 0.0:
            sl += coef[k] * r
    return coef[0] + (lo if sl < 0.0 else hi) * sl < -1e-12 * cmax


@jit_step
def locate_switch(G, g0, ng, s, X, K, rem, coef, pts):
    """First guard crossing of mode slot s within ``rem`` steps along the series X: (fraction, guard) or (-1, -1)."""
    best = -1.0
    bgi = -1
    for gi in range(ng[s]):
        cmax = 0.0
        for kk in range(K + 1):
            v = g0[s, gi] if kk == 0 else 0.0
            for j in range(NX):
                v += G[s, gi, j] * X[kk, j]
            coef[kk] = v
            cmax = max(cmax, abs(v))
        # the guard's effective degree on [0, 1]: drop negligible high terms
        Ke = K
        while Ke > 3 and abs(coef[Ke]) <= 1e-14 * cmax:  # far below discretise.TAYLOR_TOL
            Ke -= 1
        # a guard starts at zero right after a switch: look just past it, by a fixed fraction of the step (not of
        # what is left of it: the guard entered at a grazing contact starts with a slope at the rounding level,
        # and only far enough past the start does its curvature outweigh that)
        eps = min(1e-9, 0.5 * rem)
        if _stays_negative(coef, Ke, eps, rem, cmax):
            continue
        xr = _first_crossing(coef, Ke, rem, eps, pts)
        if xr >= 0.0 and (best < 0.0 or xr < best):
            best = xr
            bgi = gi
    return best, bgi


@jit_step
def _store_kink(M, C, lane, t, s_left, s_right, du_left, du_right, gen):
    """Values and one-sided slopes and curvatures of a and b at a kink at ``t`` (physical units), pushed on the
    ring: a switch (generation 1: the mode changes) or its echo (2: the inputs' slopes ``du`` change)."""
    kinks, ist, z, xd, xdd = lane.kinks, lane.ist, lane.z, lane.z2, lane.xdd
    KR = kinks.shape[0]
    if ist[S_KN] - ist[S_KQ] >= KR:  # more switches within one delay than the ring holds: chattering
        ist[S_FLAGS] |= CHATTER
        return
    q = ist[S_KN] % KR
    if ist[S_KN] == ist[S_KQ]:
        lane.fst[F_KNEXT] = t
    ist[S_KN] += 1
    kinks[q, 0] = t
    kinks[q, 1] = _dot(C.Ca, z) + C.Dar
    kinks[q, 6] = _dot(C.Cb, z) + C.Dbr
    kinks[q, K_GEN] = gen
    for side in range(2):
        du = du_left if side == 0 else du_right
        _end_slopes(M.A, M.B, M.c, s_left if side == 0 else s_right, z, z[IA], z[IB], du[0], du[1], xd, xdd)
        kinks[q, 2 + side] = _dot(C.Ca, xd)
        kinks[q, 4 + side] = _dot(C.Ca, xdd)
        kinks[q, 7 + side] = _dot(C.Cb, xd)
        kinks[q, 9 + side] = _dot(C.Cb, xdd)


@jit_step
def _store_echo(M, C, lane, qk, t, du_left, h):
    """The echo of kink ``qk`` of the ring at ``t`` (its time plus Td), where the inputs (``z``: right of it)
    take the kink's one-sided slopes: a and b keep their values and slopes, and their curvatures jump by
    ``C B`` times the jump of the inputs' slopes. Stored as a kink of its own where that jump is not zero, so
    that it splits the delayed interval one delay later (a smooth quintic across it would leave an h^2 error
    of the inputs there); an echo's own echo jumps in the third derivative only, and is not stored."""
    if lane.kinks[qk % lane.kinks.shape[0], K_GEN] != 1.0:
        return
    s = lane.ist[S_MODE]
    z = lane.z
    du_right = (z[IA + 1] / h, z[IB + 1] / h)
    d0 = du_right[0] - du_left[0]
    d1 = du_right[1] - du_left[1]
    if C.CaB[s, 0] * d0 + C.CaB[s, 1] * d1 == 0.0 and C.CbB[s, 0] * d0 + C.CbB[s, 1] * d1 == 0.0:
        return
    _store_kink(M, C, lane, t, s, s, du_left, du_right, 2.0)


@jit_step
def take_switch(M, S, C, lane, acc, rec, tsw, gi):
    """Switch at ``tsw`` through guard gi: close the metric piece, reset, store the kink, log, record."""
    ist, fst, z, xd = lane.ist, lane.fst, lane.z, lane.xd
    s = ist[S_MODE]
    du0 = z[IA + 1] / S.h
    du1 = z[IB + 1] / S.h
    _deriv(M.A, M.B, M.c, s, z, z[IA], z[IB], xd)  # the left slope and curvature of wl, old mode
    accumulate(acc, fst[F_TPREV], tsw, fst[F_YPREV], z[1], fst[F_DYPREV], xd[1], fst[F_DDYPREV],
               _wl_curvature(M.A, M.B, s, xd, du0, du1), S.r0)
    ns = M.target[s, gi]
    if not math.isnan(M.reset[s, gi]):
        z[3] = M.reset[s, gi]
    _store_kink(M, C, lane, tsw, s, ns, (du0, du1), (du0, du1), 1.0)
    ist[S_MODE] = ns
    _deriv(M.A, M.B, M.c, ns, z, z[IA], z[IB], xd)
    fst[F_TPREV] = tsw
    fst[F_YPREV] = z[1]
    fst[F_DYPREV] = xd[1]
    fst[F_DDYPREV] = _wl_curvature(M.A, M.B, ns, xd, du0, du1)
    if rec.sw_t.shape[0] > ist[S_NSW]:
        rec.sw_t[ist[S_NSW]] = tsw
        rec.sw_mode[ist[S_NSW]] = mode_of(ns)
    ist[S_NSW] += 1
    n = ist[S_NREC]
    if rec.t.shape[0] > n:
        rec.t[n] = tsw
        for q in range(NX):
            rec.x[n, q] = z[q]
        rec.mode[n] = mode_of(ns)
        rec.Ts[n] = M.Ts0[ns]
        for q in range(NX):
            rec.Ts[n] += M.Ts_row[ns, q] * z[q]
        rec.Tm[n] = z[5] + z[IB]
        rec.u[n] = _dot(C.Ca, z) + C.Dar + _dot(C.Cb, z) + C.Dbr + S.Tc * _dot(C.Cb, xd)
        ist[S_NREC] = n + 1


@jit_step
def slow_step(M, S, C, lane, k, ja, jb, dmax, acc, rec):
    """Redo the step by Taylor series, locating every switch inside it (and the delayed echoes of past ones)."""
    h = S.h
    z, z2, ist = lane.z, lane.z2, lane.ist
    _copy(lane.x, z, NX)
    z[NZ - 1] = 1.0
    _step_data(lane.ra, lane.rb, ja, jb, lane.data)
    nb_ = _delayed_kinks(lane.kinks, ist, (k - S.m) * h, h, lane.bp) if k >= S.m else 0
    if nb_ == 0:
        _hermite5(lane.data, 0, M.H5, z, IA)
        _hermite5(lane.data, NC, M.H5, z, IB)
    else:
        _piece_data(lane.kinks, ist[S_KQ], lane.data, h, nb_, lane.pdat)
        _set_piece(lane.pdat, 0, lane.bp[0], M.H5, h, z, lane.tmp)
    ip = 0
    sigma = 0.0
    n_sw = 0
    while True:
        end_piece = min(lane.bp[ip] if ip < nb_ else dmax, dmax)
        rem = end_piece - sigma
        K = series(M.A, M.B, M.c, M.K, ist[S_MODE], z, h, lane.X)
        best, gi = (-1.0, -1)
        if rem > 0.0:
            best, gi = locate_switch(M.G, M.g0, M.ng, ist[S_MODE], lane.X, K, rem, lane.coef, lane.pts)
        if best >= 0.0 and n_sw >= S.cap:
            ist[S_FLAGS] |= CHATTER  # a switch beyond the cap of this step: it is taken at the next step
            best = -1.0
        if best < 0.0:
            if rem > 0.0:
                advance(lane.X, K, z, rem, z2)
                _copy(z2, z, NZ)
            sigma = end_piece
            if ip < nb_ and sigma < dmax:
                ip += 1
                nxt = lane.bp[ip] if ip < nb_ else 1.0
                if nxt - sigma > 1e-12:  # a piece of zero length (two switches at one instant) carries nothing
                    du_left = (z[IA + 1] / h, z[IB + 1] / h)
                    _set_piece(lane.pdat, ip, nxt - sigma, M.H5, h, z, lane.tmp)
                    _store_echo(M, C, lane, ist[S_KQ] + ip - 1, k * h + sigma * h, du_left, h)
                continue
            break
        advance(lane.X, K, z, best, z2)
        _copy(z2, z, NZ)
        sigma += best
        take_switch(M, S, C, lane, acc, rec, k * h + sigma * h, gi)
        n_sw += 1
    # the delayed interval's kinks are behind us now
    KR = lane.kinks.shape[0]
    ist[S_KQ] += nb_
    lane.fst[F_KNEXT] = lane.kinks[ist[S_KQ] % KR, 0] if ist[S_KQ] < ist[S_KN] else np.inf
    _copy(z, lane.xn, NX)
    # the moving quintics' first coefficients: the inputs and slopes at the step's end
    lane.ue[0] = z[IA]
    lane.ue[1] = z[IB]
    lane.ue[2] = z[IA + 1] / h
    lane.ue[3] = z[IB + 1] / h
    _deriv(M.A, M.B, M.c, ist[S_MODE], z, z[IA], z[IB], lane.xd)


# --------------------------------------------------------------------------
# 2b. the echo step: a kink of the delayed inputs inside the step, without a Taylor step of the state
#
# One delay after a switch the inputs kink inside the step: the quiet map, which takes them as one quintic
# over the step, does not hold, and the slow step redid the step as two Taylor pieces. In one mode the
# response is linear in the inputs: the map of one piece's quintic extended over the whole step (the longer
# piece, so that the extension stays well conditioned), plus the response to the other piece's difference
# from it, which starts at zero at the kink (a short series of the state alone). The step then takes the
# quiet step's guard test; where a guard may switch, or the kink's echo is to be stored (it needs the state
# at the kink), the slow step does it as before.


@jit_step
def _hermite_end(z, o, delta, data, od):
    """Value, slope and curvature (times h, h^2) of the quintic ``z[o:o + NC]`` at fraction ``delta``: data[od:od + 3]."""
    v = z[o + NC - 1]
    d = (NC - 1) * z[o + NC - 1]
    c2 = (NC - 1) * (NC - 2) * z[o + NC - 1]
    for i in range(NC - 2, -1, -1):
        v = v * delta + z[o + i]
        if i >= 1:
            d = d * delta + i * z[o + i]
        if i >= 2:
            c2 = c2 * delta + i * (i - 1) * z[o + i]
    data[od] = v
    data[od + 1] = d
    data[od + 2] = c2


@jit_step
def _kink_response(M, s, D, h, cut, delta, X, out):
    """The state at fraction ``delta`` of the step from a zero state at the kink, driven by inputs ``D``
    (``D[IA:IA + NC]``, ``D[IB:IB + NC]``: coefficients in powers of the fraction from the kink); its series
    ends where two terms in a row fall below ``cut``."""
    A, Ks = M.A, M.K[s]
    for i in range(NX):
        X[0, i] = 0.0
    last = _input_terms(A, M.B, M.c, s, D, X, min(NC, Ks), h, False)
    _state_at(X, _free_terms(A[s], X, NC, Ks, h, cut, last) if Ks > NC else Ks, delta, out)


@jit_step
def _echo_map(M, S, lane, sk):
    """The end state ``xn`` of a step whose inputs kink at fraction ``sk`` (pieces in ``lane.pdat``, the delayed
    interval's Hermite data in ``lane.data``): the longer piece's quintic mapped over the whole step, plus the
    response to the other piece's difference from it, from zero at the kink."""
    h, s = S.h, lane.ist[S_MODE]
    z, z2, data, pdat, w = lane.z, lane.z2, lane.data, lane.pdat, lane.xdd
    scale = 0.0
    for q in range(NX):
        scale = max(scale, abs(lane.x[q]))
    for q in range(2 * NC):
        scale = max(scale, abs(data[q]))
    _set_piece(pdat, 0, sk, M.H5, h, z, lane.tmp)  # the left piece, from the step's start
    for o in (IA, IB):
        _shift(z, o, sk, z2)  # ... from the kink
    long_left = sk >= 0.5
    if long_left:  # the left piece's end data at the step's end
        for o, od in ((IA, 0), (IB, NC)):
            _hermite_end(z, o, 1.0, data, od + 3)
    _set_piece(pdat, 1, 1.0 - sk, M.H5, h, z, lane.tmp)  # the right piece, from the kink
    if not long_left:  # the right piece's start data at the step's start
        for o, od in ((IA, 0), (IB, NC)):
            _hermite_end(z, o, -sk, data, od)
    sign = 1.0 if long_left else -1.0
    for q in range(IA, IB + NC):
        z2[q] = sign * (z[q] - z2[q])  # the short piece minus the long one's extension, from the kink
    _kink_response(M, s, z2, h, TAYLOR_TOL * scale, 1.0 - sk if long_left else -sk, lane.X, w)
    map_data(M.Phi, M.GamH, M.aff, s, lane.x, data, S.has_b, lane.xn)
    for i in range(NX):
        if long_left:  # the response at the step's end
            lane.xn[i] += w[i]
        else:  # w, the response at the step's start from zero at the kink: its share at the end is -exp(A h) w
            lane.xn[i] -= _dot_row(M.Phi, s, i, w)


@jit_step
def echo_step(M, S, C, lane, k, ja, jb):
    """Step k whose delayed interval holds one kink, in one mode: True once done (``xn``, ``xd``, ``ue`` set);
    False where the slow step is needed (several kinks, the kink's echo to store, a guard that may switch).

    Inlined into :func:`full_step`: compiled on its own, a population with backlash was 4 % slower (0.239
    against 0.229 ms a simulation), for 8 s less of the kernel's cold compile (68 against 76 s)."""
    h = S.h
    ist = lane.ist
    s = ist[S_MODE]
    if _delayed_kinks(lane.kinks, ist, (k - S.m) * h, h, lane.bp) != 1:
        return False
    sk = lane.bp[0]  # the kink, as a fraction of the step
    if not (1e-12 < sk < 1.0 - 1e-12):  # a piece of zero length: the slow step's case
        return False
    # a switch's echo that _store_echo may store (an input whose slope may jump reaches a or b directly): the
    # slow step's, which has the state at the kink and decides as it always did. Never for pi: its input b is
    # zero, and a does not reach a directly
    if lane.kinks[ist[S_KQ] % lane.kinks.shape[0], K_GEN] == 1.0 and (
            C.CaB[s, 0] != 0.0 or C.CbB[s, 0] != 0.0
            or (S.has_b and (C.CaB[s, 1] != 0.0 or C.CbB[s, 1] != 0.0))):
        return False
    _step_data(lane.ra, lane.rb, ja, jb, lane.data)
    _piece_data(lane.kinks, ist[S_KQ], lane.data, h, 1, lane.pdat)
    _echo_map(M, S, lane, sk)
    _end_inputs(lane.ra, lane.rb, jb, h, lane.ue)
    _deriv(M.A, M.B, M.c, s, lane.xn, lane.ue[0], lane.ue[1], lane.xd)
    if guard_test(M.G, M.g0, M.ng, s, lane.x, lane.xn, lane.xd, lane.xdR, h):
        return False
    KR = lane.kinks.shape[0]
    ist[S_KQ] += 1
    lane.fst[F_KNEXT] = lane.kinks[ist[S_KQ] % KR, 0] if ist[S_KQ] < ist[S_KN] else np.inf
    return True


# --------------------------------------------------------------------------
# 3. the register and 4. the metrics


@jit_step
def push_register(r, w, C, D, CA, CB, s, xn, xd, du0, du1, h):
    """Grid point ``w`` of one delayed signal's register: value, slope and curvature (left = right)."""
    f = h * _dot(C, xd)
    sv = CB[s, 0] * du0 + CB[s, 1] * du1
    for j in range(NX):
        sv += CA[s, j] * xd[j]
    sv *= h * h
    r[w, RV] = D + _dot(C, xn)
    r[w, RFL] = f
    r[w, RFR] = f
    r[w, RSL] = sv
    r[w, RSR] = sv


@jit_step
def push_right_limits(A, B, c, s, Ca, Cb, ra, rb, w, jr, xn, xdR, xdd, h):
    """Right limits at grid point ``w`` where the delayed signals jump (t = Td) or kink (2 Td, ...)."""
    _end_slopes(A, B, c, s, xn, ra[jr, RV], rb[jr, RV], ra[jr, RFR] / h, rb[jr, RFR] / h, xdR, xdd)
    ra[w, RFR] = h * _dot(Ca, xdR)
    rb[w, RFR] = h * _dot(Cb, xdR)
    ra[w, RSR] = h * h * _dot(Ca, xdd)
    rb[w, RSR] = h * h * _dot(Cb, xdd)


@jit_step
def close_step(x, xn, xd, xdR, wl2, wl2R, ist, fst, acc, t1, r0, bound):
    """The metric piece [t_prev, t1] of ``wl`` (curvature ``wl2`` at its end, ``wl2R`` right of it); the end
    becomes the next start; False once diverged."""
    accumulate(acc, fst[F_TPREV], t1, fst[F_YPREV], xn[1], fst[F_DYPREV], xd[1], fst[F_DDYPREV], wl2, r0)
    fst[F_TPREV] = t1
    fst[F_YPREV] = xn[1]
    fst[F_DYPREV] = xdR[1]
    fst[F_DDYPREV] = wl2R
    for i in range(NX):
        x[i] = xn[i]
    if not (abs(xn[0]) <= bound and abs(xn[1]) <= bound):
        ist[S_FLAGS] |= DIVERGED
        acc[I_TDIV] = t1
        return False
    return True


@jit_step
def _record(Ts0, Ts_row, x, ist, rt, rx, rmode, rTs, rTm, ru, t1, ua, ub, db, ub_delayed, Tc, h):
    """The state at a grid point into the record (the flag TRUNCATED once it is full).

    Plain arrays, not the structures: this runs inside the step loop.
    """
    n = ist[S_NREC]
    if n >= rt.shape[0]:
        ist[S_FLAGS] |= TRUNCATED
        return
    s = ist[S_MODE]
    rt[n] = t1
    ts = Ts0[s]
    for q in range(NX):
        rx[n, q] = x[q]
        ts += Ts_row[s, q] * x[q]
    rmode[n] = mode_of(s)
    rTs[n] = ts
    rTm[n] = x[5] + ub_delayed
    ru[n] = ua + ub + Tc * db / h
    ist[S_NREC] = n + 1


# --------------------------------------------------------------------------
# the run


@jit
def _start(M, S, C, lane, acc, rec):
    """t = 0+: at rest, the error has stepped, the delayed signals are still zero."""
    h = S.h
    s = S.slot0
    for arr in (lane.x, lane.xn, lane.xd, lane.ue):
        arr[:] = 0.0
    lane.ra[:] = 0.0
    lane.rb[:] = 0.0
    lane.ist[:] = 0
    lane.ist[S_MODE] = s
    lane.fst[:] = 0.0
    lane.fst[F_KNEXT] = np.inf
    acc_init(acc)
    acc[I_WMAX] = 0.0
    acc[I_TPEAK] = 0.0
    _end_slopes(M.A, M.B, M.c, s, lane.x, 0.0, 0.0, 0.0, 0.0, lane.xdR, lane.xdd)
    lane.ra[0, RV] = C.Dar
    lane.rb[0, RV] = C.Dbr
    lane.ra[0, RFR] = h * _dot(C.Ca, lane.xdR)
    lane.rb[0, RFR] = h * _dot(C.Cb, lane.xdR)
    lane.ra[0, RSR] = h * h * _dot(C.Ca, lane.xdd)
    lane.rb[0, RSR] = h * h * _dot(C.Cb, lane.xdd)
    lane.fst[F_DYPREV] = lane.xdR[1]
    lane.fst[F_DDYPREV] = lane.xdd[1]
    if S.k_load == 0:
        mark_load_step(acc, 0.0, 0.0)
    if rec.t.shape[0] > 0:
        rec.t[0] = 0.0
        rec.x[0, :] = 0.0
        rec.mode[0] = mode_of(s)
        rec.Ts[0] = M.Ts0[s]
        rec.u[0] = C.Dar + C.Dbr + S.Tc * lane.rb[0, RFR] / h
        lane.ist[S_NREC] = 1


@jit_step
def delayed_interval(k, m, ja, R):
    """Ring entries ``(ja, jb)`` of the delayed interval's ends at step k (``R``, always zero, while t - Td < 0)."""
    j = k - m
    if j == 0:
        ja = 0
    jb = R if j < 0 else (ja + 1 if ja + 1 < R else 0)
    return ja, jb


@jit_step
def right_limit_entry(k, m, jb, R):
    """Register entry of the delayed signals at the new grid point ``k + 1`` (their left/right limits)."""
    jn = k + 1 - m
    return jb if jn > 0 else (0 if jn == 0 else R)


@jit
def full_step(M_ref, S_ref, Rw_ref, i, L_ref, l, acc, rec_ref, k, ja, jb, w, crossed):
    """Step k of gain set i on lane l with everything a step may hold: the slow step, right limits, the load
    step, any metric piece. The structures come by reference (:func:`by_ref`). ``crossed``: the quiet step's
    map ends past a guard (:func:`lanes_map`), so the step is slow without a fast step to tell.

    Returns False once the state has diverged.
    """
    M, S, rec = deref(M_ref), deref(S_ref), deref(rec_ref)
    C = gain_rows(deref(Rw_ref), i)
    lane = lane_view(deref(L_ref), l)
    Phi, GamH, aff, A, B, c, G, g0, ng = M.Phi, M.GamH, M.aff, M.A, M.B, M.c, M.G, M.g0, M.ng
    x, xn, xd, xdR, xdd, ue, ra, rb, ist, fst = lane.x, lane.xn, lane.xd, lane.xdR, lane.xdd, lane.ue, lane.ra, \
        lane.rb, lane.ist, lane.fst
    h, m, has_b = S.h, S.m, S.has_b
    R = m + 2
    tk = k * h
    dmax = 1.0 if k < S.n_steps - 1 else (S.t_end - tk) / h
    j = k - m
    s = ist[S_MODE]
    ist[S_NFULL] += 1
    # a short last step is slow for sure, an echo of a past switch the echo step's or slow (either rewrites
    # xn, xd and ue)
    if dmax < 1.0:
        slow = True
    elif fst[F_KNEXT] < (j + 1) * h:
        slow = not echo_step(M, S, C, lane, k, ja, jb)
    elif crossed:
        slow = True
    else:
        fast_step(Phi, GamH, aff, A, B, c, s, x, ra, rb, ja, jb, h, has_b, lane.data, xn, xd, ue)
        slow = guard_test(G, g0, ng, s, x, xn, xd, xdR, h)
    if slow:
        ist[S_NSLOW] += 1
        slow_step(M, S, C, lane, k, ja, jb, dmax, acc, rec)
        s = ist[S_MODE]
    wl2 = _wl_curvature(A, B, s, xd, ue[2], ue[3])  # left of the new grid point
    wl2R = wl2
    push_register(ra, w, C.Ca, C.Dar, C.CaA, C.CaB, s, xn, xd, ue[2], ue[3], h)
    if has_b:
        push_register(rb, w, C.Cb, C.Dbr, C.CbA, C.CbB, s, xn, xd, ue[2], ue[3], h)
    jn = k + 1 - m
    jr = right_limit_entry(k, m, jb, R)
    loading = k + 1 == S.k_load
    if loading:  # the load torque steps at the new grid point: from it on, the loaded slots
        s += LOADED
        ist[S_MODE] = s
    # the delayed signals jump (t = Td) or kink (2 Td, ...), or the load steps, at the new grid point:
    # right limits of their own
    if loading or jn == 0 or (jn > 0 and (ra[jr, RFL] != ra[jr, RFR] or rb[jr, RFL] != rb[jr, RFR])):
        push_right_limits(A, B, c, s, C.Ca, C.Cb, ra, rb, w, jr, xn, xdR, xdd, h)
        wl2R = xdd[1]
    else:
        for q in range(NX):
            xdR[q] = xd[q]
    t1 = tk + dmax * h
    live = close_step(x, xn, xd, xdR, wl2, wl2R, ist, fst, acc, t1, S.r0, S.bound)
    if loading:
        mark_load_step(acc, t1, x[1])
    if rec.t.shape[0] > 0:
        _record(M.Ts0, M.Ts_row, x, ist, rec.t, rec.x, rec.mode, rec.Ts, rec.Tm, rec.u, t1, ra[w, RV], rb[w, RV],
                rb[w, RFR], rb[jr, RV] if jn >= 0 else 0.0, S.Tc, h)
    return live


# --------------------------------------------------------------------------
# 5. lanes: the quiet step of W gain sets at once
#
# A block of W gain sets runs in lock step, one grid step at a time. The
# quiet step's arithmetic (the map, the guards, the slope of wl, the register
# entries) is the same sequence of multiply-adds for every gain set once each
# lane holds its own copy of the rows it needs (its mode slot's maps and its
# gain set's controller rows, refreshed when it switches), so the lanes are
# SIMD lanes: one flat array ``F`` holds every row for all lanes, row r of lane
# l at ``F[r * W + l]``. W is a compile-time constant (the length of the tuple
# ``lanes``), so LLVM sees the rows apart and vectorises the lane loops without
# alias checks. A lane whose step is not quiet leaves the block for that step
# and runs the scalar full step.
#
# The per-lane sequence does not depend on W or on the lane's place (no
# reassociation in these loops), so a gain set gets the same bits alone (W =
# 1) or in a block (W = 8): tests/test_engine.py.


def _layout(*sizes):
    """Offsets of consecutive blocks of rows, and the total."""
    out, off = [], 0
    for n in sizes:
        out.append(off)
        off += n
    return (*out, off)


# a signal's rows, from L_SIG (a) or L_SIG + SIG_ROWS (b)
(SG_C, SG_D, SG_CA, SG_CB, SG_CC, SG_CAA, SG_CAB, SG_CAC, SIG_ROWS) = _layout(NX, 1, NX, 2, 1, NX, 2, 1)
# The quiet step's ends (the guards and their slopes, rows L_GE; the register entries, L_REG) are dot products of
# F's rows with its end terms: 1, the inputs u at the step's end, their slopes du, the end state xn
(E_ONE, E_U, E_DU, E_X, N_END_TERMS) = _layout(1, 2, 2, NX)
N_ENDS = 12  # L_GE's six rows, then the value, slope and curvature of a's register entry, then b's
# rows of F: the state, its end, the guards at the step's start (g0, g0', g1, g1') and at its end (then a third
# guard's: its value is wl's curvature, its slope wl's slope); the metric: the piece's start (F_TPREV, F_YPREV,
# F_DYPREV, F_DDYPREV) and the next echo (F_KNEXT), the quiet pieces' integrals since the lane's last fold
# (SUM_SLOTS), the running extremes (EXT_SLOTS), the step quiet (1.0) or not, its piece to be split (1.0) or not,
# the lane live (1.0: not diverged, not idle), its slope right of the step's start stale (1.0: the last step was
# quiet), a guard's slope turning from rising to falling in the step (1.0: a graze to test); then the lane's rows:
# its slot's map (Phi, GamH column by column, aff), guards (G, g0, GA, GB, Gc; the third is wl: its value wl'' from
# WLA, WLc and the inputs' rows WLB, its slope from row 1 of A, B, c: computed in the guards' loop, it runs as SIMD
# vectors, which a loop of its own did not), and for a then b: C, D r0, CA, CB, Cc, CAA, CAB, CAc; last, for a
# lane alone, those guard and signal rows again, as the matrix of the quiet step's ends (L_END: END_COPY)
(L_X, L_XN, L_GS, L_GE, L_FST, L_SUM, L_EXT, L_Q, L_SPLIT, L_LIVE, L_STALE, L_TURN, L_PHI,
 L_GAM, L_AFF, L_G, L_G0, L_GA, L_GB, L_GC, L_WLB, L_SIG, L_END, N_LROWS) = _layout(
    NX, NX, 4, 6, N_FST, 4, 5, 1, 1, 1, 1, 1, NX * NX, NX * 2 * NC, NX, 3 * NX, 3, 3 * NX, 6, 3, 2, 2 * SIG_ROWS,
    N_END_TERMS * N_ENDS)
# rows of the quiet step's emitted code that live in the block's registers, not in F (_register_places): the
# delayed interval's Hermite data (a then b: value, slope, curvature at its start, then at its end) and the
# register entries at the step's end (value, slope, curvature of a, then b)
(L_D, L_REG, _) = (N_LROWS + off for off in _layout(2 * NC, 6))
N_SLOT_ROWS = L_SIG - L_PHI  # a lane's rows that depend on its mode slot alone (Maps.slot_rows)


def _end_chains():
    """The quiet step's ends as dot products: for each of the N_ENDS ends, its row of F (L_GE + e, or L_REG + e - 6),
    the row of F it starts from, and its terms ``(row, term)``, a term's index among the end terms (E_U, ...),
    in the order of their multiply-adds; the third guard is wl: its value wl'' takes the inputs too."""
    xs = [(j, E_X + j) for j in range(NX)]  # the state's entries: (offset, term)
    ends = []
    for g in range(3):
        wlb = [(L_WLB + q, E_U + q) for q in range(2)] if g == 2 else []
        ends.append((L_GE + 2 * g, L_G0 + g, wlb + [(L_G + NX * g + j, t) for j, t in xs]))
        ends.append((L_GE + 2 * g + 1, L_GC + g, [(L_GB + 2 * g + q, E_U + q) for q in range(2)]
                     + [(L_GA + NX * g + j, t) for j, t in xs]))
    for sig in range(2):
        o, r = L_SIG + sig * SIG_ROWS, L_REG + 3 * sig
        ends.append((r, o + SG_D, [(o + SG_C + j, t) for j, t in xs]))
        ends.append((r + 1, o + SG_CC, [(o + SG_CB + q, E_U + q) for q in range(2)] + [(o + SG_CA + j, t) for j, t in xs]))
        ends.append((r + 2, o + SG_CAC, [(o + SG_CAB + q, E_U + q) for q in range(2)]
                     + [(o + SG_CB + q, E_DU + q) for q in range(2)] + [(o + SG_CAA + j, t) for j, t in xs]))
    for _, _, terms in ends:
        assert [t for _, t in terms] == sorted({t for _, t in terms}), "a chain's terms in the end terms' order"
    return tuple(ends)


END_CHAINS = _end_chains()
# a lane alone holds the ends' rows again as a matrix, term by term (F's row L_END + N_ENDS * term + end): the
# emitted quiet step computes four ends with one vector multiply-add a term, each end's multiply-adds in its
# chain's order (a term not in an end's chain is 0 there: ``x + 0 * t`` is ``x`` for a finite t). load_slot
# copies END_COPY's (to, from) rows, and at the lane's start zeroes END_ZERO's (a lane alone shares its block's
# F, and a block's lanes write all of it)
END_COPY = np.array([(L_END + e, start) for e, (_, start, _) in enumerate(END_CHAINS)]
                    + [(L_END + N_ENDS * t + e, row) for e, (_, _, terms) in enumerate(END_CHAINS) for row, t in terms],
                    dtype=np.int64)
END_ZERO = np.array(sorted(set(range(L_END, L_END + N_END_TERMS * N_ENDS)) - set(END_COPY[:, 0])), dtype=np.int64)
L_WL2 = L_GE + 4  # the curvature of wl at the step's end: the third guard's value
L_WL1 = L_GE + 5  # the slope of wl at the step's end: the third guard's slope
SUM_SLOTS = (I_ITAE, I_IAE, I_ISE, I_ITSE)
EXT_SLOTS = (I_WMAX, I_TPEAK, I_WMIN, I_TMIN, I_TLAST)
W_BLOCK = 8  # gain sets per block (AVX2: two registers of four doubles a row; bench/bench_kernel.py)
# a rest of at least PAD_MIN gain sets runs as a block padded with idle lanes, a smaller one gain set by gain
# set (measured, pi, 5 s: a padded block of four took 0.85-0.95 of the time of the four alone, of three
# 1.07-1.12; a full block of eight 0.49 without backlash and 0.75 with it)
PAD_MIN = 4
REG_COLS = 2 * N_RCOL  # a block's register entry: a's columns, then b's (reg_at)
LANES_BLOCK = (0.0,) * W_BLOCK  # the block width as a type: len() of a tuple is a compile-time constant
LANES_ONE = (0.0,)


class Block(NamedTuple):
    """W_BLOCK lanes: each field of :class:`Lane` with a leading lane axis, the rows ``F``, the accumulators
    of the idle lanes that pad a short block, and the lanes' registers with the lane innermost (the quiet
    steps' copy of record; a lane's own ``ra``, ``rb`` hold the entries its full step uses)."""

    lanes: Lane
    F: np.ndarray  # (N_LROWS * W_BLOCK,)
    acc_pad: np.ndarray  # (W_BLOCK, N_ACC)
    reg: np.ndarray  # ((m + 3) * REG_COLS * W_BLOCK,) the lanes' registers, lane innermost (reg_at)
    pend: np.ndarray  # (N_PD * PEND_COLS,) a lane alone: its pending metric pieces (pend_piece)


@jit_alloc
def new_block(m, cap, kmax):
    W = W_BLOCK
    nbp = 2 * cap + 8  # a step's switches and the echoes of the switches one delay before
    lanes = Lane(
        np.zeros((W, NX)), np.zeros((W, NX)), np.zeros((W, NX)), np.zeros((W, NX)), np.zeros((W, 4)),
        np.zeros((W, m + 3, N_RCOL)), np.zeros((W, m + 3, N_RCOL)), np.zeros((W, 2 * (m + 2) * cap + 8, N_KINK)),
        np.zeros((W, N_IST), np.int64), np.zeros((W, N_FST)),
        np.zeros((W, NZ)), np.zeros((W, NZ)), np.zeros((W, NZ)), np.zeros((W, kmax + 1)), np.zeros((W, 3 * PTS)),
        np.zeros((W, 2 * NC)),
        np.zeros((W, NX)), np.zeros((W, nbp)), np.zeros((W, nbp + 1, 2 * NC)), np.zeros((W, kmax + 1, NX)),
    )
    return Block(lanes, np.zeros(N_LROWS * W), np.zeros((W, N_ACC)), np.zeros((m + 3) * REG_COLS * W),
                 np.zeros(N_PD * PEND_COLS))


@jit_step
def lane_view(L, l):
    """Lane l of a :class:`Block`'s lanes, as the :class:`Lane` that the scalar pieces take (views, no copy)."""
    return Lane(L.x[l], L.xn[l], L.xd[l], L.xdR[l], L.ue[l], L.ra[l], L.rb[l], L.kinks[l], L.ist[l], L.fst[l],
                L.z[l], L.z2[l], L.tmp[l], L.coef[l], L.pts[l], L.data[l], L.xdd[l], L.bp[l], L.pdat[l], L.X[l])


@jit_step
def _put_signal(F, W, l, o, s, C, D, CA, CB, Cc, CAA, CAB, CAc, full):
    """A signal's rows for slot s (:data:`SG_C` ...), from row o; ``C`` and ``D``, which no slot changes, if ``full``."""
    for j in range(NX):
        if full:
            F[(o + SG_C + j) * W + l] = C[j]
        F[(o + SG_CA + j) * W + l] = CA[s, j]
        F[(o + SG_CAA + j) * W + l] = CAA[s, j]
    if full:
        F[(o + SG_D) * W + l] = D
    F[(o + SG_CC) * W + l] = Cc[s]
    F[(o + SG_CAC) * W + l] = CAc[s]
    for q in range(2):
        F[(o + SG_CB + q) * W + l] = CB[s, q]
        F[(o + SG_CAB + q) * W + l] = CAB[s, q]


@jit_step
def load_slot(F, W, l, M, C, s, s_from, has_b):
    """Lane l's rows for mode slot s (laid out once by :func:`slot_rows`) and its gain set's rows C: all of them
    at its start (``s_from < 0``), at a switch from slot ``s_from`` those that differ (:func:`slot_moves`).
    Without a derivative path (not ``has_b``) input b's rows are not read, and not written. A lane alone
    (W = 1) also gets its matrix of the ends (rows L_END: END_COPY; END_ZERO at its start)."""
    full = s_from < 0
    f, b = M.slot_rows.shape[0] if full else s_from, 1 if has_b else 0
    moves = M.slot_moves[f, s, b]
    for p in range(M.n_moves[f, s, b]):
        r = moves[p]
        F[(L_PHI + r) * W + l] = M.slot_rows[s, r]
    _put_signal(F, W, l, L_SIG, s, C.Ca, C.Dar, C.CaA, C.CaB, C.Cac, C.CaAA, C.CaAB, C.CaAc, full)
    if has_b:
        _put_signal(F, W, l, L_SIG + SIG_ROWS, s, C.Cb, C.Dbr, C.CbA, C.CbB, C.Cbc, C.CbAA, C.CbAB, C.CbAc, full)
    if W == 1:  # a lane alone: its matrix of the ends
        for p in range(END_COPY.shape[0]):
            F[END_COPY[p, 0]] = F[END_COPY[p, 1]]
        if full:  # the entries off the chains: only a block's use of F before this lane's start writes them
            for p in range(END_ZERO.shape[0]):
                F[END_ZERO[p]] = 0.0


def slot_moves(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows that :func:`load_slot` copies, for every slot it loads (``to``), from every slot (``from``; the
    last: from none, at a lane's start), without and with input b (0, 1): those of ``rows`` (:func:`slot_rows`)
    whose bits differ between the two slots, and without b not b's columns of GamH (read by a variant with a
    derivative path only). Of the 164 rows, which a lane copied at every switch in stores a row of F apart, 120
    differ between the play and a contact with the physical backlash, 90 but b's. Returns the moves
    (S + 1, S, 2, N_SLOT_ROWS), each pair's padded with zeros, and their counts (S + 1, S, 2)."""
    n_slots = rows.shape[0]
    bits = rows.view(np.int64)
    b_cols = np.zeros(N_SLOT_ROWS, bool)
    b_cols[L_GAM - L_PHI + NX * NC:L_GAM - L_PHI + 2 * NX * NC] = True  # row L_GAM + NX j + i: GamH[i, j], j >= NC
    moves = np.zeros((n_slots + 1, n_slots, 2, N_SLOT_ROWS), np.int64)
    counts = np.zeros((n_slots + 1, n_slots, 2), np.int64)
    for f in range(n_slots + 1):
        for s in range(n_slots):
            differ = np.ones(N_SLOT_ROWS, bool) if f == n_slots else bits[f] != bits[s]
            for with_b in (0, 1):
                r = np.flatnonzero(differ if with_b else differ & ~b_cols)
                moves[f, s, with_b, :r.size] = r
                counts[f, s, with_b] = r.size
    return moves, counts


def slot_rows(Phi, GamH, aff, A, B, c, G, g0, GA, GB, Gc, WLA, WLB, WLc) -> np.ndarray:
    """Every mode slot's rows of a lane, rows ``L_PHI`` to ``L_SIG`` of F for a block of one: its slot's map
    (Phi and GamH column by column, aff) and guards (G, g0, GA, GB, Gc; the third guard is wl, its value wl''
    from WLA, WLc and the inputs' rows WLB, its slope from row 1 of A, B, c). Laid out once per plant, so that
    :func:`load_slot` copies a slot's rows in one loop at each switch (seven loops over the maps took 0.27 us a
    switch, `README`)."""
    n_slots = Phi.shape[0]
    R = np.empty((n_slots, N_SLOT_ROWS))

    def put(row, values):
        values = values.reshape(n_slots, -1)
        R[:, row - L_PHI:row - L_PHI + values.shape[1]] = values

    put(L_PHI, Phi.transpose(0, 2, 1))  # row L_PHI + NX j + i: Phi[i, j]
    put(L_GAM, GamH.transpose(0, 2, 1))
    put(L_AFF, aff)
    put(L_G, np.concatenate([G[:, :2, :], WLA[:, None, :]], axis=1))  # row L_G + NX g + j: guard g's G[g, j]
    put(L_G0, np.stack([g0[:, 0], g0[:, 1], WLc], axis=1))
    put(L_GA, np.concatenate([GA[:, :2, :], A[:, 1:2, :]], axis=1))
    put(L_GB, np.concatenate([GB[:, :2, :], B[:, 1:2, :]], axis=1))
    put(L_GC, np.stack([Gc[:, 0], Gc[:, 1], c[:, 1]], axis=1))
    put(L_WLB, WLB)
    return R


@jit_step
def reg_at(j, sig, col, W):
    """Offset of ring entry ``j``, signal ``sig`` (0: a, 1: b), column ``col`` of lane 0 in a block's ``reg``."""
    return ((j * 2 + sig) * N_RCOL + col) * W


# The quiet step's dot products (the map, the guards, the register entries) as code emitted for every lane at
# once: one basic block of straight-line code, in vectors of VEC lanes (the copies' width: a row stored in
# fours is read back in fours from the store buffer), or for a lane alone the map in vectors of its rows and
# the ends in vectors of four ends (_emit_ends_rows); the independent chains side by side (_chains). The
# delayed interval's Hermite data
# (rows L_D) are read from the block's registers, and the register entries at the new grid point (rows
# L_REG) written there, in place (_register_places): a lane alone spent a sixth of its quiet step copying
# them between the registers and F. Each multiply-add is
# fused, in the order written, whatever W: the same bits alone and in a block by construction, where
# numba's loops needed a column-by-column copy for the lone lane. The values stay in registers from the
# map to the guards and signals, which numba's loops over F's rows reloaded (the gain: README, "Accuracy and speed").


class _LaneCode:
    """Loads, stores and arithmetic on lanes ``off .. off + VEC - 1`` (or the one lane) of F's rows, for the
    codegen of an intrinsic; for a lane alone (W = 1), ``n`` consecutive rows at once. A row of ``places``
    (:func:`_register_places`) lives elsewhere: it is loaded from the first of its places, stored to all."""

    def __init__(self, context, builder, F_type, F, W, off, n=None, places=None):
        n = min(VEC, W) if n is None else n
        self.builder, self.W, self.off, self.n = builder, W, off, n
        self.places = places or {}
        self.ty = ir.DoubleType() if n == 1 else ir.VectorType(ir.DoubleType(), n)
        self.base = context.make_array(F_type)(context, builder, F).data
        name = "llvm.fma.f64" if n == 1 else f"llvm.fma.v{n}f64"
        self._fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(self.ty, [self.ty] * 3), name)

    def _at(self, base, index):
        return self.builder.bitcast(self.builder.gep(base, [index]), self.ty.as_pointer())

    def _ptrs(self, r):
        if r in self.places:
            return [self._at(base, index) for base, index in self.places[r]]
        return [self._at(self.base, ir.Constant(ir.IntType(64), r * self.W + self.off))]

    def load(self, r):
        return self.builder.load(self._ptrs(r)[0], align=8)

    def load_at(self, base, index):
        """The lanes' values at ``base[index]`` (another array than F, a run-time index)."""
        return self.builder.load(self._at(base, index), align=8)

    def store(self, r, v):
        for p in self._ptrs(r):
            self.builder.store(v, p, align=8)

    def fma(self, a, b, c):
        """``c + a * b``, rounded once."""
        return self.builder.call(self._fma, [a, b, c])

    def mul(self, a, b):
        return self.builder.fmul(a, b)

    def div(self, a, b):
        return self.builder.fdiv(a, b)

    def element(self, v, i):
        """Entry i of the vector v."""
        return self.builder.extract_element(v, ir.Constant(ir.IntType(32), i))

    def splat(self, x):
        """The scalar ``x`` (a double or a boolean) in every lane."""
        return x if self.n == 1 else _splat(self.builder, x, self.n)

    def fabs(self, v):
        name = "llvm.fabs.f64" if self.n == 1 else f"llvm.fabs.v{self.n}f64"
        f = cgutils.get_or_insert_function(self.builder.module, ir.FunctionType(self.ty, [self.ty]), name)
        return self.builder.call(f, [v])


def _reg_index(builder, j, sig, col, W, off):
    """``reg_at(j, sig, col, W) + off`` in emitted code, with ``j`` a run-time entry: reg_at is linear in j (its
    Python function gives an entry's stride and each column's offset at code generation)."""
    i64 = ir.IntType(64)
    offset = reg_at.py_func
    return builder.add(builder.mul(j, ir.Constant(i64, offset(1, 0, 0, W))), ir.Constant(i64, offset(0, sig, col, W) + off))


def _register_places(context, builder, reg_type, reg, ja, jb, w, W, off):
    """Where rows L_D and L_REG of lanes ``off ..`` live in the block's registers ``reg`` (:func:`reg_at`):
    the delayed interval's data, right limits at entry ``ja`` and left limits at ``jb``; the new grid point's
    entry ``w``, whose left and right limits are the same (a quiet step has no switch)."""
    base = context.make_array(reg_type)(context, builder, reg).data
    places = {}
    for sig in range(2):
        for q, (j, col) in enumerate([(ja, RV), (ja, RFR), (ja, RSR), (jb, RV), (jb, RFL), (jb, RSL)]):
            places[L_D + NC * sig + q] = [(base, _reg_index(builder, j, sig, col, W, off))]
        for q, cols in enumerate([(RV,), (RFL, RFR), (RSL, RSR)]):
            places[L_REG + 3 * sig + q] = [(base, _reg_index(builder, w, sig, col, W, off)) for col in cols]
    return places


def _chains(c, chains):
    """The dot products ``chains`` (each ``(v, [(row, x), ...])``: ``v + sum F[row] * x``, its multiply-adds in
    the order written) side by side, one multiply-add of each in turn: the chains are independent, and one
    after the other each waited for its own latency. Returns their values."""
    vals = [v for v, _ in chains]
    for k in range(max(len(terms) for _, terms in chains)):
        for q, (_, terms) in enumerate(chains):
            if k < len(terms):
                r, x = terms[k]
                vals[q] = c.fma(c.load(r), x, vals[q])
    return vals


def _map_columns(c, with_b):
    """The map's columns in the order of a row's multiply-adds: input a's six, the state's, input b's six, each
    as (F's row of its entry in the map's first row, its factor loaded by ``c``); row i's entry is i rows on."""
    cols = [(L_GAM + NX * j, c.load(L_D + j)) for j in range(NC)] + [(L_PHI + NX * j, c.load(L_X + j)) for j in range(NX)]
    if with_b:
        cols += [(L_GAM + NX * (NC + j), c.load(L_D + NC + j)) for j in range(NC)]
    return cols


def _emit_map(c, with_b):
    """The end state (rows L_XN): the affine part, input a's six terms, the state's, input b's six; returned
    as values for the guards and signals."""
    columns = _map_columns(c, with_b)
    xn = _chains(c, [(c.load(L_AFF + i), [(r + i, x) for r, x in columns]) for i in range(NX)])
    for i in range(NX):
        c.store(L_XN + i, xn[i])
    return xn


def _emit_map_rows(context, builder, F_type, F, places, with_b):
    """The end state of a lane alone (W = 1), its rows as vectors (4 + 2): F holds a map's column ``j`` in
    consecutive rows (``L_PHI + NX j + i``), so one multiply-add of a column does four rows. Each row's
    multiply-adds are :func:`_emit_map`'s, in its order: the same bits. Returns the rows as scalars."""
    one = _LaneCode(context, builder, F_type, F, 1, 0, places=places)
    parts = [(0, _LaneCode(context, builder, F_type, F, 1, 0, n=VEC)),
             (VEC, _LaneCode(context, builder, F_type, F, 1, 0, n=NX - VEC))]
    columns = _map_columns(one, with_b)
    xn = []
    for i0, c in parts:
        v = c.load(L_AFF + i0)
        for r, xj in columns:
            v = c.fma(c.load(r + i0), c.splat(xj), v)
        c.store(L_XN + i0, v)
        xn += [c.element(v, i) for i in range(c.n)]
    return one, xn


def _end_inputs_code(c, h):
    """The inputs a, b at the step's end and their slopes (left limits), from the delayed interval's data."""
    u = [c.load(L_D + 3), c.load(L_D + NC + 3)]
    du = [c.div(c.load(L_D + 4), h), c.div(c.load(L_D + NC + 4), h)]
    return u, du


def _end_terms(xn, u, du):
    """The end terms' values, indexed as END_CHAINS' terms (E_ONE's unused: a chain starts from its row)."""
    return [None, *u, *du, *xn]


def _end_scaled(c, r, v, h):
    """End row r's value v as stored: a register entry's slope times h, its curvature times h^2."""
    k = (r - L_REG) % 3  # the entry's value, slope, curvature
    return v if r < L_REG or k == 0 else (c.mul(h, v) if k == 1 else c.mul(c.mul(h, h), v))


def _emit_ends(c, xn, u, du, n_sig, h):
    """The guards and their slopes at the step's end (rows L_GE) and the register entries of ``n_sig`` signals
    (rows L_REG) from the end state, the inputs ``u`` and their slopes ``du`` (:func:`_end_inputs_code`), their
    chains (END_CHAINS) side by side (:func:`_chains`). A signal's slope ``C x' = CA xn + CB u + Cc`` and
    curvature ``CA x' + CB u' = CAA xn + CAB u + CAc + CB u'`` come from the rows of :class:`Rows`, so the
    quiet step never forms ``x'``."""
    terms = _end_terms(xn, u, du)
    ends = END_CHAINS[:6 + 3 * n_sig]
    vals = _chains(c, [(c.load(start), [(row, terms[t]) for row, t in chain]) for _, start, chain in ends])
    for (r, _, _), v in zip(ends, vals):
        c.store(r, _end_scaled(c, r, v, h))


def _emit_ends_rows(context, builder, F_type, F, one, xn, u, du, n_sig, h):
    """:func:`_emit_ends` for a lane alone (W = 1), four ends at once from its matrix of the ends (rows L_END):
    one vector multiply-add a term, each end's in its chain's order, so the same bits (``one``: the lane's
    scalar code, :func:`_emit_map_rows`)."""
    vec = _LaneCode(context, builder, F_type, F, 1, 0, n=VEC)
    terms = [vec.splat(x) for x in _end_terms(xn, u, du)[E_U:]]
    n = 6 + 3 * n_sig
    for e0 in range(0, n, VEC):
        v = vec.load(L_END + e0)
        for t in range(E_U, N_END_TERMS):
            v = vec.fma(vec.load(L_END + N_ENDS * t + e0), terms[t - E_U], v)
        for e in range(e0, min(e0 + VEC, n)):
            r = END_CHAINS[e][0]
            one.store(r, _end_scaled(one, r, vec.element(v, e - e0), h))


@intrinsic
def _quiet_rows(typingctx, F, reg, ja, jb, w, h, has_b, lanes):
    """The quiet step's map, guards and register entries of every lane (:func:`lanes_map`), emitted."""
    W = lanes.count
    assert W == 1 or W % VEC == 0, "a block's lanes come in whole vectors"

    def emit(context, builder, sig, args, with_b):
        F_type, reg_type = sig.args[:2]
        F_, reg_, ja_, jb_, w_, h_ = args[:6]
        for off in range(0, W, VEC):
            places = _register_places(context, builder, reg_type, reg_, ja_, jb_, w_, W, off)
            if W == 1:
                c, xn = _emit_map_rows(context, builder, F_type, F_, places, with_b)
            else:
                c = _LaneCode(context, builder, F_type, F_, W, off, places=places)
                xn = _emit_map(c, with_b)
            hv = c.splat(h_)
            u, du = _end_inputs_code(c, hv)
            if W == 1:
                _emit_ends_rows(context, builder, F_type, F_, c, xn, u, du, 2 if with_b else 1, hv)
            else:
                _emit_ends(c, xn, u, du, 2 if with_b else 1, hv)

    def codegen(context, builder, sig, args):
        with builder.if_else(args[6]) as (with_b, without_b):
            with with_b:
                emit(context, builder, sig, args, True)
            with without_b:
                emit(context, builder, sig, args, False)
        return context.get_dummy_value()

    return types.void(F, reg, ja, jb, w, h, has_b, lanes), codegen


@jit_step
def lanes_map(F, reg, ja, jb, w, h, has_b, lanes):
    """The quiet step of every lane: from its delayed interval's data (the block's register entries ``ja``,
    ``jb``), the end state, the guards and their slopes, the curvature and slope of wl (the third guard's
    value and slope): rows L_XN, L_GE of F; and its register entries at the new grid point ``w`` (left =
    right limits; a lane whose step is not quiet overwrites them after its full step, :func:`lane_full_step`)."""
    _quiet_rows(F, reg, ja, jb, w, h, has_b, lanes)


@jit_step
def lanes_commit(F, lanes):
    """Every lane's end becomes its next start: the state, and the guards and their slopes."""
    W = len(lanes)
    for q in range(NX):  # in the emitted code's vectors (copy_lanes): its loads then come from the store buffer
        copy_lanes(F, (L_X + q) * W, F, (L_XN + q) * W, lanes)
    for q in range(4):
        copy_lanes(F, (L_GS + q) * W, F, (L_GE + q) * W, lanes)


@jit_step
def lane_guards(F, W, l, G, g0, s, x, xd):
    """Lane l's guards and their slopes at a step's start, after a full step (rows L_GE: committed as L_GS)."""
    for g in range(2):
        F[(L_GE + 2 * g) * W + l] = g0[s, g] + _dot_row(G, s, g, x)
        F[(L_GE + 2 * g + 1) * W + l] = _dot_row(G, s, g, xd)


@jit_lanes
def _lane_grazes(F, W, l, h):
    """Does one of lane l's guards touch zero inside its step (:func:`graze`)? Rare: compiled on its own, with
    the lanes' flags (a lane's quiet test is the same code at every block width)."""
    for g in range(2):
        if graze(F[(L_GS + 2 * g) * W + l], F[(L_GE + 2 * g) * W + l], F[(L_GS + 2 * g + 1) * W + l],
                 F[(L_GE + 2 * g + 1) * W + l], h):
            return True
    return False


@intrinsic
def _quiet_flags(typingctx, F, reg, jr, t_echo, smooth_at, bound, may_be_quiet, lanes):
    """Rows L_Q, L_TURN and L_STALE of every lane (:func:`lanes_quiet_flags`), emitted as vector code of VEC lanes
    (:func:`_emit_quiet_flags`). numba compiled the same tests as a loop over the lanes with a branch for
    each test (and a negative index's wrap-around for each load): about 7 % of a population's time."""
    W = lanes.count
    assert W == 1 or W % VEC == 0, "a block's lanes come in whole vectors"

    def codegen(context, builder, sig, args):
        reg_base = context.make_array(sig.args[1])(context, builder, args[1]).data
        busy = ir.Constant(ir.DoubleType(), 0.0)
        for off in range(0, W, VEC):
            c = _LaneCode(context, builder, sig.args[0], args[0], W, off)
            busy = builder.fadd(busy, _emit_quiet_flags(c, reg_base, *args[2:7]))
        return busy

    return types.float64(F, reg, jr, t_echo, smooth_at, bound, may_be_quiet, lanes), codegen


def _emit_quiet_flags(c, reg_base, jr, t_echo, smooth_at, bound, may_be_quiet):
    """:func:`_quiet_flags` for the lanes of ``c``: each comparison is Python's, NaN included (``not (a < b)``
    is ``uge``, ``a != b`` is ``une``). Returns how many of its lanes are live and not quiet."""
    b = c.builder
    zero, one = c.splat(ir.Constant(ir.DoubleType(), 0.0)), c.splat(ir.Constant(ir.DoubleType(), 1.0))

    def entry(sig, col):  # the new grid point's register entry (jr), lanes of c
        return c.load_at(reg_base, _reg_index(b, jr, sig, col, c.W, c.off))

    kink = b.or_(b.fcmp_unordered("!=", entry(0, RFL), entry(0, RFR)), b.fcmp_unordered("!=", entry(1, RFL), entry(1, RFR)))
    live = b.fcmp_unordered("!=", c.load(L_LIVE), zero)
    tests = [
        live,
        b.fcmp_unordered(">=", c.load(L_FST + F_KNEXT), c.splat(t_echo)),  # no echo of a switch in its interval
        b.fcmp_unordered("<", c.load(L_GE), zero),  # both guards negative at the end
        b.fcmp_unordered("<", c.load(L_GE + 2), zero),
        b.not_(b.and_(c.splat(smooth_at), kink)),  # smooth delayed signals at the new grid point
        b.fcmp_ordered("<=", c.fabs(c.load(L_XN)), c.splat(bound)),  # a bounded state
        b.fcmp_ordered("<=", c.fabs(c.load(L_XN + 1)), c.splat(bound)),
    ]
    q = c.splat(may_be_quiet)
    for t in tests:
        q = b.and_(q, t)
    turns = [b.and_(b.fcmp_ordered(">", c.load(L_GS + 2 * g + 1), zero), b.fcmp_ordered("<", c.load(L_GE + 2 * g + 1), zero))
             for g in range(2)]  # a guard's slope turns from rising to falling
    turn = b.and_(q, b.or_(*turns))
    c.store(L_Q, b.select(q, one, zero))
    c.store(L_TURN, b.select(turn, one, zero))
    # a kept flag plus 0.0, as in add_piece: stored as loaded, the row's store was a masked one (vmaskmovpd)
    c.store(L_STALE, b.select(b.and_(q, b.not_(turn)), one, b.fadd(c.load(L_STALE), zero)))
    busy = b.select(b.and_(live, b.not_(q)), one, zero)
    return busy if c.n == 1 else functools.reduce(b.fadd, [c.element(busy, i) for i in range(c.n)])


@jit_step
def lanes_quiet_flags(F, reg, jr, t_echo, smooth_at, bound, may_be_quiet, lanes):
    """Rows L_Q, L_TURN and L_STALE of every lane: L_Q for a live lane with no echo of a past switch in its
    delayed interval (its next kink not before ``t_echo``), both guards negative, smooth delayed signals at
    the new grid point where ``smooth_at`` (their left and right slopes equal in register entry ``jr``), a
    bounded state; L_TURN where such a lane's guard slope turns from rising to falling (its graze is tested
    apart, :func:`lanes_quiet`), L_STALE set where L_Q and not L_TURN (the emitted :func:`_quiet_flags`).
    Returns how many lanes are live and not quiet."""
    return _quiet_flags(F, reg, jr, t_echo, smooth_at, bound, may_be_quiet, lanes)


@jit_step
def lanes_quiet(F, reg, jr, jn, k, m, h, bound, may_be_quiet, lanes):
    """Which lanes' steps stay quiet (row L_Q: 1.0 or 0.0; row L_STALE set for them); returns how many live lanes
    are not quiet. The tests of :func:`lanes_quiet_flags` as SIMD vectors, then the graze test (:func:`graze`)
    for a lane whose guard's slope turns from rising to falling in the step (row L_TURN) alone."""
    W = len(lanes)
    busy = lanes_quiet_flags(F, reg, jr, (k - m + 1) * h, jn > 0, bound, may_be_quiet, lanes)
    for l in range(W):
        if F[L_TURN * W + l] != 0.0:
            if _lane_grazes(F, W, l, h):
                F[L_Q * W + l] = 0.0
                busy += 1.0
            else:
                F[L_STALE * W + l] = 1.0
    return busy


@jit_step
def lane_load_entries(reg, W, l, ra, rb, entries):
    """Lane l's register entries ``entries`` from the block's ``reg`` into its own registers ``ra``, ``rb``."""
    for j in entries:
        for col in range(N_RCOL):
            ra[j, col] = reg[reg_at(j, 0, col, W) + l]
            rb[j, col] = reg[reg_at(j, 1, col, W) + l]


@jit_step
def lane_store_entries(reg, W, l, ra, rb, entries):
    """Lane l's register entries ``entries`` from its own registers into the block's ``reg``."""
    for j in entries:
        for col in range(N_RCOL):
            reg[reg_at(j, 0, col, W) + l] = ra[j, col]
            reg[reg_at(j, 1, col, W) + l] = rb[j, col]


@jit_step
def lanes_metric(F, t1, r0, lanes):
    """The metric piece ``[t_prev, t1]`` of ``wl`` of every lane whose step was quiet (row L_Q).

    A quiet or calm piece (:func:`study.accumulator.is_quiet`,
    :func:`study.accumulator.is_calm`) adds its integrals
    (:func:`study.accumulator.quiet_terms`) and moves the extremes, as
    :func:`study.accumulator.add_quiet` does, and its end becomes the next
    piece's start; any other is flagged (L_SPLIT) for :func:`lane_split`.
    A lane alone defers its pieces instead (:func:`pend_piece`).
    """
    W = len(lanes)
    band = BAND * r0
    for l in range(W):
        t0 = F[(L_FST + F_TPREV) * W + l]
        y0 = F[(L_FST + F_YPREV) * W + l]
        dy0 = F[(L_FST + F_DYPREV) * W + l]
        ddy0 = F[(L_FST + F_DDYPREV) * W + l]
        y1 = F[(L_XN + 1) * W + l]
        wl1 = F[L_WL1 * W + l]
        wl2 = F[L_WL2 * W + l]
        quiet, terms = piece_terms(t0, y0, dy0, ddy0, t1, y1, wl1, wl2, r0)
        add_piece(F, W, l, F[L_Q * W + l] != 0.0, quiet, terms, t0, y0, dy0, ddy0, t1, y1, wl1, wl2, r0, band)


@jit_step
def piece_terms(t0, y0, dy0, ddy0, t1, y1, wl1, wl2, r0):
    """The metric piece of ``wl`` from ``(t0, y0, dy0, ddy0)`` to ``(t1, y1, wl1, wl2)`` (times, values, slopes,
    curvatures): is it quiet (:func:`study.accumulator.is_quiet`), and its integrals if so (``quiet_terms``)."""
    H = t1 - t0
    m0 = H * dy0
    m1 = H * wl1
    p0, p1 = bump(y0, y1, m0, m1, H * H * ddy0, H * H * wl2)
    return is_quiet(y0, y1, m0, m1, r0), quiet_terms(t0, H, y0, y1, m0, m1, p0, p1, r0)


@jit_step
def add_piece(F, W, l, q, quiet, terms, t0, y0, dy0, ddy0, t1, y1, wl1, wl2, r0, band):
    """Lane l's metric piece of a step quiet (``q``) or not, tested and integrated by :func:`piece_terms`, into
    its rows: the integrals and extremes of a quiet piece, L_SPLIT for one to split, the next piece's start.
    Written without branches, so that a block's lanes run it as SIMD vectors. A kept value is stored plus 0.0
    (``x + 0.0`` is ``x``, but for a -0.0, made +0.0): stored as loaded, LLVM made the row's store (and the
    sums' loads) masked, ``vmaskmovpd``, which is slow on this processor (README)."""
    pq = q & quiet
    for j in range(4):  # read here, not through _metric_rows: read that way, a population was 2.5 % slower (make ab)
        F[(L_SUM + j) * W + l] = F[(L_SUM + j) * W + l] + (terms[j] if pq else 0.0)
    ext = (F[L_EXT * W + l], F[(L_EXT + 1) * W + l], F[(L_EXT + 2) * W + l], F[(L_EXT + 3) * W + l],
           F[(L_EXT + 4) * W + l])
    moved = _quiet_extremes(ext, y1, t1, r0, band)
    for j in range(5):
        F[(L_EXT + j) * W + l] = moved[j] if pq else ext[j] + 0.0
    split = q & (not pq) & (t1 - t0 > 0.0)
    F[L_SPLIT * W + l] = 1.0 if split else 0.0
    moves = q & (not split)  # a piece to split keeps its start for lane_split
    F[(L_FST + F_TPREV) * W + l] = t1 if moves else t0 + 0.0
    F[(L_FST + F_YPREV) * W + l] = y1 if moves else y0 + 0.0
    F[(L_FST + F_DYPREV) * W + l] = wl1 if moves else dy0 + 0.0
    F[(L_FST + F_DDYPREV) * W + l] = wl2 if moves else ddy0 + 0.0


# A lane alone (W = 1) defers the metric pieces of its quiet steps, up to N_PEND of them, and then runs their
# tests and integrals as SIMD vectors with the pieces as lanes (about a third of a lone lane's quiet step was
# its metric, in scalar code). They are then added in order, as at each step: the same bits. Rows of
# Block.pend, N_PEND + 1 columns each: the pieces' ends (column 0: the first one's start), then what
# piece_terms gives each piece (columns 0 .. N_PEND - 1).
N_PEND = 8
PEND_COLS = N_PEND + 1
(PD_T, PD_Y, PD_DY, PD_DDY, PD_QUIET, PD_TERMS, N_PD) = _layout(1, 1, 1, 1, 1, 4)


@jit_step
def pend_piece(F, P, n, t1):
    """Defer the metric piece of a lone lane's quiet step ending at ``t1`` as the ``n``-th pending; returns n + 1."""
    if n == 0:
        for r in range(4):
            P[(PD_T + r) * PEND_COLS] = F[L_FST + F_TPREV + r]
    c = n + 1
    P[PD_T * PEND_COLS + c] = t1
    P[PD_Y * PEND_COLS + c] = F[L_XN + 1]
    P[PD_DY * PEND_COLS + c] = F[L_WL1]
    P[PD_DDY * PEND_COLS + c] = F[L_WL2]
    return n + 1


@jit_step
def _pending_end(P, c):
    """Column c of the pending pieces: a time, and wl's value, slope and curvature there."""
    return P[PD_T * PEND_COLS + c], P[PD_Y * PEND_COLS + c], P[PD_DY * PEND_COLS + c], P[PD_DDY * PEND_COLS + c]


@jit_step
def flush_pieces(F, P, n, acc, fst, r0):
    """The ``n`` pending pieces of a lone lane (:func:`pend_piece`) into its rows and ``acc``, in order, as
    :func:`lanes_metric` and :func:`lane_split` would have added them at their steps; returns 0."""
    band = BAND * r0
    for p in range(N_PEND):  # every column, pending or not: SIMD vectors (the rest is never used)
        t0, y0, dy0, ddy0 = _pending_end(P, p)
        t1, y1, wl1, wl2 = _pending_end(P, p + 1)
        quiet, terms = piece_terms(t0, y0, dy0, ddy0, t1, y1, wl1, wl2, r0)
        P[PD_QUIET * PEND_COLS + p] = 1.0 if quiet else 0.0
        for j in range(4):
            P[(PD_TERMS + j) * PEND_COLS + p] = terms[j]
    _add_pending(F, P, n, acc, fst, r0, band)
    return 0


@jit_step
def _add_pending(F, P, n, acc, fst, r0, band):
    """The ``n`` pending pieces, tested and integrated (P's rows PD_QUIET, PD_TERMS), added in order into a lone
    lane's rows as :func:`add_piece` adds them, a piece to split by :func:`lane_split`. The integrals and the
    extremes are carried in registers from piece to piece, and F's rows written once: through F, each piece's
    additions waited for the last one's stores (the same additions in the same order: the same bits)."""
    sums, ext = _metric_rows(F)
    split = F[L_SPLIT]
    for p in range(n):
        t1, y1, wl1, wl2 = _pending_end(P, p + 1)
        t0, y0, dy0, ddy0 = _pending_end(P, p)
        split = 0.0
        if P[PD_QUIET * PEND_COLS + p] != 0.0:
            c = PD_TERMS * PEND_COLS + p
            sums = (sums[0] + P[c], sums[1] + P[c + PEND_COLS], sums[2] + P[c + 2 * PEND_COLS],
                    sums[3] + P[c + 3 * PEND_COLS])
            ext = _quiet_extremes(ext, y1, t1, r0, band)
        elif t1 - t0 > 0.0:  # (a piece of no length: its end becomes the start, nothing added)
            _put_metric_rows(F, sums, ext)
            F[L_FST + F_TPREV], F[L_FST + F_YPREV], F[L_FST + F_DYPREV], F[L_FST + F_DDYPREV] = t0, y0, dy0, ddy0
            F[L_SPLIT] = 1.0
            lane_split(F, 1, 0, acc, fst, t1, y1, wl1, wl2, r0)
            sums, ext = _metric_rows(F)
            split = F[L_SPLIT]
    _put_metric_rows(F, sums, ext)
    F[L_SPLIT] = split
    if n > 0:
        t1, y1, wl1, wl2 = _pending_end(P, n)
        F[L_FST + F_TPREV], F[L_FST + F_YPREV], F[L_FST + F_DYPREV], F[L_FST + F_DDYPREV] = t1, y1, wl1, wl2


@jit_step
def _metric_rows(F):
    """A lone lane's integrals since its last fold (rows L_SUM) and its running extremes (L_EXT), as tuples."""
    return ((F[L_SUM], F[L_SUM + 1], F[L_SUM + 2], F[L_SUM + 3]),
            (F[L_EXT], F[L_EXT + 1], F[L_EXT + 2], F[L_EXT + 3], F[L_EXT + 4]))


@jit_step
def _put_metric_rows(F, sums, ext):
    """:func:`_metric_rows`' tuples back into a lone lane's rows."""
    for j in range(4):
        F[L_SUM + j] = sums[j]
    for j in range(5):
        F[L_EXT + j] = ext[j]


@jit_step
def _quiet_extremes(ext, y1, t1, r0, band):
    """The running extremes (:data:`EXT_SLOTS`) after a quiet piece that ends at ``wl = y1``, ``t = t1``: the
    peak and its time, the minimum and its time, the last exit from the band."""
    wmax, tpeak = (y1, t1) if y1 > ext[0] else (ext[0], ext[1])
    wmin, tmin = (y1, t1) if y1 < ext[2] else (ext[2], ext[3])
    return wmax, tpeak, wmin, tmin, (t1 if abs(r0 - y1) > band else ext[4])


@jit_step
def lane_fold(F, W, l, acc, fst):
    """Lane l's metric rows into its accumulator and ``fst``, before a scalar piece uses them: the integrals
    since the last fold (then zeroed), the running extremes, the piece's start and the next echo."""
    for j in range(4):
        acc[SUM_SLOTS[j]] += F[(L_SUM + j) * W + l]
        F[(L_SUM + j) * W + l] = 0.0
    for j in range(5):
        acc[EXT_SLOTS[j]] = F[(L_EXT + j) * W + l]
    for j in range(N_FST):
        fst[j] = F[(L_FST + j) * W + l]


@jit_step
def lane_unfold(F, W, l, acc, fst):
    """The running extremes, the piece's start and the next echo back into lane l's rows, after a scalar piece."""
    for j in range(5):
        F[(L_EXT + j) * W + l] = acc[EXT_SLOTS[j]]
    for j in range(N_FST):
        F[(L_FST + j) * W + l] = fst[j]


@jit
def lane_full_step(M_ref, S_ref, Rw_ref, i, L_ref, F, reg, W, l, acc, rec_ref, k, ja, jb, jr, w):
    """Lane l's step k as the scalar :func:`full_step`, on its own registers (entries ``ja``, ``jb``, ``jr`` from
    the block's ``reg``, entry ``w`` back); its end state, rows and guards back into F.

    Returns False once the state has diverged. Compiled on its own, not inlined
    into :func:`run_block`: it is rare, and inlined into both block widths it
    doubled the kernel's compile time. So it and :func:`full_step` take the
    structures by reference (:func:`by_ref`), not their arrays by value.
    """
    M, S = deref(M_ref), deref(S_ref)
    C = gain_rows(deref(Rw_ref), i)
    lane = lane_view(deref(L_ref), l)
    ist = lane.ist
    s = ist[S_MODE]
    lane_load_entries(reg, W, l, lane.ra, lane.rb, (ja, jb, jr))
    for q in range(NX):
        lane.x[q] = F[(L_X + q) * W + l]
    lane_fold(F, W, l, acc, lane.fst)
    if F[L_STALE * W + l] != 0.0:  # quiet steps keep no slope: the one right of this step's start, for the full step
        _deriv(M.A, M.B, M.c, s, lane.x, lane.ra[ja, RV], lane.rb[ja, RV], lane.xdR)
        F[L_STALE * W + l] = 0.0
    crossed = F[L_GE * W + l] >= 0.0 or F[(L_GE + 2) * W + l] >= 0.0  # this step's guards at its end
    live = full_step(M_ref, S_ref, Rw_ref, i, L_ref, l, acc, rec_ref, k, ja, jb, w, crossed)
    lane_store_entries(reg, W, l, lane.ra, lane.rb, (w,))
    lane_unfold(F, W, l, acc, lane.fst)
    if ist[S_MODE] != s:
        load_slot(F, W, l, M, C, ist[S_MODE], s, S.has_b)
    for q in range(NX):
        F[(L_XN + q) * W + l] = lane.x[q] if live else 0.0  # a dead lane idles on a zero state
    F[L_LIVE * W + l] = 1.0 if live else 0.0
    lane_guards(F, W, l, M.G, M.g0, ist[S_MODE], lane.x, lane.xdR)
    if not live:
        acc[I_EEND] = S.r0 - lane.x[1]
    return live


@jit
def lane_start(M, S, C, lane, F, reg, W, l, acc, rec, idle):
    """Lane l at t = 0+ (:func:`_start`), its registers, its rows for its first slot, its guards, its metric rows."""
    _start(M, S, C, lane, acc, rec)
    for j in range(lane.ra.shape[0]):
        lane_store_entries(reg, W, l, lane.ra, lane.rb, (j,))
    if idle:
        lane.ist[S_FLAGS] = DIVERGED
    F[L_LIVE * W + l] = 0.0 if idle else 1.0
    F[L_STALE * W + l] = 0.0
    s = lane.ist[S_MODE]
    load_slot(F, W, l, M, C, s, -1, S.has_b)
    for q in range(NX):
        F[(L_XN + q) * W + l] = lane.x[q]
    lane_guards(F, W, l, M.G, M.g0, s, lane.x, lane.xdR)
    for j in range(4):
        F[(L_SUM + j) * W + l] = 0.0
    lane_unfold(F, W, l, acc, lane.fst)


@jit
def lane_split(F, W, l, acc, fst, t1, y1, wl1, wl2, r0):
    """Lane l's metric piece ``[t_prev, t1]`` that is not quiet, ending at ``wl = y1`` with slope ``wl1`` and
    curvature ``wl2``: in its rows where it is calm (:func:`study.accumulator.is_calm`, on the lane's extremes
    so far), else by :func:`study.accumulator.add_split`; its end becomes the next piece's start."""
    t0, y0 = F[(L_FST + F_TPREV) * W + l], F[(L_FST + F_YPREV) * W + l]
    dy0, ddy0 = F[(L_FST + F_DYPREV) * W + l], F[(L_FST + F_DDYPREV) * W + l]
    H = t1 - t0
    m0 = H * dy0
    m1 = H * wl1
    p0, p1 = bump(y0, y1, m0, m1, H * H * ddy0, H * H * wl2)
    lo, hi = piece_range(y0, y1, m0, m1, p0, p1)
    if is_calm(lo, hi, r0, F[L_EXT * W + l], F[(L_EXT + 2) * W + l]):  # the ripple's turns: no fold
        add_piece(F, W, l, True, True, quiet_terms(t0, H, y0, y1, m0, m1, p0, p1, r0), t0, y0, dy0, ddy0, t1, y1,
                  wl1, wl2, r0, BAND * r0)
        return
    lane_fold(F, W, l, acc, fst)
    add_split(acc, t0, H, y0, y1, m0, m1, p0, p1, r0)
    lane_unfold(F, W, l, acc, fst)
    F[(L_FST + F_TPREV) * W + l] = t1
    F[(L_FST + F_YPREV) * W + l] = y1
    F[(L_FST + F_DYPREV) * W + l] = wl1
    F[(L_FST + F_DDYPREV) * W + l] = wl2


@jit_step
def _lane_acc(acc, pad, i0, l, n_live):
    """Lane l's accumulator: its gain set's row of ``acc``, or the block's own for an idle lane."""
    return acc[i0 + l] if l < n_live else pad[l]


@jit_lanes
def run_block(M, S, Rw, i0, n_live, B, acc, flags, nsw, rec, lanes):
    """Gain sets ``i0 .. i0 + n_live - 1`` of ``Rw`` in lock step over the horizon into ``acc``, ``flags``,
    ``nsw``, on W = ``len(lanes)`` lanes (the lanes from ``n_live`` on idle); returns the record count (a
    trajectory is kept with W = 1 only).

    Each grid step: the quiet step of all lanes, from the Hermite data of their
    delayed intervals in the registers, which it writes their entries into
    (:func:`lanes_map`), the test of which stay quiet (:func:`lanes_quiet`); then
    lane by lane, a live lane that is not quiet runs the
    scalar full step (:func:`lane_full_step`); then the metric pieces of the quiet
    lanes (:func:`lanes_metric`; those to be split, one by one), and every lane's
    end becomes its start (:func:`lanes_commit`). A lane alone (W = 1) defers its
    quiet steps' metric pieces instead and runs them eight at a time
    (:func:`pend_piece`, :func:`flush_pieces`), before a full step and at the end.
    """
    W = len(lanes)
    Wr = W + 0  # the width as a run-time integer: the scalar pieces below are compiled once for every width
    L, F, reg = B.lanes, B.F, B.reg
    h, m, has_b, r0, bound, k_load = S.h, S.m, S.has_b, S.r0, S.bound, S.k_load
    k_end = S.n_steps - 1  # the last step may end before a whole step: always a full one
    R = m + 2
    keep = W == 1 and rec.t.shape[0] > 0
    M_ref, S_ref, Rw_ref, L_ref, rec_ref = by_ref(M), by_ref(S), by_ref(Rw), by_ref(L), by_ref(rec)
    for l in range(W):
        # an idle lane idles on a live one's rows, and is skipped as a diverged lane is
        lane_start(M, S, gain_rows(Rw, i0 + min(l, n_live - 1)), lane_view(L, l), F, reg, Wr, l,
                   _lane_acc(acc, B.acc_pad, i0, l, n_live), rec, l >= n_live)
    lanes_commit(F, lanes)
    # (np.int64: a literal 1 or 0 would type the calls below, and every piece they reach, apart, compiling each twice)
    npend = 0  # a lane alone: its metric pieces deferred (pend_piece)
    ja, w = R, np.int64(1)  # ring entries of the delayed interval's start and of the new grid point; R stays zero (t < 0)
    for k in range(S.n_steps):
        ja_k, jb = delayed_interval(k, m, ja, R)
        jn = k + 1 - m
        jr = right_limit_entry(k, m, jb, R)
        lanes_map(F, reg, ja_k, jb, w, h, has_b, lanes)
        # the delayed signals jump (t = Td) at the new grid point, or the load steps: a full step for all
        may_be_quiet = k < k_end and k + 1 != k_load and jn != 0
        t1 = (k + 1) * h
        busy = lanes_quiet(F, reg, jr, jn, k, m, h, bound, may_be_quiet, lanes)
        for l in range(W if W == 1 or busy > 0.0 else 0):  # a block whose lanes all stay quiet: nothing lane by lane
            if F[L_Q * W + l] != 0.0:
                if W == 1:
                    npend = pend_piece(F, B.pend, npend, t1)
                    if npend == N_PEND:
                        npend = flush_pieces(F, B.pend, npend, acc[i0], L.fst[0], r0)
                if keep:
                    x = L.x[l]
                    for q in range(NX):
                        x[q] = F[(L_XN + q) * W + l]
                    _record(M.Ts0, M.Ts_row, x, L.ist[l], rec.t, rec.x, rec.mode, rec.Ts, rec.Tm, rec.u, t1,
                            reg[reg_at(w, 0, RV, W) + l], reg[reg_at(w, 1, RV, W) + l], reg[reg_at(w, 1, RFR, W) + l],
                            reg[reg_at(jr, 1, RV, W) + l] if jn >= 0 else 0.0, S.Tc, h)
            elif F[L_LIVE * W + l] != 0.0:
                if W == 1 and npend > 0:  # the full step folds the metric rows: the pending pieces first
                    npend = flush_pieces(F, B.pend, npend, acc[i0], L.fst[0], r0)
                lane_full_step(M_ref, S_ref, Rw_ref, i0 + l, L_ref, F, reg, Wr, l, acc[i0 + l], rec_ref, k, ja_k,
                               jb, jr, w)
        if W > 1:
            lanes_metric(F, t1, r0, lanes)
            for l in range(W):
                if F[L_SPLIT * W + l] != 0.0:  # a piece to split at its levels (about 120 steps of 5000 with backlash)
                    lane_split(F, Wr, l, _lane_acc(acc, B.acc_pad, i0, l, n_live), L.fst[l], t1,
                               F[(L_XN + 1) * W + l], F[L_WL1 * W + l], F[L_WL2 * W + l], r0)
        lanes_commit(F, lanes)
        w = w + 1 if w + 1 < R else 0
        ja = jb if k >= m else ja_k
    if W == 1 and npend > 0:
        npend = flush_pieces(F, B.pend, npend, acc[i0], L.fst[0], r0)
    for l in range(n_live):
        ist = L.ist[l]
        lane_fold(F, W, l, acc[i0 + l], L.fst[l])
        if not ist[S_FLAGS] & DIVERGED:
            acc[i0 + l, I_EEND] = r0 - L.x[l, 1]  # the last step is a full one: the lane's own state is current
        flags[i0 + l] = ist[S_FLAGS]
        nsw[i0 + l] = ist[S_NSW]
    return L.ist[W - 1, S_NREC]


@jit_lanes
def run_population(M, S, Rw, B, acc, flags, nsw, rec):
    """Every gain set of ``Rw`` into ``acc[i]``, ``flags[i]``, ``nsw[i]``: blocks of W_BLOCK in lock step, a rest
    of at least PAD_MIN as a padded block, a smaller one gain set by gain set (:func:`run_block`); returns the
    record count (a trajectory is kept for a single gain set only).

    A gain set gets the same bits alone or in a block, wherever it sits in the
    population (tests/test_engine.py). One compiled call for the population saves
    the dispatch of the structures' arrays (about 14 us a gain set).
    """
    n = acc.shape[0]
    nrec = 0
    i = np.int64(0)  # not a literal 0, which would compile run_block once more for its first call
    while n - i >= PAD_MIN:
        n_live = min(W_BLOCK, n - i)
        nrec = run_block(M, S, Rw, i, n_live, B, acc, flags, nsw, rec, LANES_BLOCK)
        i += n_live
    while i < n:
        nrec = run_block(M, S, Rw, i, np.int64(1), B, acc, flags, nsw, rec, LANES_ONE)
        i += 1
    return nrec

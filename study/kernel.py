"""The exact engine's compiled kernel: many gain sets advanced together, as SIMD lanes.

Every array is passed in one of three typed structures (NamedTuples of
arrays, built by :mod:`study.engine`):

* :class:`Maps`, shared by every lane: the exact per-mode step maps of
  :mod:`study.discretise` (they do not depend on the gains), indexed by the
  mode slot ``mode + 1``;
* :class:`Rows`, one column per lane (lanes last, so that a loop over lanes
  is a SIMD loop): the controller rows that map the state to the two delayed
  signals ``a = Ca x + Da r0`` and ``b = Cb x + Db r0``;
* :class:`Settings`: the step ``h``, the delay ``m`` in steps, the horizon,
  the divergence bound and the chatter cap.

A step of the whole population is four named pieces:

1. :func:`fast_map` (lanes in SIMD): the exact map ``x+ = Phi x + GamH U + aff``
   of each lane's mode, the state's slope at the end, and :func:`guard_test`,
   which marks a lane *slow* when its end state is past a guard or the guard's
   Hermite bound touches zero inside the step;
2. :func:`slow_step` (one lane at a time, for the slow lanes and for the lanes
   whose delayed interval holds a past switch): the Taylor series of the mode's
   exponential, the switch located inside the step by :func:`locate_switch`,
   the switch itself (:func:`take_switch`), the rest of the step in the new mode;
3. :func:`push_register` (lanes in SIMD): values, one-sided slopes and
   curvatures of the delayed signals into the shift register, a ring of
   ``m + 2`` entries, so memory does not grow with the horizon;
4. :func:`accumulate_quiet` (lanes in SIMD): the quadrature of a piece of
   ``wl`` with nothing to locate; the other pieces go to
   :func:`study.accumulator.accumulate` lane by lane.

Lanes in the contact modes share one map (the modes ``-1`` and ``+1`` differ
only in the constant term), the play has another: a SIMD step computes both
and selects per lane, and skips a map that no lane uses.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np
from numba import literally

from .accumulator import (
    BAND,
    CHATTER,
    DIVERGED,
    GL_B,
    GL_S,
    GL_W,
    I_EEND,
    I_IAE,
    I_ISE,
    I_ITAE,
    I_ITSE,
    I_TDIV,
    I_TLAST,
    I_TPEAK,
    I_WMAX,
    TRUNCATED,
    acc_init,
    accumulate,
    herm,
    is_quiet,
)

# no reassociation: a lane's arithmetic is then the same in the SIMD body, in its remainder and in a
# one-lane run, so a population gives every gain set the bits of its single run
jit = nb.njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")

# layout of the augmented state z (see study.discretise): x, the two quintic inputs, 1
NX = 6
NC = 6  # coefficients per delayed signal
IA = NX
IB = NX + NC
NZ = NX + 2 * NC + 1
# register columns per grid point: value, slope h*f' (left, right), curvature h^2 f'' (left, right)
RV, RFL, RFR, RSL, RSR = range(5)
# kink columns: t, then for a and for b: value, slope left, slope right, curvature left, curvature right
N_KINK = 11
PLAY, CONTACT = 1, 2  # mode slots of the play and of the (+alpha) contact


class Maps(NamedTuple):
    """The exact per-mode maps, shared by every lane (see :class:`study.discretise.Discretisation`)."""

    Phi: np.ndarray
    GamH: np.ndarray
    aff: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    PX: np.ndarray
    K: np.ndarray
    ng: np.ndarray
    G: np.ndarray
    g0: np.ndarray
    target: np.ndarray
    reset: np.ndarray
    GT: np.ndarray
    Ts_row: np.ndarray
    Ts0: np.ndarray
    H5: np.ndarray
    MapC: np.ndarray  # (6, 18) [Phi | GamH] of the contact: the SIMD step's coefficients
    MapP: np.ndarray  # (6, 18) the same for the play
    DerC: np.ndarray  # (6, 8) [A | B] of the contact: the slope at the step's end
    DerP: np.ndarray  # (6, 8)


class Rows(NamedTuple):
    """Controller rows, one column per lane: ``a = Ca x + Dar``, curvature rows ``CaA[s] = Ca A[s]``."""

    Ca: np.ndarray  # (6, L)
    Cb: np.ndarray  # (6, L)
    Dar: np.ndarray  # (L,)  Da r0
    Dbr: np.ndarray  # (L,)
    CaA: np.ndarray  # (3, 6, L)
    CbA: np.ndarray
    CaB: np.ndarray  # (3, 2, L)
    CbB: np.ndarray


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


class Record(NamedTuple):
    """Where one lane's trajectory goes (length 0: not kept)."""

    t: np.ndarray
    x: np.ndarray  # (n, 6)
    mode: np.ndarray
    Ts: np.ndarray
    Tm: np.ndarray
    u: np.ndarray
    sw_t: np.ndarray
    sw_mode: np.ndarray


class Lanes(NamedTuple):
    """The state of a chunk of lanes (lanes last), allocated by :func:`new_lanes`."""

    x: np.ndarray  # (6, L) state at the step's start
    xn: np.ndarray  # (6, L) state at the step's end
    xd: np.ndarray  # (6, L) its slope (left limit)
    xdR: np.ndarray  # (6, L) slope right of the step's start
    ue: np.ndarray  # (4, L) a, b and their slopes at the step's end (left limits)
    s: np.ndarray  # (L,) mode slot
    slow: np.ndarray  # (L,) the step must be redone by series
    odd_reg: np.ndarray  # (L,) the register entry needs right limits of its own (push_odd)
    odd_acc: np.ndarray  # (L,) the metric piece needs the one-lane accumulator
    cand: np.ndarray  # (L,) the guard's slope changes sign inside the step: test for a graze
    live: np.ndarray  # (L,) not diverged
    ra: np.ndarray  # (m + 3, 5, L) register of a; the last entry stays zero (t < 0)
    rb: np.ndarray
    t_prev: np.ndarray  # (L,) start of the open metric piece of wl
    y_prev: np.ndarray
    dy_prev: np.ndarray
    kinks: np.ndarray  # (L, KR, 11) the delayed signals at each recent switch
    kq: np.ndarray  # (L,) first kink not yet behind the delayed interval (a counter; slot = kq % KR)
    kn: np.ndarray  # (L,) kinks stored so far
    knext: np.ndarray  # (L,) time of kink kq, inf if none
    flags: np.ndarray
    nsw: np.ndarray
    nrec: np.ndarray  # (1,) records written (lane 0)
    V: np.ndarray  # (18, L) work: the SIMD step's inputs (x, Hermite data of a and b)
    U: np.ndarray  # (8, L) work: the slope's inputs (x at the end, a and b there)


@jit
def new_lanes(L, m, cap):
    R = m + 2
    KR = (m + 2) * cap + 8
    return Lanes(
        np.zeros((NX, L)), np.zeros((NX, L)), np.zeros((NX, L)), np.zeros((NX, L)), np.zeros((4, L)),
        np.zeros(L, np.int64), np.zeros(L, np.uint8), np.zeros(L, np.uint8), np.zeros(L, np.uint8),
        np.zeros(L, np.uint8), np.ones(L, np.uint8),
        np.zeros((R + 1, 5, L)), np.zeros((R + 1, 5, L)),
        np.zeros(L), np.zeros(L), np.zeros(L),
        np.zeros((L, KR, N_KINK)), np.zeros(L, np.int64), np.zeros(L, np.int64), np.full(L, np.inf),
        np.zeros(L, np.int64), np.zeros(L, np.int64), np.zeros(1, np.int64),
        np.zeros((NX + 2 * NC, L)), np.zeros((NX + 2, L)),
    )


# --------------------------------------------------------------------------
# small pieces


@jit
def _deriv(M, s, x, u0, u1, out):
    """out = dx/dt in mode slot s (the first 6 entries of x are used)."""
    for i in range(NX):
        v = M.c[s, i] + M.B[s, i, 0] * u0 + M.B[s, i, 1] * u1
        for j in range(NX):
            v += M.A[s, i, j] * x[j]
        out[i] = v


@jit
def _end_slopes(M, s, x, u0, u1, du0, du1, xd, xdd):
    """x' and x'' where the inputs are (u0, u1) with slopes (du0, du1)."""
    _deriv(M, s, x, u0, u1, xd)
    for i in range(NX):
        v = M.B[s, i, 0] * du0 + M.B[s, i, 1] * du1
        for j in range(NX):
            v += M.A[s, i, j] * xd[j]
        xdd[i] = v


@jit
def _col_dot(C, l, x):
    """Row ``C[:, l]`` (one lane's controller row) times the vector x."""
    v = 0.0
    for j in range(NX):
        v += C[j, l] * x[j]
    return v


@jit
def _poly(coef, K, x):
    v = coef[K]
    for k in range(K - 1, -1, -1):
        v = v * x + coef[k]
    return v


@jit
def _poly_d(coef, K, x):
    v = K * coef[K]
    for k in range(K - 1, 0, -1):
        v = v * x + k * coef[k]
    return v


@jit
def _poly_root(coef, K, lo, hi):
    """Root of a polynomial bracketed by p(lo) < 0 <= p(hi): safeguarded Newton."""
    x = hi
    for _ in range(100):
        f = _poly(coef, K, x)
        if f >= 0.0:
            hi = x
        else:
            lo = x
        if hi - lo <= 1e-15 * max(1.0, hi):
            return hi
        d = _poly_d(coef, K, x)
        xn = x - f / d if d != 0.0 else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        x = xn
    return hi


@jit
def _first_crossing(coef, K, dmax, eps):
    """First ``x`` in (eps, dmax] where the guard polynomial reaches zero, or -1."""
    nsamp = 8
    xp = eps
    vp = _poly(coef, K, xp)
    if vp >= 0.0:
        return eps
    dp = _poly_d(coef, K, xp)
    for q in range(1, nsamp + 1):
        x = eps + (dmax - eps) * q / nsamp
        v = _poly(coef, K, x)
        if v >= 0.0:
            return _poly_root(coef, K, xp, x)
        d = _poly_d(coef, K, x)
        # an interior maximum: does it reach zero? (skip when the Hermite bound is far below)
        w = x - xp
        if dp > 0.0 and d < 0.0 and max(vp, v) + 0.5 * w * (dp - d) >= 0.0:
            lo, hi = xp, x
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                if _poly_d(coef, K, mid) > 0.0:
                    lo = mid
                else:
                    hi = mid
            xm = 0.5 * (lo + hi)
            if _poly(coef, K, xm) >= 0.0:
                return _poly_root(coef, K, xp, xm)
        xp, vp, dp = x, v, d
    return -1.0


# --------------------------------------------------------------------------
# 1. the fast step, lanes in SIMD


@jit
def sel_dot(out, Cc, Cp, V, n, s, k0, k1, k2):
    """``out[l] = (Cp if s[l] is the play else Cc) . V[:n, l] + (k0, k1, k2)[s[l]]`` for every lane.

    ``n`` is a compile-time constant (``literally``), so the dot product unrolls
    and the loop over lanes is a SIMD loop; both maps are computed, one kept.
    """
    literally(n)
    for l in range(out.shape[0]):
        vc = 0.0
        vp = 0.0
        for j in range(n):
            v = V[j, l]
            vc += Cc[j] * v
            vp += Cp[j] * v
        sl = s[l]
        out[l] = (vp if sl == PLAY else vc) + (k2 if sl == 2 else (k1 if sl == 1 else k0))


@jit
def one_dot(out, C, V, n, s, k0, k1, k2):
    """:func:`sel_dot` when every lane uses the same map ``C``."""
    literally(n)
    for l in range(out.shape[0]):
        v = 0.0
        for j in range(n):
            v += C[j] * V[j, l]
        sl = s[l]
        out[l] = v + (k2 if sl == 2 else (k1 if sl == 1 else k0))


@jit
def lane_map(out, Cc, Cp, V, n, s, k, sets):
    """Row by row ``out = C V + k[s]`` with the map of each lane's mode (``sets``: see :func:`_maps_in_use`)."""
    literally(n)
    for i in range(out.shape[0]):
        if sets == 0:
            sel_dot(out[i], Cc[i], Cp[i], V, n, s, k[0, i], k[1, i], k[2, i])
        else:
            one_dot(out[i], Cc[i] if sets == 1 else Cp[i], V, n, s, k[0, i], k[1, i], k[2, i])


@jit
def _copy_rows(dst, d0, src, s0, n):
    """dst[d0 + i, :] = src[s0 + i, :] for i < n, as plain loops (a slice assignment costs a call)."""
    for i in range(n):
        for l in range(dst.shape[1]):
            dst[d0 + i, l] = src[s0 + i, l]


@jit
def fast_map(M, S, W, ja, jb, sets):
    """End state ``xn``, its slope ``xd`` and the inputs at the end ``ue`` of every lane's exact step.

    ``ja``, ``jb``: register entries at the ends of the delayed interval;
    ``sets``: which of the contact and play maps are in use (see :func:`_maps_in_use`).
    """
    V, U = W.V, W.U
    L = W.s.shape[0]
    inv_h = 1.0 / S.h
    _copy_rows(V, 0, W.x, 0, NX)
    for sig in range(2):
        r = W.ra if sig == 0 else W.rb
        o = NX + NC * sig
        for l in range(L):
            V[o, l] = r[ja, RV, l]
            V[o + 1, l] = r[ja, RFR, l]
            V[o + 2, l] = r[ja, RSR, l]
            V[o + 3, l] = r[jb, RV, l]
            V[o + 4, l] = r[jb, RFL, l]
            V[o + 5, l] = r[jb, RSL, l]
            W.ue[sig, l] = r[jb, RV, l]
            W.ue[2 + sig, l] = r[jb, RFL, l] * inv_h
    # literal sizes NX + 2 NC, NX + NC and NX + 2, so that the dot products unroll
    if S.has_b:
        lane_map(W.xn, M.MapC, M.MapP, V, 18, W.s, M.aff, sets)
    else:
        lane_map(W.xn, M.MapC, M.MapP, V, 12, W.s, M.aff, sets)
    _copy_rows(U, 0, W.xn, 0, NX)
    _copy_rows(U, NX, W.ue, 0, 2)
    lane_map(W.xd, M.DerC, M.DerP, U, 8, W.s, M.c, sets)


@jit
def graze(gs, ge, gds, gde, h):
    """Does the Hermite cubic of a guard (ends ``gs < 0``, ``ge < 0``, slopes ``gds``, ``gde``) touch zero?

    Only asked where the slope goes from rising to falling inside the step.
    """
    ha = 6 * gs + 3 * h * gds - 6 * ge + 3 * h * gde
    hb = -6 * gs - 4 * h * gds + 6 * ge - 2 * h * gde
    hc = h * gds
    disc = hb * hb - 4 * ha * hc
    sq = math.sqrt(max(disc, 0.0))
    den = 2 * ha if ha != 0.0 else 1.0
    tol = -1e-12 * (abs(gs) + abs(ge)) - 1e-300
    r1 = (-hb - sq) / den
    r2 = (-hb + sq) / den
    hit1 = (r1 > 0.0) & (r1 < 1.0) & (herm(r1, gs, ge, h * gds, h * gde) >= tol)
    hit2 = (r2 > 0.0) & (r2 < 1.0) & (herm(r2, gs, ge, h * gds, h * gde) >= tol)
    return (gds > 0.0) & (gde < 0.0) & (disc >= 0.0) & (ha != 0.0) & (hit1 | hit2)


@jit
def _guard_row(W, slot, r, g0, h):
    """Lanes in mode ``slot`` whose guard (row ``r``, offset ``g0``) may be crossed in this step: slow.

    The end past the guard is tested in SIMD; the rarer lanes whose guard slope
    changes sign inside the step (a possible graze) get the exact test one by one.
    """
    r0, r1, r2, r3, r4, r5 = r[0], r[1], r[2], r[3], r[4], r[5]
    x, xn, xd, xdR, G4 = W.x, W.xn, W.xd, W.xdR, W.V  # V is free after the map: it holds (gs, ge, gds, gde)
    L = W.s.shape[0]
    for l in range(L):
        ge = g0 + r0 * xn[0, l] + r1 * xn[1, l] + r2 * xn[2, l] + r3 * xn[3, l] + r4 * xn[4, l] + r5 * xn[5, l]
        gde = r0 * xd[0, l] + r1 * xd[1, l] + r2 * xd[2, l] + r3 * xd[3, l] + r4 * xd[4, l] + r5 * xd[5, l]
        gds = r0 * xdR[0, l] + r1 * xdR[1, l] + r2 * xdR[2, l] + r3 * xdR[3, l] + r4 * xdR[4, l] + r5 * xdR[5, l]
        mine = W.s[l] == slot
        W.slow[l] |= (ge >= 0.0) & mine
        W.cand[l] = (gds > 0.0) & (gde < 0.0) & mine
        G4[1, l] = ge
        G4[2, l] = gds
        G4[3, l] = gde
    for l in range(L):
        if W.cand[l] and not W.slow[l]:
            gs = g0 + r0 * x[0, l] + r1 * x[1, l] + r2 * x[2, l] + r3 * x[3, l] + r4 * x[4, l] + r5 * x[5, l]
            if graze(gs, G4[1, l], G4[2, l], G4[3, l], h):
                W.slow[l] = 1


@jit
def guard_test(M, S, W):
    """Mark the lanes whose step may hold a switch: end past a guard, or a graze inside the step."""
    for l in range(W.s.shape[0]):
        W.slow[l] = 0
    for slot in range(3):
        for gi in range(M.ng[slot]):
            _guard_row(W, slot, M.G[slot, gi], M.g0[slot, gi], S.h)


# --------------------------------------------------------------------------
# 2. the slow step, one lane


@jit
def _hermite5(d, o, H5, z, zo):
    """Quintic coefficients from Hermite data d[o:o+6] = (f0, F0, S0, f1, F1, S1) into z[zo:zo+6]."""
    for i in range(6):
        v = 0.0
        for jj in range(6):
            v += H5[i, jj] * d[o + jj]
        z[zo + i] = v


@jit
def _step_data(W, l, ja, jb, data):
    """Hermite data of the delayed interval for lane l: right limits at its start, left at its end."""
    for sig in range(2):
        r = W.ra if sig == 0 else W.rb
        o = sig * NC
        data[o] = r[ja, RV, l]
        data[o + 1] = r[ja, RFR, l]
        data[o + 2] = r[ja, RSR, l]
        data[o + 3] = r[jb, RV, l]
        data[o + 4] = r[jb, RFL, l]
        data[o + 5] = r[jb, RSL, l]


@jit
def _delayed_kinks(W, l, tj, h, bp):
    """Breakpoints (fractions of the step) of the past switches inside the delayed interval (tj, tj + h)."""
    KR = W.kinks.shape[1]
    while W.kq[l] < W.kn[l] and W.kinks[l, W.kq[l] % KR, 0] <= tj:
        W.kq[l] += 1
    nb = 0
    q = W.kq[l]
    while q < W.kn[l] and W.kinks[l, q % KR, 0] < tj + h and nb < bp.shape[0]:
        bp[nb] = (W.kinks[l, q % KR, 0] - tj) / h
        nb += 1
        q += 1
    return nb


@jit
def _piece_data(W, l, data, h, nb, pdat):
    """Physical Hermite data (f0, f0', f0'', f1, f1', f1'') of a and b on each input piece."""
    KR = W.kinks.shape[1]
    for sig in range(2):
        o = sig * NC
        pdat[0, o + 0] = data[o + 0]
        pdat[0, o + 1] = data[o + 1] / h
        pdat[0, o + 2] = data[o + 2] / (h * h)
        pdat[nb, o + 3] = data[o + 3]
        pdat[nb, o + 4] = data[o + 4] / h
        pdat[nb, o + 5] = data[o + 5] / (h * h)
    for q in range(nb):
        kk = W.kinks[l, (W.kq[l] + q) % KR]
        for sig in range(2):
            o = sig * NC
            ko = 1 + 5 * sig
            # left of the switch ends piece q, right of it starts piece q + 1
            pdat[q, o + 3] = kk[ko]
            pdat[q, o + 4] = kk[ko + 1]
            pdat[q, o + 5] = kk[ko + 3]
            pdat[q + 1, o + 0] = kk[ko]
            pdat[q + 1, o + 1] = kk[ko + 2]
            pdat[q + 1, o + 2] = kk[ko + 4]


@jit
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


@jit
def series(M, S, s, z, X):
    """Taylor coefficients ``X[k]`` of the state in powers of the step fraction, from z, in mode slot s.

    ``x(sigma) = sum_k X[k] sigma^k`` is the exact solution through the step
    (``exp(M h sigma) z`` of :mod:`study.discretise`, by its recurrence
    ``(k + 1) X[k+1] = h (A X[k] + B U[k] + c [k = 0])``, with ``U[k]`` the
    inputs' quintic coefficients in z). Degree ``K[s]``: every term below 1e-17
    over a whole step. Costs ``36 K`` multiply-adds: the map rows of the augmented
    system are never formed.
    """
    h = S.h
    K = M.K[s]
    for i in range(NX):
        X[0, i] = z[i]
    for k in range(K):
        inv = h / (k + 1)
        for i in range(NX):
            v = M.c[s, i] if k == 0 else 0.0
            if k < NC:
                v += M.B[s, i, 0] * z[IA + k] + M.B[s, i, 1] * z[IB + k]
            for j in range(NX):
                v += M.A[s, i, j] * X[k, j]
            X[k + 1, i] = v * inv
    return K


@jit
def advance(X, K, z, delta, out):
    """out = the augmented state ``delta`` steps on: the state from its series X, the inputs by a polynomial shift."""
    for i in range(NX):
        v = X[K, i]
        for k in range(K - 1, -1, -1):
            v = v * delta + X[k, i]
        out[i] = v
    for o in (IA, IB):
        # moving coefficients: d_i(delta) = sum_j C(j, i) c_j delta^(j - i)
        for i in range(NC):
            v = 0.0
            binom = 1.0
            dp = 1.0
            for j in range(i, NC):
                v += binom * z[o + j] * dp
                dp *= delta
                binom = binom * (j + 1) / (j + 1 - i)
            out[o + i] = v
    out[NZ - 1] = z[NZ - 1]


@jit
def locate_switch(M, s, X, K, rem, coef):
    """First guard crossing of mode slot s within ``rem`` steps along the series X: (fraction, guard) or (-1, -1)."""
    best = -1.0
    bgi = -1
    for gi in range(M.ng[s]):
        cmax = 0.0
        for kk in range(K + 1):
            v = M.g0[s, gi] if kk == 0 else 0.0
            for j in range(NX):
                v += M.G[s, gi, j] * X[kk, j]
            coef[kk] = v
            cmax = max(cmax, abs(v))
        # the guard's effective degree on [0, 1]: drop negligible high terms
        Ke = K
        while Ke > 3 and abs(coef[Ke]) <= 1e-18 * cmax:
            Ke -= 1
        # a guard starts at zero right after a switch: look just past it
        xr = _first_crossing(coef, Ke, rem, 1e-9 * rem)
        if xr >= 0.0 and (best < 0.0 or xr < best):
            best = xr
            bgi = gi
    return best, bgi


@jit
def _store_kink(M, S, Rw, W, l, tsw, z, s_old, s_new, xd, xdd):
    """Values and one-sided slopes and curvatures of a and b at a switch (physical units)."""
    KR = W.kinks.shape[1]
    if W.kn[l] - W.kq[l] >= KR:  # more switches within one delay than the ring holds: chattering
        W.flags[l] |= CHATTER
        return
    q = W.kn[l] % KR
    if W.kn[l] == W.kq[l]:
        W.knext[l] = tsw
    W.kn[l] += 1
    kk = W.kinks[l, q]
    h = S.h
    du0 = z[IA + 1] / h
    du1 = z[IB + 1] / h
    kk[0] = tsw
    kk[1] = _col_dot(Rw.Ca, l, z) + Rw.Dar[l]
    kk[6] = _col_dot(Rw.Cb, l, z) + Rw.Dbr[l]
    _end_slopes(M, s_old, z, z[IA], z[IB], du0, du1, xd, xdd)
    kk[2] = _col_dot(Rw.Ca, l, xd)
    kk[4] = _col_dot(Rw.Ca, l, xdd)
    kk[7] = _col_dot(Rw.Cb, l, xd)
    kk[9] = _col_dot(Rw.Cb, l, xdd)
    _end_slopes(M, s_new, z, z[IA], z[IB], du0, du1, xd, xdd)
    kk[3] = _col_dot(Rw.Ca, l, xd)
    kk[5] = _col_dot(Rw.Ca, l, xdd)
    kk[8] = _col_dot(Rw.Cb, l, xd)
    kk[10] = _col_dot(Rw.Cb, l, xdd)


@jit
def take_switch(M, S, Rw, W, l, acc, rec, tsw, z, gi, xd, xdd):
    """Switch lane l at ``tsw`` through guard gi: close the metric piece, reset, store the kink, log."""
    s = W.s[l]
    _deriv(M, s, z, z[IA], z[IB], xd)  # the left slope of wl, old mode
    if W.live[l]:
        accumulate(acc, W.t_prev[l], tsw, W.y_prev[l], z[1], W.dy_prev[l], xd[1], S.r0)
    ns = M.target[s, gi]
    rv = M.reset[s, gi]
    if not math.isnan(rv):
        z[3] = rv
    _store_kink(M, S, Rw, W, l, tsw, z, s, ns, xd, xdd)
    W.s[l] = ns
    _deriv(M, ns, z, z[IA], z[IB], xd)
    W.t_prev[l] = tsw
    W.y_prev[l] = z[1]
    W.dy_prev[l] = xd[1]
    if rec.sw_t.shape[0] > W.nsw[l]:
        rec.sw_t[W.nsw[l]] = tsw
        rec.sw_mode[W.nsw[l]] = ns - 1
    W.nsw[l] += 1
    n = W.nrec[0]
    if rec.t.shape[0] > n:
        rec.t[n] = tsw
        for i in range(NX):
            rec.x[n, i] = z[i]
        rec.mode[n] = ns - 1
        rec.Ts[n] = _ts(M, ns, z)
        rec.Tm[n] = z[5] + z[IB]
        rec.u[n] = _col_dot(Rw.Ca, l, z) + Rw.Dar[l] + _col_dot(Rw.Cb, l, z) + Rw.Dbr[l] + S.Tc * _col_dot(Rw.Cb, l, xd)
        W.nrec[0] = n + 1


@jit
def _ts(M, s, x):
    v = M.Ts0[s]
    for j in range(NX):
        v += M.Ts_row[s, j] * x[j]
    return v


@jit
def slow_step(M, S, Rw, W, l, k, ja, jb, dmax, acc, rec, buf):
    """Redo lane l's step by Taylor series, locating every switch inside it (and its delayed echoes)."""
    h = S.h
    z, z2, tmp, coef, data, xd, xdd, bp, pdat, X = buf
    for i in range(NX):
        z[i] = W.x[i, l]
    z[NZ - 1] = 1.0
    _step_data(W, l, ja, jb, data)
    nb = _delayed_kinks(W, l, (k - S.m) * h, h, bp) if k >= S.m else 0
    if nb == 0:
        _hermite5(data, 0, M.H5, z, IA)
        _hermite5(data, NC, M.H5, z, IB)
    else:
        _piece_data(W, l, data, h, nb, pdat)
        _set_piece(pdat, 0, bp[0], M.H5, h, z, tmp)
    ip = 0
    sigma = 0.0
    nstep_sw = 0
    while True:
        end_piece = min(bp[ip] if ip < nb else dmax, dmax)
        rem = end_piece - sigma
        best, gi = (-1.0, -1)
        K = series(M, S, W.s[l], z, X)
        if rem > 0.0:
            best, gi = locate_switch(M, W.s[l], X, K, rem, coef)
        if best >= 0.0 and nstep_sw >= S.cap:
            W.flags[l] |= CHATTER  # a switch beyond the cap of this step: it is taken at the next step
            best = -1.0
        if best < 0.0:
            if rem > 0.0:
                advance(X, K, z, rem, z2)
                z[:] = z2
            sigma = end_piece
            if ip < nb and sigma < dmax:
                ip += 1
                nxt = bp[ip] if ip < nb else 1.0
                if nxt - sigma > 1e-12:  # a piece of zero length (two switches at one instant) carries nothing
                    _set_piece(pdat, ip, nxt - sigma, M.H5, h, z, tmp)
                continue
            break
        advance(X, K, z, best, z2)
        z[:] = z2
        sigma += best
        take_switch(M, S, Rw, W, l, acc, rec, k * h + sigma * h, z, gi, xd, xdd)
        nstep_sw += 1
    # the delayed interval's kinks are behind us now
    KR = W.kinks.shape[1]
    W.kq[l] += nb
    W.knext[l] = W.kinks[l, W.kq[l] % KR, 0] if W.kq[l] < W.kn[l] else np.inf
    for i in range(NX):
        W.xn[i, l] = z[i]
    # the moving quintics' first coefficients: the inputs and slopes at the step's end
    W.ue[0, l] = z[IA]
    W.ue[1, l] = z[IB]
    W.ue[2, l] = z[IA + 1] / h
    W.ue[3, l] = z[IB + 1] / h
    _deriv(M, W.s[l], z, z[IA], z[IB], xd)
    for i in range(NX):
        W.xd[i, l] = xd[i]


# --------------------------------------------------------------------------
# 3. the register and 4. the metrics, lanes in SIMD


@jit
def push_register(M, S, Rw, W, w, jr):
    """Write grid point ``w`` of the register from each lane's end state (left and right limits).

    ``jr``: register entry of the delayed signals at this grid point (-1 before the
    delay has passed). Where they jump (t = Td) or kink there, the right limits
    differ from the left: such lanes are marked ``odd_reg`` and redone by :func:`push_odd`.
    """
    L = W.s.shape[0]
    h = S.h
    h2 = h * h
    ra, rb = W.ra, W.rb
    for l in range(L):
        sl = W.s[l]
        pl = sl == PLAY
        du0, du1 = W.ue[2, l], W.ue[3, l]
        va = Rw.Dar[l]
        fa = 0.0
        sa = 0.0
        for j in range(NX):
            ca = Rw.Ca[j, l]
            va += ca * W.xn[j, l]
            fa += ca * W.xd[j, l]
            sa += (Rw.CaA[PLAY, j, l] if pl else Rw.CaA[CONTACT, j, l]) * W.xd[j, l]
        sa += ((Rw.CaB[PLAY, 0, l] if pl else Rw.CaB[CONTACT, 0, l]) * du0
               + (Rw.CaB[PLAY, 1, l] if pl else Rw.CaB[CONTACT, 1, l]) * du1)
        ra[w, RV, l] = va
        ra[w, RFL, l] = h * fa
        ra[w, RFR, l] = h * fa
        ra[w, RSL, l] = h2 * sa
        ra[w, RSR, l] = h2 * sa
        if jr >= 0:
            W.odd_reg[l] = (ra[jr, RFL, l] != ra[jr, RFR, l]) | (rb[jr, RFL, l] != rb[jr, RFR, l])
        else:
            W.odd_reg[l] = 0
    if S.has_b:
        for l in range(L):
            pl = W.s[l] == PLAY
            du0, du1 = W.ue[2, l], W.ue[3, l]
            vb = Rw.Dbr[l]
            fb = 0.0
            sb = 0.0
            for j in range(NX):
                cb = Rw.Cb[j, l]
                vb += cb * W.xn[j, l]
                fb += cb * W.xd[j, l]
                sb += (Rw.CbA[PLAY, j, l] if pl else Rw.CbA[CONTACT, j, l]) * W.xd[j, l]
            sb += ((Rw.CbB[PLAY, 0, l] if pl else Rw.CbB[CONTACT, 0, l]) * du0
                   + (Rw.CbB[PLAY, 1, l] if pl else Rw.CbB[CONTACT, 1, l]) * du1)
            rb[w, RV, l] = vb
            rb[w, RFL, l] = h * fb
            rb[w, RFR, l] = h * fb
            rb[w, RSL, l] = h2 * sb
            rb[w, RSR, l] = h2 * sb
    _copy_rows(W.xdR, 0, W.xd, 0, NX)


@jit
def push_odd(M, S, Rw, W, l, w, jr, xd, xdd):
    """Right limits at grid point ``w`` where the delayed signals jump or kink (lane l)."""
    h = S.h
    for i in range(NX):
        xd[i] = W.xn[i, l]
    _end_slopes(M, W.s[l], xd, W.ra[jr, RV, l], W.rb[jr, RV, l], W.ra[jr, RFR, l] / h, W.rb[jr, RFR, l] / h,
                W.xdR[:, l], xdd)
    W.ra[w, RFR, l] = h * _col_dot(Rw.Ca, l, W.xdR[:, l])
    W.ra[w, RSR, l] = h * h * _col_dot(Rw.Ca, l, xdd)
    if S.has_b:
        W.rb[w, RFR, l] = h * _col_dot(Rw.Cb, l, W.xdR[:, l])
        W.rb[w, RSR, l] = h * h * _col_dot(Rw.Cb, l, xdd)


@jit
def accumulate_quiet(S, W, acc, t1):
    """Add the piece [t_prev, t1] of ``wl`` to each live lane's metrics where it is quiet; mark the others ``odd_acc``."""
    L = W.s.shape[0]
    r0 = S.r0
    band = BAND * r0
    for l in range(L):
        t0 = W.t_prev[l]
        H = t1 - t0
        y0 = W.y_prev[l]
        y1 = W.xn[1, l]
        m0 = H * W.dy_prev[l]
        m1 = H * W.xd[1, l]
        quiet = is_quiet(y0, y1, m0, m1, r0) and W.live[l]
        W.odd_acc[l] = not quiet
        if quiet:
            if y1 > acc[I_WMAX, l]:
                acc[I_WMAX, l] = y1
                acc[I_TPEAK, l] = t1
            if abs(r0 - y1) > band:
                acc[I_TLAST, l] = t1
            for q in range(4):
                wq = GL_W[q] * 0.5 * H
                t = t0 + GL_S[q] * H
                e = r0 - (GL_B[q, 0] * y0 + GL_B[q, 1] * m0 + GL_B[q, 2] * y1 + GL_B[q, 3] * m1)
                ae = abs(e)
                acc[I_ITAE, l] += wq * t * ae
                acc[I_IAE, l] += wq * ae
                acc[I_ISE, l] += wq * e * e
                acc[I_ITSE, l] += wq * t * e * e


@jit
def close_step(S, W, acc, t1):
    """The step's end becomes the next step's start; a lane beyond the divergence bound stops."""
    L = W.s.shape[0]
    for l in range(L):
        if W.live[l]:
            W.t_prev[l] = t1
            W.y_prev[l] = W.xn[1, l]
            W.dy_prev[l] = W.xdR[1, l]
            if not (abs(W.xn[0, l]) <= S.bound and abs(W.xn[1, l]) <= S.bound):
                W.flags[l] |= DIVERGED
                acc[I_TDIV, l] = t1
                acc[I_EEND, l] = S.r0 - W.xn[1, l]
                W.live[l] = 0
        for i in range(NX):
            W.x[i, l] = W.xn[i, l]


# --------------------------------------------------------------------------
# the run


@jit
def init_lanes(M, S, Rw, W, acc, rec, xdd):
    """t = 0+: at rest, the error has stepped, the delayed signals are still zero."""
    L = W.s.shape[0]
    h = S.h
    for l in range(L):
        W.s[l] = S.slot0
        acc_init(acc[:, l])
        acc[I_WMAX, l] = 0.0
        acc[I_TPEAK, l] = 0.0
        _end_slopes(M, S.slot0, W.x[:, l], 0.0, 0.0, 0.0, 0.0, W.xdR[:, l], xdd)
        W.ra[0, RV, l] = Rw.Dar[l]
        W.rb[0, RV, l] = Rw.Dbr[l]
        W.ra[0, RFR, l] = h * _col_dot(Rw.Ca, l, W.xdR[:, l])
        W.rb[0, RFR, l] = h * _col_dot(Rw.Cb, l, W.xdR[:, l])
        W.ra[0, RSR, l] = h * h * _col_dot(Rw.Ca, l, xdd)
        W.rb[0, RSR, l] = h * h * _col_dot(Rw.Cb, l, xdd)
        W.dy_prev[l] = W.xdR[1, l]
    if rec.t.shape[0] > 0:
        rec.t[0] = 0.0
        rec.mode[0] = S.slot0 - 1
        rec.Ts[0] = _ts(M, S.slot0, W.x[:, 0])
        rec.u[0] = W.ra[0, RV, 0] + W.rb[0, RV, 0] + S.Tc * W.rb[0, RFR, 0] / h
        W.nrec[0] = 1


@jit
def _record_grid(M, S, W, rec, t1, w, jr):
    """Lane 0's state at a grid point into the record (the flag TRUNCATED once it is full)."""
    n = W.nrec[0]
    if n >= rec.t.shape[0]:
        W.flags[0] |= TRUNCATED
        return
    rec.t[n] = t1
    for i in range(NX):
        rec.x[n, i] = W.x[i, 0]
    rec.mode[n] = W.s[0] - 1
    rec.Ts[n] = _ts(M, W.s[0], W.x[:, 0])
    rec.Tm[n] = W.x[5, 0] + (W.rb[jr, RV, 0] if jr >= 0 else 0.0)
    rec.u[n] = W.ra[w, RV, 0] + W.rb[w, RV, 0] + S.Tc * W.rb[w, RFR, 0] / S.h
    W.nrec[0] = n + 1


@jit
def _maps_in_use(W):
    """0: both the contact and the play map, 1: contact only, 2: play only (see :func:`lane_map`)."""
    n_play = 0
    for l in range(W.s.shape[0]):
        n_play += W.s[l] == PLAY
    return 1 if n_play == 0 else (2 if n_play == W.s.shape[0] else 0)


@jit
def run_chunk(M, S, Rw, acc, rec):
    """Simulate the lanes of one chunk (``acc``: (N_ACC, L)); return (flags, switches, records)."""
    L = acc.shape[1]
    W = new_lanes(L, S.m, S.cap)
    nbp = S.cap + 8
    kmax = M.K.max() + 1
    buf = (np.zeros(NZ), np.zeros(NZ), np.zeros(NZ), np.zeros(kmax), np.zeros(2 * NC),
           np.zeros(NX), np.zeros(NX), np.zeros(nbp), np.zeros((nbp + 1, 2 * NC)), np.zeros((kmax, NX)))
    xd, xdd = buf[5], buf[6]
    init_lanes(M, S, Rw, W, acc, rec, xdd)
    R = S.m + 2
    h = S.h
    keep = rec.t.shape[0] > 0
    for k in range(S.n_steps):
        tk = k * h
        dmax = 1.0 if k < S.n_steps - 1 else (S.t_end - tk) / h
        j = k - S.m
        ja = j % R if j >= 0 else R  # entry R stays zero: the signals before t = 0
        jb = (j + 1) % R if j >= 0 else R
        fast_map(M, S, W, ja, jb, _maps_in_use(W))
        guard_test(M, S, W)
        t_delayed_end = (j + 1) * h
        for l in range(L):
            if W.live[l] and (W.slow[l] or dmax < 1.0 or W.knext[l] < t_delayed_end):
                slow_step(M, S, Rw, W, l, k, ja, jb, dmax, acc[:, l], rec, buf)
        w = (k + 1) % R
        jr = (k + 1 - S.m) % R if k + 1 >= S.m else -1
        push_register(M, S, Rw, W, w, jr)
        for l in range(L):
            if k + 1 == S.m or W.odd_reg[l]:
                push_odd(M, S, Rw, W, l, w, jr, xd, xdd)
        t1 = tk + dmax * h
        accumulate_quiet(S, W, acc, t1)
        for l in range(L):
            if W.odd_acc[l] and W.live[l]:
                accumulate(acc[:, l], W.t_prev[l], t1, W.y_prev[l], W.xn[1, l], W.dy_prev[l], W.xd[1, l], S.r0)
        close_step(S, W, acc, t1)
        if keep:
            _record_grid(M, S, W, rec, t1, w, jr)
        if not W.live.any():
            break
    for l in range(L):
        if W.live[l]:
            acc[I_EEND, l] = S.r0 - W.x[1, l]
    return W.flags, W.nsw, W.nrec[0]


@jit
def run_population(M, S, Rw, acc, flags, nsw):
    """Every chunk of lanes (leading axis of ``Rw``'s arrays and of ``acc``); no trajectories kept."""
    e = np.zeros(0)
    rec = Record(e, np.zeros((0, NX)), np.zeros(0, np.int64), e, e, e, e, np.zeros(0, np.int64))
    for c in range(acc.shape[0]):
        rows = Rows(Rw.Ca[c], Rw.Cb[c], Rw.Dar[c], Rw.Dbr[c], Rw.CaA[c], Rw.CbA[c], Rw.CaB[c], Rw.CbB[c])
        f, ns, _ = run_chunk(M, S, rows, acc[c], rec)
        flags[c] = f
        nsw[c] = ns

"""The default engine: exact per-mode stepping, compiled with numba.

One step ``x_{k+1} = Phi x_k + GamH U_k + aff`` per mode (see
:mod:`study.discretise`); the transport delay is a shift register of the two
delayed signals and their slopes (``Td = m h``), read back as cubic Hermite
pieces with one-sided slopes, so the jump of the command at ``t = Td`` is
exact. A step whose end state, or whose Hermite bound of a switching
function, says a guard may have been crossed is redone with the Taylor series
of the mode's exponential: the crossing is located inside the step by a
safeguarded Newton iteration on the guard's polynomial, the mode changes
(with its reset), and the rest of the step continues in the new mode; a cap
on switches per step stops chattering with a flag, never a loop.

The load speed ``wl`` is kept as a piecewise cubic Hermite curve with nodes at
the grid and at every switch (one-sided slopes); the metrics of SPEC section 7
are accumulated on it piece by piece, exactly for that curve (Gauss-Legendre
quadrature of degree 7, split at every zero of the error).

Why numba and not CasADi-generated C: measured before the project
(``shared/PERFORMANCE-NOTES.md``), the exact per-mode map in numba ran at
0.12 ms a simulation against 0.37 ms for a code-generated fixed-step RK4 map,
and it locates switches that the fixed-step map smears.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# metric accumulator slots
I_ITAE, I_IAE, I_ISE, I_ITSE, I_WMAX, I_TPEAK, I_T10, I_T90, I_TLAST, I_EEND, I_TEND, I_TDIV = range(12)
N_ACC = 12
# flags
DIVERGED, CHATTER, TRUNCATED = 1, 2, 4

_GL_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GL_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])

# reassociation lets LLVM overlap the short dot products (deterministic for one build);
# no finite-math flags, so NaN tests stay valid
def _basis(sv):
    s2, s3 = sv * sv, sv * sv * sv
    return np.array([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + sv, -2 * s3 + 3 * s2, s3 - s2])


_GL_S = 0.5 + 0.5 * _GL_X  # nodes on [0, 1]
_GL_B = np.stack([_basis(sv) for sv in _GL_S])  # (4 nodes, 4 Hermite basis values)

# error_model "numpy": a division by zero gives inf/NaN (caught as divergence), never an exception
_jit = nb.njit(cache=True, fastmath={"reassoc", "contract"}, nogil=True, error_model="numpy")


@_jit
def _herm(s, y0, y1, m0, m1):
    s2 = s * s
    s3 = s2 * s
    return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * m1


@_jit
def _herm_d(s, y0, y1, m0, m1):
    s2 = s * s
    return (6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * y1 + (3 * s2 - 2 * s) * m1


@_jit
def _herm_root(lo, hi, thr, y0, y1, m0, m1):
    """Root of the Hermite cubic minus ``thr`` on a monotone bracket [lo, hi]."""
    flo = _herm(lo, y0, y1, m0, m1) - thr
    x = 0.5 * (lo + hi)
    for _ in range(80):
        f = _herm(x, y0, y1, m0, m1) - thr
        if f == 0.0:
            return x
        if (f < 0) == (flo < 0):
            lo, flo = x, f
        else:
            hi = x
        d = _herm_d(x, y0, y1, m0, m1)
        xn = x - f / d if d != 0.0 else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) < 1e-16:
            return xn
        x = xn
        if hi - lo < 1e-16:
            break
    return x


@_jit
def _integrate(acc, t0, H, u, v, y0, y1, m0, m1, r0):
    half = 0.5 * (v - u)
    mid = 0.5 * (u + v)
    for i in range(4):
        s = mid + half * _GL_X[i]
        w = _GL_W[i] * half * H
        t = t0 + s * H
        e = r0 - _herm(s, y0, y1, m0, m1)
        ae = abs(e)
        acc[I_ITAE] += w * t * ae
        acc[I_IAE] += w * ae
        acc[I_ISE] += w * e * e
        acc[I_ITSE] += w * t * e * e


@_jit
def accumulate(acc, t0, t1, y0, y1, dy0, dy1, r0):
    """Add one Hermite piece of ``wl`` on [t0, t1] to the metric accumulator."""
    H = t1 - t0
    if H <= 0.0:
        return
    m0 = H * dy0
    m1 = H * dy1
    # monotone pieces: split at the cubic's critical points in (0, 1)
    qa = 6 * y0 + 3 * m0 - 6 * y1 + 3 * m1
    qb = -6 * y0 - 4 * m0 + 6 * y1 - 2 * m1
    qc = m0
    monotone = m0 * m1 > 0.0
    if monotone and qa != 0.0:
        sv = -qb / (2 * qa)
        if 0.0 < sv < 1.0 and (qa * sv * sv + qb * sv + qc) * m0 <= 0.0:
            monotone = False
    if monotone:
        # the common case: one monotone piece; nothing to locate unless a level lies between the ends
        e0 = r0 - y0
        e1 = r0 - y1
        band = 0.02 * r0
        quiet = (e0 * e1 > 0.0 and (abs(e0) > band) == (abs(e1) > band)
                 and not (y0 < 0.1 * r0 <= y1) and not (y0 < 0.9 * r0 <= y1))
        if quiet:
            if y1 > acc[I_WMAX]:
                acc[I_WMAX] = y1
                acc[I_TPEAK] = t1
            if abs(e1) > band:
                acc[I_TLAST] = t1
            for i in range(4):
                w = _GL_W[i] * 0.5 * H
                t = t0 + _GL_S[i] * H
                e = r0 - (_GL_B[i, 0] * y0 + _GL_B[i, 1] * m0 + _GL_B[i, 2] * y1 + _GL_B[i, 3] * m1)
                ae = abs(e)
                acc[I_ITAE] += w * t * ae
                acc[I_IAE] += w * ae
                acc[I_ISE] += w * e * e
                acc[I_ITSE] += w * t * e * e
            return
    r1 = 2.0
    r2 = 2.0
    if qa != 0.0:
        disc = qb * qb - 4 * qa * qc
        if disc > 0:
            sq = math.sqrt(disc)
            r1 = (-qb - sq) / (2 * qa)
            r2 = (-qb + sq) / (2 * qa)
            if r1 > r2:
                r1, r2 = r2, r1
    elif qb != 0.0:
        r1 = -qc / qb
    if not (0.0 < r1 < 1.0):
        r1, r2 = r2, 2.0
    if not (0.0 < r1 < 1.0):
        r1 = 2.0
    if not (0.0 < r2 < 1.0):
        r2 = 2.0
    if r1 >= 1.0:
        _piece(acc, t0, H, 0.0, 1.0, y0, y1, m0, m1, r0)
    elif r2 >= 1.0:
        _piece(acc, t0, H, 0.0, r1, y0, y1, m0, m1, r0)
        _piece(acc, t0, H, r1, 1.0, y0, y1, m0, m1, r0)
    else:
        _piece(acc, t0, H, 0.0, r1, y0, y1, m0, m1, r0)
        _piece(acc, t0, H, r1, r2, y0, y1, m0, m1, r0)
        _piece(acc, t0, H, r2, 1.0, y0, y1, m0, m1, r0)


@_jit
def _piece(acc, t0, H, sa, sb, y0, y1, m0, m1, r0):
    """One monotone piece [sa, sb] of the Hermite cubic: extrema, crossings, integrals."""
    band = 0.02 * r0
    ya = _herm(sa, y0, y1, m0, m1)
    yb = _herm(sb, y0, y1, m0, m1)
    if yb > acc[I_WMAX]:
        acc[I_WMAX] = yb
        acc[I_TPEAK] = t0 + sb * H
    thr = 0.1 * r0
    if math.isnan(acc[I_T10]) and ya < thr <= yb:
        acc[I_T10] = t0 + H * _herm_root(sa, sb, thr, y0, y1, m0, m1)
    thr = 0.9 * r0
    if math.isnan(acc[I_T90]) and ya < thr <= yb:
        acc[I_T90] = t0 + H * _herm_root(sa, sb, thr, y0, y1, m0, m1)
    if abs(r0 - yb) > band:
        acc[I_TLAST] = t0 + sb * H
    elif abs(r0 - ya) > band:
        edge = r0 - band if ya < r0 else r0 + band
        acc[I_TLAST] = t0 + H * _herm_root(sa, sb, edge, y0, y1, m0, m1)
    if (r0 - ya) * (r0 - yb) < 0.0:
        sr = _herm_root(sa, sb, r0, y0, y1, m0, m1)
        _integrate(acc, t0, H, sa, sr, y0, y1, m0, m1, r0)
        _integrate(acc, t0, H, sr, sb, y0, y1, m0, m1, r0)
    else:
        _integrate(acc, t0, H, sa, sb, y0, y1, m0, m1, r0)


@_jit
def acc_init(acc):
    acc[:] = 0.0
    acc[I_T10] = np.nan
    acc[I_T90] = np.nan
    acc[I_TLAST] = np.nan
    acc[I_TDIV] = np.nan


# --------------------------------------------------------------------------
# the step machinery


@_jit
def _advance(PX, s, K, z, delta, out):
    """out = exp(M delta h) z: the state by the Taylor rows PX, the inputs by a polynomial shift.

    The series is summed forward and stopped once two terms in a row are below
    1e-17 of the sum (terms shrink like (|lambda| h delta)^k / k!); K caps it.
    """
    for i in range(6):
        out[i] = 0.0
    dk = 1.0
    small = 0
    for k in range(K + 1):
        tmax = 0.0
        omax = 0.0
        for i in range(6):
            v = 0.0
            for j in range(NZ):
                v += PX[s, k, i, j] * z[j]
            v *= dk
            out[i] += v
            tmax = max(tmax, abs(v))
            omax = max(omax, abs(out[i]))
        if tmax <= 1e-17 * omax:
            small += 1
            if small == 2:
                break
        else:
            small = 0
        dk *= delta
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


@_jit
def _poly(coef, K, x):
    v = coef[K]
    for k in range(K - 1, -1, -1):
        v = v * x + coef[k]
    return v


@_jit
def _poly_d(coef, K, x):
    v = K * coef[K]
    for k in range(K - 1, 0, -1):
        v = v * x + k * coef[k]
    return v


@_jit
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


@_jit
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


@_jit
def _deriv(A, B, c, s, x, u0, u1, out):
    """out = dx/dt in mode slot s; x may be the augmented state (first 6 entries used)."""
    n = 6
    for i in range(n):
        acc = c[s, i] + B[s, i, 0] * u0 + B[s, i, 1] * u1
        for j in range(n):
            acc += A[s, i, j] * x[j]
        out[i] = acc


@_jit
def _dot6(row, x):
    acc = 0.0
    for j in range(6):
        acc += row[j] * x[j]
    return acc


@_jit
def _gdot(G, s, gi, x):
    """Row ``G[s, gi]`` times ``x`` without taking a slice (slices cost a refcount)."""
    acc = 0.0
    for j in range(6):
        acc += G[s, gi, j] * x[j]
    return acc


@_jit
def _rdot(R, s, x):
    acc = 0.0
    for j in range(6):
        acc += R[s, j] * x[j]
    return acc


# layout of the augmented state z (see study.discretise): x, the two quintic inputs, 1
NC = 6  # coefficients per delayed signal
IA = 6
IB = 6 + NC
NZ = 6 + 2 * NC + 1
# register columns per grid point: value, slope h*f' (left, right), curvature h^2 f'' (left, right)
RV, RFL, RFR, RSL, RSR = range(5)


@_jit
def _hermite5(d, o, H5, z, zo):
    """Quintic coefficients from Hermite data d[o:o+6] = (f0, F0, S0, f1, F1, S1) into z[zo:zo+6]."""
    for i in range(6):
        v = 0.0
        for jj in range(6):
            v += H5[i, jj] * d[o + jj]
        z[zo + i] = v


@_jit
def _end_slopes(A, B, c, s, x, u0, u1, du0, du1, xd, xdd):
    """x' and x'' at a point where the inputs are (u0, u1) with slopes (du0, du1)."""
    _deriv(A, B, c, s, x, u0, u1, xd)
    for i in range(6):
        v = B[s, i, 0] * du0 + B[s, i, 1] * du1
        for jj in range(6):
            v += A[s, i, jj] * xd[jj]
        xdd[i] = v


@_jit
def _piece_data(data, h, kinks, kp, nb, pdat):
    """Physical Hermite data (f0, f0', f0'', f1, f1', f1'') of a and b on each input piece."""
    # grid ends of the delayed interval, converted from step-scaled to physical units
    for sig in range(2):
        o = sig * NC
        pdat[0, o + 0] = data[o + 0]
        pdat[0, o + 1] = data[o + 1] / h
        pdat[0, o + 2] = data[o + 2] / (h * h)
        pdat[nb, o + 3] = data[o + 3]
        pdat[nb, o + 4] = data[o + 4] / h
        pdat[nb, o + 5] = data[o + 5] / (h * h)
    for q in range(nb):
        kk = kinks[kp + q]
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


@_jit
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


@_jit
def _store_kink(kinks, q, tsw, z, A, B, c, s_old, s_new, Ca, Cb, Dar, Dbr, h, xd, xdd):
    """Values and one-sided slopes and curvatures of a and b at a switch (physical units)."""
    du0 = z[IA + 1] / h
    du1 = z[IB + 1] / h
    kinks[q, 0] = tsw
    kinks[q, 1] = _dot6(Ca, z) + Dar
    kinks[q, 6] = _dot6(Cb, z) + Dbr
    _end_slopes(A, B, c, s_old, z, z[IA], z[IB], du0, du1, xd, xdd)
    kinks[q, 2] = _dot6(Ca, xd)
    kinks[q, 4] = _dot6(Ca, xdd)
    kinks[q, 7] = _dot6(Cb, xd)
    kinks[q, 9] = _dot6(Cb, xdd)
    _end_slopes(A, B, c, s_new, z, z[IA], z[IB], du0, du1, xd, xdd)
    kinks[q, 3] = _dot6(Ca, xd)
    kinks[q, 5] = _dot6(Ca, xdd)
    kinks[q, 8] = _dot6(Cb, xd)
    kinks[q, 10] = _dot6(Cb, xdd)


@_jit
def _hermite_data(reg, j, data, o):
    """Hermite data of the delayed interval [t_j, t_j+1] from a register: right at its start, left at its end."""
    data[o] = reg[j, RV]
    data[o + 1] = reg[j, RFR]
    data[o + 2] = reg[j, RSR]
    data[o + 3] = reg[j + 1, RV]
    data[o + 4] = reg[j + 1, RFL]
    data[o + 5] = reg[j + 1, RSL]


@_jit
def _row_times(row, M):
    """``row @ M[s]`` for every mode slot s: (3, M.shape[2])."""
    out = np.zeros((M.shape[0], M.shape[2]))
    for sl in range(M.shape[0]):
        for jj in range(M.shape[2]):
            v = 0.0
            for i in range(6):
                v += row[i] * M[sl, i, jj]
            out[sl, jj] = v
    return out


@_jit
def run_lane(
    Phi, GamH, aff, A, B, c, PX, K, ng, G, g0, target, reset, GT, Ts_row, Ts0, H5,
    h, m, r0, n_steps, t_end, slot0, bound, cap,
    Ca, Da, Cb, Db, Tc,
    acc, sw_t, sw_mode, record, rec_t, rec_x, rec_mode, rec_Ts, rec_Tm, rec_u,
):
    """Simulate one gain set; fill ``acc`` and the switch log; return (flags, n_switches, n_rec).

    ``rec_*`` receive the trajectory at the grid and at every switch when
    ``record`` is true (their length caps what is kept).
    """
    n = 6
    h2 = h * h
    x = np.zeros(n)
    xn = np.zeros(n)
    xd = np.zeros(n)
    xdd = np.zeros(n)
    xdR = np.zeros(n)
    xddR = np.zeros(n)
    z = np.zeros(NZ)
    z2 = np.zeros(NZ)
    tmp = np.zeros(NZ)
    coef = np.zeros(GT.shape[2])
    data = np.zeros(2 * NC)
    ra = np.zeros((n_steps + 2, 5))
    rb = np.zeros((n_steps + 2, 5))
    # the delayed signals at every switch instant (physical units), so that the step that
    # reads a switch through the delay is split there: (t, a, a'L, a'R, a''L, a''R, b, ...)
    n_kink_cap = 2 * n_steps + 64
    kinks = np.zeros((n_kink_cap, 11))
    n_kinks = 0
    kp = 0  # first kink not yet behind the delayed interval
    bp = np.zeros(cap + 2 * n_kink_cap // n_steps + 8)  # breakpoints of the inputs in this step
    pdat = np.zeros((bp.shape[0] + 1, 12))  # physical Hermite data of each input piece
    acc_init(acc)
    acc[I_WMAX] = 0.0
    acc[I_TPEAK] = 0.0
    flags = 0
    nsw = 0
    nrec = 0
    nsw_cap = sw_t.shape[0]
    nrec_cap = rec_t.shape[0]
    s = slot0
    Dar = Da * r0
    Dbr = Db * r0
    # the lane's rows for the signals' curvatures: a'' = Ca (A x' + B u') in each mode
    CaA = _row_times(Ca, A)
    CbA = _row_times(Cb, A)
    CaB = _row_times(Ca, B)
    CbB = _row_times(Cb, B)
    # variants without a derivative path (pi) have b = 0: skip its half of the work
    has_b = Dbr != 0.0
    for i in range(6):
        if Cb[i] != 0.0:
            has_b = True
    nin = 2 * NC if has_b else NC
    # t = 0+: the error has stepped, the delayed signals are still zero
    _end_slopes(A, B, c, s, x, 0.0, 0.0, 0.0, 0.0, xdR, xddR)
    ra[0, RV] = _dot6(Ca, x) + Dar
    rb[0, RV] = _dot6(Cb, x) + Dbr
    ra[0, RFR] = h * _dot6(Ca, xdR)
    rb[0, RFR] = h * _dot6(Cb, xdR)
    ra[0, RSR] = h2 * _dot6(Ca, xddR)
    rb[0, RSR] = h2 * _dot6(Cb, xddR)
    t_prev = 0.0
    y_prev = x[1]
    dy_prev = xdR[1]
    if record:
        rec_t[0] = 0.0
        rec_x[0, :] = x
        rec_mode[0] = s - 1
        rec_Ts[0] = _rdot(Ts_row, s, x) + Ts0[s]
        rec_Tm[0] = x[5]
        rec_u[0] = ra[0, RV] + rb[0, RV] + Tc * rb[0, RFR] / h
        nrec = 1
    for k in range(n_steps):
        tk = k * h
        dmax = 1.0
        if k == n_steps - 1:
            dmax = (t_end - tk) / h
        j = k - m
        if j >= 0:
            _hermite_data(ra, j, data, 0)
            _hermite_data(rb, j, data, NC)
        else:
            for i in range(2 * NC):
                data[i] = 0.0
        # inputs and their slopes at the step's end (left limits)
        u0e = data[3]
        u1e = data[9]
        du0e = data[4] / h
        du1e = data[10] / h
        # past switches inside the delayed interval (t_j, t_j+1) split this step's inputs
        nb = 0
        if j >= 0:
            tj = j * h
            while kp < n_kinks and kinks[kp, 0] <= tj:
                kp += 1
            q = kp
            while q < n_kinks and kinks[q, 0] < tj + h and nb < bp.shape[0]:
                bp[nb] = (kinks[q, 0] - tj) / h
                nb += 1
                q += 1
        slow = dmax < 1.0 or nb > 0
        if not slow:
            for i in range(n):
                v = aff[s, i]
                for jj in range(n):
                    v += Phi[s, i, jj] * x[jj]
                for jj in range(nin):
                    v += GamH[s, i, jj] * data[jj]
                xn[i] = v
            _deriv(A, B, c, s, xn, u0e, u1e, xd)
            for gi in range(ng[s]):
                ge = _gdot(G, s, gi, xn) + g0[s, gi]
                if ge >= 0.0:
                    slow = True
                    break
                gde = _gdot(G, s, gi, xd)
                gds = _gdot(G, s, gi, xdR)
                if gds > 0.0 and gde < 0.0:  # may have touched the guard and come back
                    gs = _gdot(G, s, gi, x) + g0[s, gi]
                    ha = 6 * gs + 3 * h * gds - 6 * ge + 3 * h * gde
                    hb = -6 * gs - 4 * h * gds + 6 * ge - 2 * h * gde
                    hc = h * gds
                    disc = hb * hb - 4 * ha * hc
                    if disc >= 0.0 and ha != 0.0:
                        sq = math.sqrt(disc)
                        for root in ((-hb - sq) / (2 * ha), (-hb + sq) / (2 * ha)):
                            if 0.0 < root < 1.0:
                                gm = _herm(root, gs, ge, h * gds, h * gde)
                                if gm >= -1e-12 * (abs(gs) + abs(ge)) - 1e-300:
                                    slow = True
                    if slow:
                        break
        if slow:
            # redo the step by Taylor series, locating every switch inside it
            for i in range(n):
                z[i] = x[i]
            z[NZ - 1] = 1.0
            if nb == 0:
                _hermite5(data, 0, H5, z, IA)
                _hermite5(data, NC, H5, z, IB)
            else:
                # physical-unit Hermite data of each piece between the delayed switch instants
                _piece_data(data, h, kinks, kp, nb, pdat)
                _set_piece(pdat, 0, bp[0], H5, h, z, tmp)
            ip = 0
            sigma = 0.0
            nstep_sw = 0
            while True:
                end_piece = bp[ip] if ip < nb else dmax
                if end_piece > dmax:
                    end_piece = dmax
                rem = end_piece - sigma
                best = -1.0
                bgi = -1
                if rem > 0.0:
                    Ks = K[s]
                    for gi in range(ng[s]):
                        cmax = 0.0
                        for kk in range(Ks + 1):
                            v = 0.0
                            for jj in range(NZ):
                                v += GT[s, gi, kk, jj] * z[jj]
                            coef[kk] = v
                            cmax = max(cmax, abs(v))
                        # the guard's effective degree on [0, 1]: drop negligible high terms
                        Ke = Ks
                        while Ke > 3 and abs(coef[Ke]) <= 1e-18 * cmax:
                            Ke -= 1
                        # a guard starts at zero right after a switch: look just past it
                        xr = _first_crossing(coef, Ke, rem, 1e-9 * rem)
                        if xr >= 0.0 and (best < 0.0 or xr < best):
                            best = xr
                            bgi = gi
                if best >= 0.0 and nstep_sw >= cap:
                    # a switch beyond the cap of this step: flag it; it is taken at the next step
                    flags |= CHATTER
                    best = -1.0
                if best < 0.0:
                    if rem > 0.0:
                        _advance(PX, s, K[s], z, rem, z2)
                        for i in range(NZ):
                            z[i] = z2[i]
                    sigma = end_piece
                    if ip < nb and sigma < dmax:
                        ip += 1
                        nxt = bp[ip] if ip < nb else 1.0
                        # a piece of zero length (two switches at one instant) carries nothing
                        if nxt - sigma > 1e-12:
                            _set_piece(pdat, ip, nxt - sigma, H5, h, z, tmp)
                        continue
                    break
                _advance(PX, s, K[s], z, best, z2)
                for i in range(NZ):
                    z[i] = z2[i]
                sigma += best
                tsw = tk + sigma * h
                # close the metric piece at the switch (left slope, old mode)
                _deriv(A, B, c, s, z, z[IA], z[IB], xd)
                accumulate(acc, t_prev, tsw, y_prev, z[1], dy_prev, xd[1], r0)
                ns = target[s, bgi]
                rv = reset[s, bgi]
                if not math.isnan(rv):
                    z[3] = rv
                if n_kinks < n_kink_cap:
                    _store_kink(kinks, n_kinks, tsw, z, A, B, c, s, ns, Ca, Cb, Dar, Dbr, h, xd, xdd)
                    n_kinks += 1
                s = ns
                _deriv(A, B, c, s, z, z[IA], z[IB], xd)
                t_prev = tsw
                y_prev = z[1]
                dy_prev = xd[1]
                if nsw < nsw_cap:
                    sw_t[nsw] = tsw
                    sw_mode[nsw] = s - 1
                nsw += 1
                nstep_sw += 1
                if record and nrec < nrec_cap:
                    rec_t[nrec] = tsw
                    for i in range(n):
                        rec_x[nrec, i] = z[i]
                    rec_mode[nrec] = s - 1
                    rec_Ts[nrec] = _rdot(Ts_row, s, z) + Ts0[s]
                    rec_Tm[nrec] = z[5] + z[IB]
                    aa = _dot6(Ca, z) + Dar
                    bb = _dot6(Cb, z) + Dbr
                    rec_u[nrec] = aa + bb + Tc * _dot6(Cb, xd)
                    nrec += 1
            for i in range(n):
                xn[i] = z[i]
            # the moving quintics' first coefficients: the inputs and slopes at the step's end
            u0e = z[IA]
            u1e = z[IB]
            du0e = z[IA + 1] / h
            du1e = z[IB + 1] / h
        if slow:
            _deriv(A, B, c, s, xn, u0e, u1e, xd)
        # curvatures of the delayed signals at the new grid point, by the lane's rows
        aSL = h2 * (_rdot(CaA, s, xd) + CaB[s, 0] * du0e + CaB[s, 1] * du1e)
        bSL = h2 * (_rdot(CbA, s, xd) + CbB[s, 0] * du0e + CbB[s, 1] * du1e) if has_b else 0.0
        t1 = tk + dmax * h
        accumulate(acc, t_prev, t1, y_prev, xn[1], dy_prev, xd[1], r0)
        for i in range(n):
            x[i] = xn[i]
        jn = k + 1 - m
        # right limits differ where the delayed signals jump (t = Td) or kink (t = 2 Td, ...):
        # the register holds both one-sided values of each grid point
        if jn == 0 or (jn > 0 and (ra[jn, RFL] != ra[jn, RFR] or rb[jn, RFL] != rb[jn, RFR])):
            _end_slopes(A, B, c, s, x, ra[jn, RV], rb[jn, RV], ra[jn, RFR] / h, rb[jn, RFR] / h, xdR, xddR)
            aSR = h2 * _dot6(Ca, xddR)
            bSR = h2 * _dot6(Cb, xddR)
        else:
            for i in range(n):
                xdR[i] = xd[i]
            aSR = aSL
            bSR = bSL
        ra[k + 1, RV] = _dot6(Ca, x) + Dar
        ra[k + 1, RFL] = h * _dot6(Ca, xd)
        ra[k + 1, RFR] = h * _dot6(Ca, xdR)
        ra[k + 1, RSL] = aSL
        ra[k + 1, RSR] = aSR
        if has_b:
            rb[k + 1, RV] = _dot6(Cb, x) + Dbr
            rb[k + 1, RFL] = h * _dot6(Cb, xd)
            rb[k + 1, RFR] = h * _dot6(Cb, xdR)
            rb[k + 1, RSL] = bSL
            rb[k + 1, RSR] = bSR
        t_prev = t1
        y_prev = x[1]
        dy_prev = xdR[1]
        if record and nrec < nrec_cap:
            rec_t[nrec] = t1
            for i in range(n):
                rec_x[nrec, i] = x[i]
            rec_mode[nrec] = s - 1
            rec_Ts[nrec] = _rdot(Ts_row, s, x) + Ts0[s]
            ub = rb[jn, RV] if jn >= 0 else 0.0
            rec_Tm[nrec] = x[5] + ub
            rec_u[nrec] = ra[k + 1, RV] + rb[k + 1, RV] + Tc * rb[k + 1, RFR] / h
            nrec += 1
        elif record:
            flags |= TRUNCATED
        if not (abs(x[0]) <= bound and abs(x[1]) <= bound):
            flags |= DIVERGED
            acc[I_TDIV] = t1
            break
    acc[I_EEND] = r0 - x[1]
    acc[I_TEND] = t_prev
    return flags, nsw, nrec


@_jit
def run_population(
    Phi, GamH, aff, A, B, c, PX, K, ng, G, g0, target, reset, GT, Ts_row, Ts0, H5,
    h, m, r0, n_steps, t_end, slot0, bound, cap,
    Ca, Da, Cb, Db, Tc, acc, flags, nsw,
):
    """Run every row of the controller arrays; no trajectories kept."""
    sw_t = np.zeros(0)
    sw_mode = np.zeros(0, np.int64)
    rt = np.zeros(0)
    rx = np.zeros((0, 6))
    rm = np.zeros(0, np.int64)
    for i in range(Ca.shape[0]):
        f, ns, _ = run_lane(
            Phi, GamH, aff, A, B, c, PX, K, ng, G, g0, target, reset, GT, Ts_row, Ts0, H5,
            h, m, r0, n_steps, t_end, slot0, bound, cap,
            Ca[i], Da[i], Cb[i], Db[i], Tc,
            acc[i], sw_t, sw_mode, False, rt, rx, rm, rt, rt, rt,
        )
        flags[i] = f
        nsw[i] = ns

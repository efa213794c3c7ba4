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
_jit = nb.njit(cache=True, fastmath={"reassoc", "contract"}, nogil=True)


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
def _taylor(Mh, K, z, delta, out, tmp):
    """out = exp(M * delta * h) z by the Horner form of the Taylor series."""
    n = z.shape[0]
    for i in range(n):
        out[i] = z[i]
    for k in range(K, 0, -1):
        c = delta / k
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += Mh[i, j] * out[j]
            tmp[i] = acc
        for i in range(n):
            out[i] = z[i] + c * tmp[i]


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
        if dp > 0.0 and d < 0.0:  # an interior maximum: does it reach zero?
            lo, hi = xp, x
            for _ in range(60):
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
    n = x.shape[0]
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
def run_lane(
    Phi, GamH, aff, A, B, c, Mh, K, ng, G, g0, target, reset, GT, Ts_row, Ts0,
    h, m, r0, n_steps, t_end, slot0, bound, cap,
    Ca, Da, Cb, Db, Tc,
    acc, sw_t, sw_mode, record, rec_t, rec_x, rec_mode, rec_Ts, rec_Tm, rec_u,
):
    """Simulate one gain set; fill ``acc`` and the switch log; return (flags, n_switches, n_rec).

    ``rec_*`` receive the trajectory at the grid and at every switch when
    ``record`` is true (their length caps what is kept).
    """
    n = 6
    x = np.zeros(n)
    xn = np.zeros(n)
    xd = np.zeros(n)
    xdR = np.zeros(n)
    z = np.zeros(15)
    z2 = np.zeros(15)
    tmp = np.zeros(15)
    coef = np.zeros(GT.shape[2])
    data = np.zeros(8)
    ra = np.zeros(n_steps + 2)
    rb = np.zeros(n_steps + 2)
    rdaL = np.zeros(n_steps + 2)
    rdaR = np.zeros(n_steps + 2)
    rdbL = np.zeros(n_steps + 2)
    rdbR = np.zeros(n_steps + 2)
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
    # t = 0+: the error has stepped, the delayed signals are still zero
    _deriv(A, B, c, s, x, 0.0, 0.0, xd)
    ra[0] = _dot6(Ca, x) + Dar
    rb[0] = _dot6(Cb, x) + Dbr
    rdaR[0] = h * _dot6(Ca, xd)
    rdbR[0] = h * _dot6(Cb, xd)
    for i in range(n):
        xdR[i] = xd[i]
    t_prev = 0.0
    y_prev = x[1]
    dy_prev = xd[1]
    if record:
        rec_t[0] = 0.0
        rec_x[0, :] = x
        rec_mode[0] = s - 1
        rec_Ts[0] = _dot6(Ts_row[s], x) + Ts0[s]
        rec_Tm[0] = x[5]
        rec_u[0] = ra[0] + rb[0] + Tc * rdbR[0] / h
        nrec = 1
    for k in range(n_steps):
        tk = k * h
        dmax = 1.0
        if k == n_steps - 1:
            dmax = (t_end - tk) / h
        j = k - m
        if j >= 0:
            data[0] = ra[j]
            data[1] = rdaR[j]
            data[2] = ra[j + 1]
            data[3] = rdaL[j + 1]
            data[4] = rb[j]
            data[5] = rdbR[j]
            data[6] = rb[j + 1]
            data[7] = rdbL[j + 1]
        else:
            for i in range(8):
                data[i] = 0.0
        slow = dmax < 1.0
        if not slow:
            for i in range(n):
                v = aff[s, i]
                for jj in range(n):
                    v += Phi[s, i, jj] * x[jj]
                for jj in range(8):
                    v += GamH[s, i, jj] * data[jj]
                xn[i] = v
            _deriv(A, B, c, s, xn, data[2], data[6], xd)
            for gi in range(ng[s]):
                ge = _dot6(G[s, gi], xn) + g0[s, gi]
                if ge >= 0.0:
                    slow = True
                    break
                gde = _dot6(G[s, gi], xd)
                gds = _dot6(G[s, gi], xdR)
                if gds > 0.0 and gde < 0.0:  # may have touched the guard and come back
                    gs = _dot6(G[s, gi], x) + g0[s, gi]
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
            for sig in range(2):
                f0 = data[4 * sig]
                m0 = data[4 * sig + 1]
                f1 = data[4 * sig + 2]
                m1 = data[4 * sig + 3]
                z[6 + 4 * sig] = f0
                z[7 + 4 * sig] = m0
                z[8 + 4 * sig] = 3 * (f1 - f0) - 2 * m0 - m1
                z[9 + 4 * sig] = 2 * (f0 - f1) + m0 + m1
            z[14] = 1.0
            sigma = 0.0
            nstep_sw = 0
            while True:
                rem = dmax - sigma
                best = -1.0
                bgi = -1
                if nstep_sw < cap and rem > 0.0:
                    Ks = K[s]
                    for gi in range(ng[s]):
                        for kk in range(Ks + 1):
                            v = 0.0
                            for jj in range(15):
                                v += GT[s, gi, kk, jj] * z[jj]
                            coef[kk] = v
                        # a guard starts at zero right after a switch: look just past it
                        xr = _first_crossing(coef, Ks, rem, 1e-9 * rem)
                        if xr >= 0.0 and (best < 0.0 or xr < best):
                            best = xr
                            bgi = gi
                elif nstep_sw >= cap:
                    flags |= CHATTER
                if best < 0.0:
                    _taylor(Mh[s], K[s], z, rem, z2, tmp)
                    for i in range(15):
                        z[i] = z2[i]
                    break
                _taylor(Mh[s], K[s], z, best, z2, tmp)
                for i in range(15):
                    z[i] = z2[i]
                sigma += best
                tsw = tk + sigma * h
                # close the metric piece at the switch (left slope, old mode)
                _deriv(A, B, c, s, z[:6], z[6], z[10], xd)
                accumulate(acc, t_prev, tsw, y_prev, z[1], dy_prev, xd[1], r0)
                ns = target[s, bgi]
                rv = reset[s, bgi]
                if not math.isnan(rv):
                    z[3] = rv
                s = ns
                _deriv(A, B, c, s, z[:6], z[6], z[10], xd)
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
                    rec_Ts[nrec] = _dot6(Ts_row[s], z[:6]) + Ts0[s]
                    rec_Tm[nrec] = z[5] + z[10]
                    aa = _dot6(Ca, z[:6]) + Dar
                    bb = _dot6(Cb, z[:6]) + Dbr
                    rec_u[nrec] = aa + bb + Tc * _dot6(Cb, xd)
                    nrec += 1
            for i in range(n):
                xn[i] = z[i]
            # inputs at the end of the (possibly partial) step: the cubic's value there
            # z[6], z[10]: the moving cubics' values, i.e. the inputs at the step's end
            _deriv(A, B, c, s, xn, z[6], z[10], xd)
        t1 = tk + dmax * h
        # slopes at the new grid point: left (this step's inputs), right (next step's)
        accumulate(acc, t_prev, t1, y_prev, xn[1], dy_prev, xd[1], r0)
        for i in range(n):
            x[i] = xn[i]
        jn = k + 1 - m
        if jn == 0:  # the delayed signals jump at t = Td
            _deriv(A, B, c, s, x, ra[0], rb[0], xdR)
        else:
            for i in range(n):
                xdR[i] = xd[i]
        ra[k + 1] = _dot6(Ca, x) + Dar
        rb[k + 1] = _dot6(Cb, x) + Dbr
        rdaL[k + 1] = h * _dot6(Ca, xd)
        rdbL[k + 1] = h * _dot6(Cb, xd)
        rdaR[k + 1] = h * _dot6(Ca, xdR)
        rdbR[k + 1] = h * _dot6(Cb, xdR)
        t_prev = t1
        y_prev = x[1]
        dy_prev = xdR[1]
        if record and nrec < nrec_cap:
            rec_t[nrec] = t1
            for i in range(n):
                rec_x[nrec, i] = x[i]
            rec_mode[nrec] = s - 1
            rec_Ts[nrec] = _dot6(Ts_row[s], x) + Ts0[s]
            ub = rb[jn] if jn >= 0 else 0.0
            rec_Tm[nrec] = x[5] + ub
            rec_u[nrec] = ra[k + 1] + rb[k + 1] + Tc * rdbR[k + 1] / h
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
    Phi, GamH, aff, A, B, c, Mh, K, ng, G, g0, target, reset, GT, Ts_row, Ts0,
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
            Phi, GamH, aff, A, B, c, Mh, K, ng, G, g0, target, reset, GT, Ts_row, Ts0,
            h, m, r0, n_steps, t_end, slot0, bound, cap,
            Ca[i], Da[i], Cb[i], Db[i], Tc,
            acc[i], sw_t, sw_mode, False, rt, rx, rm, rt, rt, rt,
        )
        flags[i] = f
        nsw[i] = ns

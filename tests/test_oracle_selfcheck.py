"""Self-checks of the independent oracle (tests/oracle.py) against references built here.

References used:
* linear closed loop (backlash none), exact delay: Chebyshev-Lobatto spectral collocation on
  each interval [n Td, (n+1) Td] (method of steps; delayed nodes coincide with the previous
  interval's nodes, so the delay is exact and no interpolation is needed).  Its own
  state-space matrices and its own realisation of the series controller.
* Td = 0: matrix exponential of the closed loop (scipy.linalg.expm).
* hybrid (physical backlash): a separate solve_ivp driver with terminal events
  (different event detection, different history storage).
"""
import math
import os
import sys

import numpy as np
import pytest
from numpy.polynomial import chebyshev as C
from scipy.integrate import solve_ivp
from scipy.linalg import expm, lu_factor, lu_solve

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from oracle import PAPER_GAINS, PAPER_PARAMS, simulate_oracle  # noqa: E402

ALPHA = 0.5 * math.pi / 180.0


# ============================================================ linear references
def _linear_matrices(p, variant, gains, r0):
    """x = [wm, wl, thd, xi, zy, zw]; d = [y(t-Td), w(t-Td)].
    x' = A x + B d + f ;  [y, w] = Cy x + cy  (for t >= 0)."""
    Jm, Jl, bm, bl, k, c, Tc = (p[n] for n in ("Jm", "Jl", "bm", "bl", "k", "b", "Tc"))
    kp, ki, kp1, kd1 = gains
    # controller, written as u = y + kd * dw/dt with e = r0 - wm
    #   row vectors over x, plus constant
    E = np.array([-1.0, 0, 0, 0, 0, 0]); e0 = r0
    XI = np.array([0, 0, 0, 1.0, 0, 0])
    WMv = np.array([1.0, 0, 0, 0, 0, 0])
    if variant == "pi":
        yv, y0 = kp * E + ki * XI, kp * e0
        wv, w0, kd = 0 * E, 0.0, 0.0
    elif variant == "parallel":
        yv, y0 = (kp + kp1) * E + ki * XI, (kp + kp1) * e0
        wv, w0, kd = E, e0, kd1
    elif variant == "feedback":
        yv, y0 = kp * E + ki * XI - kp1 * WMv, kp * e0
        wv, w0, kd = -WMv, 0.0, kd1
    elif variant == "series":
        # (kp1 + kd1 s)(kp + ki/s) = kp1 kp + kd1 ki + kp1 ki / s + kd1 kp s
        yv, y0 = (kp1 * kp + kd1 * ki) * E + kp1 * ki * XI, (kp1 * kp + kd1 * ki) * e0
        wv, w0, kd = E, e0, kd1 * kp
    A = np.zeros((6, 6)); B = np.zeros((6, 2)); f = np.zeros(6)
    # Ts = k thd + c (wm - wl)
    A[0] = [-(bm + c) / Jm, c / Jm, -k / Jm, 0, 1 / Jm, -kd / (Tc * Jm)]
    B[0] = [0, kd / (Tc * Jm)]
    A[1] = [c / Jl, -(c + bl) / Jl, k / Jl, 0, 0, 0]
    A[2] = [1, -1, 0, 0, 0, 0]
    A[3] = [-1, 0, 0, 0, 0, 0]; f[3] = r0
    A[4, 4] = -1 / Tc; B[4, 0] = 1 / Tc
    A[5, 5] = -1 / Tc; B[5, 1] = 1 / Tc
    Cy = np.vstack([yv, wv]); cy = np.array([y0, w0])
    return A, B, f, Cy, cy, kd


def _cheb_D(N):
    x = np.cos(np.pi * np.arange(N + 1) / N)
    cc = np.ones(N + 1); cc[0] = cc[-1] = 2.0
    cc *= (-1.0) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(cc, 1.0 / cc) / (dX + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    return D, x


def spectral_reference(p, variant, gains, horizon, r0=1.0, N=28, with_delayed=False):
    """Returns (t_nodes (n_int, N+1), X (n_int, N+1, 6), x_cheb) ; nodes ordered by x = cos(pi j/N)
    i.e. t descending within an interval (index N = left end)."""
    A, B, f, Cy, cy, kd = _linear_matrices(p, variant, gains, r0)
    Td = p["Td"]
    n_int = int(round(horizon / Td))
    assert abs(n_int * Td - horizon) < 1e-12
    D, x = _cheb_D(N)
    m = 6
    M = np.kron(2.0 / Td * D, np.eye(m)) - np.kron(np.eye(N + 1), A)
    M[N * m:(N + 1) * m, :] = 0.0
    M[N * m:(N + 1) * m, N * m:(N + 1) * m] = np.eye(m)
    lu = lu_factor(M)
    Xs = np.zeros((n_int, N + 1, m)); ts = np.zeros((n_int, N + 1))
    Ds = np.zeros((n_int, N + 1, 2))
    x0 = np.zeros(m)
    d_prev = np.zeros((N + 1, 2))          # history before t = 0 is zero
    for n in range(n_int):
        ta = n * Td
        ts[n] = ta + Td * (1 + x) / 2
        rhs = (d_prev @ B.T + f).reshape(-1)
        rhs[N * m:] = x0
        X = lu_solve(lu, rhs).reshape(N + 1, m)
        Xs[n] = X
        Ds[n] = d_prev
        d_prev = X @ Cy.T + cy             # y, w on this interval (t >= 0: e = r0 - wm)
        x0 = X[0].copy()
    if with_delayed:
        return ts, Xs, x, Ds, kd
    return ts, Xs, x


def _piecewise_metrics(ts, vals, r0, horizon):
    """Metrics of wl given Lobatto samples per interval (exact polynomial interpolants)."""
    n_int, Np1 = vals.shape
    Nd = Np1 - 1
    xg, wg = np.polynomial.legendre.leggauss(40)
    itae = iae = ise = itse = 0.0
    t10 = t90 = None
    vmax, tmax = -np.inf, None
    last_ex = None
    x = np.cos(np.pi * np.arange(Np1) / Nd)
    for n in range(n_int):
        ta = ts[n, -1]; tb = ts[n, 0]; hh = tb - ta
        cw = C.chebfit(x, vals[n], Nd)
        ce = -cw.copy(); ce[0] += r0

        def rts(cc):
            r = C.chebroots(cc)
            r = r[np.abs(r.imag) < 1e-7].real
            return np.sort(r[(r >= -1) & (r <= 1)])

        pts = np.concatenate([[-1.0], rts(ce), [1.0]])
        for a, b in zip(pts[:-1], pts[1:]):
            s = (a + b) / 2 + (b - a) / 2 * xg
            w = wg * (b - a) / 2 * hh / 2
            ev = C.chebval(s, ce); tt = ta + (s + 1) / 2 * hh
            itae += np.sum(w * tt * np.abs(ev)); iae += np.sum(w * np.abs(ev))
            ise += np.sum(w * ev ** 2); itse += np.sum(w * tt * ev ** 2)
        for lev, name in ((0.1 * r0, "t10"), (0.9 * r0, "t90")):
            if (name == "t10" and t10 is None) or (name == "t90" and t90 is None):
                cc = cw.copy(); cc[0] -= lev
                r = rts(cc)
                if len(r):
                    tv = ta + (r[0] + 1) / 2 * hh
                    if name == "t10":
                        t10 = tv
                    else:
                        t90 = tv
        cand = np.concatenate([[-1.0, 1.0], rts(C.chebder(cw))])
        vv = C.chebval(cand, cw)
        i = np.argmax(vv)
        if vv[i] > vmax:
            vmax, tmax = vv[i], ta + (cand[i] + 1) / 2 * hh
        for off in (0.02 * r0, -0.02 * r0):
            cc = ce.copy(); cc[0] -= off
            r = rts(cc)
            if len(r):
                tv = ta + (r[-1] + 1) / 2 * hh
                last_ex = tv if last_ex is None else max(last_ex, tv)
    eT = abs(r0 - vals[-1, 0])
    return dict(itae=itae, iae=iae, ise=ise, itse=itse,
                overshoot_pct=max(0.0, vmax - r0) / r0 * 100, peak_time_s=tmax,
                rise_time_s=t90 - t10, settling_time_s=last_ex if eT <= 0.02 * r0 else None,
                steady_state_error=eT)


def _rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


# ============================================================ tests: linear
SERIES_GAINS = (8.0, 16.0, 1.0, 0.05)   # the paper's gains make the series loop diverge


@pytest.mark.parametrize("variant,horizon", [("pi", 2.4), ("parallel", 1.2),
                                             ("feedback", 1.2), ("series", 1.2)])
def test_linear_vs_spectral(variant, horizon):
    p = PAPER_PARAMS
    gains = SERIES_GAINS if variant == "series" else PAPER_GAINS
    ts, Xs, _, Ds, kd = spectral_reference(p, variant, gains, horizon, with_delayed=True)
    res = simulate_oracle(p, variant, gains, "none", 0.0, horizon=horizon)
    assert res.status == "ok" and len(res.switch_times) == 0
    tt = ts.reshape(-1)
    err_wl = np.max(np.abs(res.wl(tt) - Xs[:, :, 1].reshape(-1)))
    err_wm = np.max(np.abs(res.wm(tt) - Xs[:, :, 0].reshape(-1)))
    assert err_wl < 1e-10, err_wl
    assert err_wm < 1e-10, err_wm
    # transmitted torque (no backlash): k thd + c (wm - wl)
    Ts_ref = p["k"] * Xs[:, :, 2] + p["b"] * (Xs[:, :, 0] - Xs[:, :, 1])
    assert np.max(np.abs(res.Ts(tt) - Ts_ref.reshape(-1))) < 1e-7
    # motor torque Tm = z_y + kd (w(t - Td) - z_w)/Tc, interior collocation nodes only
    Tm_ref = Xs[:, 1:-1, 4] + kd * (Ds[:, 1:-1, 1] - Xs[:, 1:-1, 5]) / p["Tc"]
    Tm_o = res.Tm(ts[:, 1:-1].reshape(-1))
    assert np.max(np.abs(Tm_o - Tm_ref.reshape(-1))) < 1e-7 * max(1.0, np.max(np.abs(Tm_ref)))
    ref = _piecewise_metrics(ts, Xs[:, :, 1], 1.0, horizon)
    m = res.metrics
    for key in ("itae", "iae", "ise", "itse"):
        assert _rel(m[key], ref[key]) < 1e-9, (key, m[key], ref[key])
    for key in ("peak_time_s", "rise_time_s"):
        assert abs(m[key] - ref[key]) < 1e-8, (key, m[key], ref[key])
    assert abs(m["overshoot_pct"] - ref["overshoot_pct"]) < 1e-8
    if ref["settling_time_s"] is None:
        assert m["settling_time_s"] is None
    else:
        assert abs(m["settling_time_s"] - ref["settling_time_s"]) < 1e-8
    # ODE-quadrature states agree with the polynomial quadrature
    assert _rel(res.quad_check["ise"], m["ise"]) < 1e-9
    assert _rel(res.quad_check["itse"], m["itse"]) < 1e-9


def test_series_paper_gains_diverge():
    p = PAPER_PARAMS
    res = simulate_oracle(p, "series", PAPER_GAINS, "none", 0.0, horizon=0.06)
    assert res.diverged and res.metrics["itae"] is None and res.metrics["settled"] is False
    ts, Xs, _ = spectral_reference(p, "series", PAPER_GAINS, 0.06)
    tt = ts.reshape(-1); w = Xs[:, :, 0].reshape(-1)
    sel = tt <= res.t_end
    assert np.max(np.abs(res.wm(tt[sel]) - w[sel]) / (1 + np.abs(w[sel]))) < 1e-10
    assert np.max(np.abs(w)) > 1e3


def test_linear_spectral_reference_converged():
    """The reference itself: N = 28 vs N = 40 collocation points."""
    p = PAPER_PARAMS
    a = spectral_reference(p, "parallel", PAPER_GAINS, 0.6, N=28)[1]
    b = spectral_reference(p, "parallel", PAPER_GAINS, 0.6, N=40)[1]
    assert abs(a[-1, 0, 1] - b[-1, 0, 1]) < 1e-12


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
def test_no_delay_vs_expm(variant):
    p = dict(PAPER_PARAMS, Td=0.0)
    A, B, f, Cy, cy, kd = _linear_matrices(p, variant, PAPER_GAINS, 1.0)
    Acl = A + B @ Cy                       # d = [y, w](t) when Td = 0
    fcl = f + B @ cy
    Aug = np.zeros((7, 7)); Aug[:6, :6] = Acl; Aug[:6, 6] = fcl
    res = simulate_oracle(p, variant, PAPER_GAINS, "none", 0.0, horizon=0.5)
    for t in (0.001, 0.01, 0.1, 0.25, 0.5):
        xt = expm(Aug * t) @ np.r_[np.zeros(6), 1.0]
        assert abs(res.wl(t) - xt[1]) < 1e-10
        assert abs(res.wm(t) - xt[0]) < 1e-10


def test_linear_r0_scaling():
    p = PAPER_PARAMS
    a = simulate_oracle(p, "parallel", PAPER_GAINS, "none", 0.0, horizon=0.6, r0=1.0)
    b = simulate_oracle(p, "parallel", PAPER_GAINS, "none", 0.0, horizon=0.6, r0=2.5)
    for key in ("itae", "iae"):
        assert _rel(b.metrics[key], 2.5 * a.metrics[key]) < 1e-9
    assert _rel(b.metrics["ise"], 6.25 * a.metrics["ise"]) < 1e-9
    assert abs(b.metrics["rise_time_s"] - a.metrics["rise_time_s"]) < 1e-8


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
def test_start_of_response(variant):
    """Nothing moves before Td; at Td+ the torque jumps by kd*r0/Tc (no impulse)."""
    p = PAPER_PARAMS
    kp, ki, kp1, kd1 = PAPER_GAINS
    res = simulate_oracle(p, variant, PAPER_GAINS, "physical", ALPHA, horizon=0.03)
    Td, Tc = p["Td"], p["Tc"]
    tt = np.linspace(0, Td, 50)[:-1]
    assert np.all(res.wl(tt) == 0.0) and np.all(res.wm(tt) == 0.0)
    assert np.all(res.Tm(tt) == 0.0)
    jump = {"pi": 0.0, "parallel": kd1, "feedback": 0.0, "series": kd1 * kp}[variant]
    assert abs(res.Tm(Td + 1e-13) - jump / Tc) < 1e-6
    # before the first switch the gear is in play and transmits nothing
    t_first = res.switch_times[0]
    tp = np.linspace(0, t_first, 200)[:-1]
    assert np.all(res.Ts(tp) == 0.0)
    # lag of the non-derivative part: for t in (Td, 2Td) and pi, Tm = lag of kp + ki (t - Td)
    if variant == "pi":
        s = np.linspace(1e-4, 0.99 * Td, 7)
        exact = kp * (1 - np.exp(-s / Tc)) + ki * (s - Tc * (1 - np.exp(-s / Tc)))
        assert np.max(np.abs(res.Tm(Td + s) - exact)) < 1e-9


# ============================================================ tests: hybrid
def _check_physical_invariants(res, p, alpha):
    t0 = np.r_[0.0, res.switch_times]
    t1 = np.r_[res.switch_times, res.t_end]
    mode_seq = [0] + list(res.modes)
    for a, b, m in zip(t0, t1, mode_seq):
        if b - a < 1e-9:
            continue
        tt = np.linspace(a, b, 60)[1:-1]
        Ts = res.Ts(tt)
        thb = res.theta_b(tt)
        if m == 0:
            assert np.all(Ts == 0.0)
            assert np.all(np.abs(thb) <= alpha * (1 + 1e-9))
            # SPEC's general formula Ts = k (thd - thb) + c (wm - wl - thb') with thb' taken
            # from the trajectory (central difference), not from the oracle's play equation
            dt = 1e-7
            tq = tt[(tt - dt > a) & (tt + dt < b)]
            dthb = (res.theta_b(tq + dt) - res.theta_b(tq - dt)) / (2 * dt)
            Ts_gen = p["k"] * (res.theta_d(tq) - res.theta_b(tq)) + p["b"] * (
                res.wm(tq) - res.wl(tq) - dthb)
            assert np.max(np.abs(Ts_gen), initial=0.0) < 1e-5
        else:
            assert np.max(np.abs(thb - m * alpha)) <= 1e-14 * alpha
            assert np.all(m * Ts >= -1e-9)
            contact = p["k"] * (res.theta_d(tt) - m * alpha) + p["b"] * (res.wm(tt) - res.wl(tt))
            assert np.max(np.abs(Ts - contact)) < 1e-9
    # switch pattern: play <-> contact only
    for prev, nxt in zip(mode_seq[:-1], mode_seq[1:]):
        assert (prev == 0) != (nxt == 0)
    # contact is entered with positive transmitted torque, left with zero torque
    for ts_, m in zip(res.switch_times, res.modes):
        if m != 0:
            assert m * res.Ts(ts_ + 1e-12) > 0
        else:
            assert abs(res.Ts(ts_ - 1e-12)) < 1e-6


def test_physical_invariants_paper_gains():
    p = PAPER_PARAMS
    res = simulate_oracle(p, "pi", PAPER_GAINS, "physical", ALPHA, horizon=1.2)
    assert res.status == "ok"
    assert len(res.switch_times) == 15
    _check_physical_invariants(res, p, ALPHA)
    assert _rel(res.quad_check["ise"], res.metrics["ise"]) < 1e-9


def test_physical_invariants_tiny_play_both_sides():
    """A tiny play makes the gear cross to the other flank on every torque reversal."""
    p = PAPER_PARAMS
    a = 1e-6 * math.pi / 180
    res = simulate_oracle(p, "pi", PAPER_GAINS, "physical", a, horizon=0.8)
    assert -1 in res.modes and 1 in res.modes
    _check_physical_invariants(res, p, a)


def test_short_same_side_excursion_is_found():
    """Near-grazing separation: the gear leaves the +alpha flank for ~7 us and comes back.
    The excursion lies inside one integrator step (guard valid at both step ends), which a
    sign-change test on step ends misses; the polynomial root scan must find it at any
    max_step."""
    p = PAPER_PARAMS
    g = (43.00677299499512, 96.7149, 0.0, 0.0)
    a = 0.25 * math.pi / 180
    r1 = simulate_oracle(p, "pi", g, "physical", a, horizon=0.62, max_step=6e-3)
    r2 = simulate_oracle(p, "pi", g, "physical", a, horizon=0.62, max_step=2e-4)
    for r in (r1, r2):
        assert r.modes == [1, 0, 1, 0]
        assert 1e-6 < r.switch_times[2] - r.switch_times[1] < 2e-5
    assert r1.n_interior_events >= 1
    # separation times are well conditioned; the grazing re-contact time is not (~1e-8 s)
    assert abs(r1.switch_times[1] - r2.switch_times[1]) < 1e-9
    assert abs(r1.switch_times[2] - r2.switch_times[2]) < 1e-7
    assert abs(r1.switch_times[3] - r2.switch_times[3]) < 1e-9
    assert _rel(r1.metrics["itae"], r2.metrics["itae"]) < 1e-11
    _check_physical_invariants(r2, p, a)


def test_deadzone_modes():
    p = PAPER_PARAMS
    res = simulate_oracle(p, "pi", PAPER_GAINS, "deadzone", ALPHA, horizon=0.6)
    for ts_, m in zip(res.switch_times, res.modes):
        assert abs(abs(res.theta_d(ts_)) - ALPHA) < 1e-12
    t0 = np.r_[0.0, res.switch_times]; t1 = np.r_[res.switch_times, res.t_end]
    for a, b, m in zip(t0, t1, [0] + list(res.modes)):
        tt = np.linspace(a, b, 40)[1:-1]
        thd = res.theta_d(tt)
        if m == 0:
            assert np.all(np.abs(thd) <= ALPHA * (1 + 1e-12)) and np.all(res.Ts(tt) == 0)
        else:
            assert np.all(m * thd >= ALPHA * (1 - 1e-12))


@pytest.mark.parametrize("model", ["physical", "deadzone"])
def test_tiny_play_equals_none(model):
    p = PAPER_PARAMS
    H = 1.2
    a = simulate_oracle(p, "pi", PAPER_GAINS, "none", 0.0, horizon=H)
    b = simulate_oracle(p, "pi", PAPER_GAINS, model, 1e-9 * math.pi / 180, horizon=H)
    assert len(b.switch_times) > 0
    assert _rel(b.metrics["itae"], a.metrics["itae"]) < 1e-9


def _solve_ivp_physical_pi(p, gains, alpha, horizon, r0=1.0, rtol=1e-11, atol=1e-13,
                           max_step=5e-5):
    """Second, independent driver: solve_ivp + terminal events, history from OdeSolutions."""
    Jm, Jl, bm, bl, k, c, Td, Tc = (p[n] for n in ("Jm", "Jl", "bm", "bl", "k", "b", "Td", "Tc"))
    kp, ki = gains[0], gains[1]
    segs = []          # (t_start, t_end, OdeSolution)

    def hist_y(tau):
        if tau < 0:
            return 0.0
        for (a, b, sol) in reversed(segs):
            if a - 1e-12 <= tau <= b + 1e-12:
                xx = sol(tau)
                return kp * (r0 - xx[0]) + ki * xx[4]
        raise RuntimeError("history")

    def f(t, x, mode, first):
        wm, wl, thd, thb, xi, zy, q = x
        yd = 0.0 if first else hist_y(t - Td)
        if mode == 0:
            Ts = 0.0; dthb = wm - wl + k / c * (thd - thb)
        else:
            Ts = k * (thd - mode * alpha) + c * (wm - wl); dthb = 0.0
        return [(zy - bm * wm - Ts) / Jm, (Ts - bl * wl) / Jl, wm - wl, dthb, r0 - wm,
                (yd - zy) / Tc, t * abs(r0 - wl)]

    def ev_play_hi(t, x, *a): return x[3] - alpha
    ev_play_hi.terminal = True; ev_play_hi.direction = 1
    def ev_play_lo(t, x, *a): return x[3] + alpha
    ev_play_lo.terminal = True; ev_play_lo.direction = -1
    def ev_contact(t, x, mode, first): return k * (x[2] - mode * alpha) + c * (x[0] - x[1])
    ev_contact.terminal = True

    t, x, mode = 0.0, np.zeros(7), 0
    switches = []
    while t < horizon - 1e-15:
        nb = min((math.floor(t / Td + 1e-9) + 1) * Td, horizon)
        first = t < Td * (1 - 1e-12)
        if mode == 0:
            evs = [ev_play_hi, ev_play_lo]
        else:
            ev_contact.direction = -mode
            evs = [ev_contact]
        sol = solve_ivp(f, (t, nb), x, method="DOP853", rtol=rtol, atol=atol, max_step=max_step,
                        dense_output=True, events=evs, args=(mode, first))
        segs.append((t, sol.t[-1], sol.sol))
        x = sol.y[:, -1].copy()
        t = sol.t[-1]
        if sol.status == 1:
            if mode == 0:
                mode = 1 if sol.t_events[0].size else -1
                x[3] = mode * alpha
            else:
                mode = 0
            switches.append((t, mode))
    return x, switches, segs


@pytest.mark.slow
def test_hybrid_vs_solve_ivp_driver():
    p = PAPER_PARAMS
    H = 0.6
    x, sw, segs = _solve_ivp_physical_pi(p, PAPER_GAINS, ALPHA, H)
    res = simulate_oracle(p, "pi", PAPER_GAINS, "physical", ALPHA, horizon=H)
    assert [m for _, m in sw] == list(res.modes)
    assert np.max(np.abs(np.array([t for t, _ in sw]) - res.switch_times)) < 1e-8
    assert abs(res.wl(H) - x[1]) < 1e-9
    assert _rel(res.metrics["itae"], x[6]) < 1e-8


@pytest.mark.slow
def test_switch_count_stable_under_tolerance():
    p = PAPER_PARAMS
    runs = [simulate_oracle(p, "pi", PAPER_GAINS, "physical", ALPHA, horizon=5.0, **kw)
            for kw in (dict(rtol=1e-10, atol=1e-12), dict(), dict(rtol=1e-13, atol=1e-15,
                                                                  max_step=1e-4))]
    n = [len(r.switch_times) for r in runs]
    assert n[0] == n[1] == n[2] == 15, n
    for r in (runs[0], runs[2]):
        assert r.modes == runs[1].modes
        assert np.max(np.abs(r.switch_times - runs[1].switch_times)) < 1e-8
        for key in ("itae", "iae", "ise", "itse"):
            assert _rel(r.metrics[key], runs[1].metrics[key]) < 1e-9
        for key in ("rise_time_s", "peak_time_s", "settling_time_s"):
            assert abs(r.metrics[key] - runs[1].metrics[key]) < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("model", ["physical", "deadzone"])
def test_tiny_play_equals_none_full_horizon(model):
    p = PAPER_PARAMS
    a = simulate_oracle(p, "pi", PAPER_GAINS, "none", 0.0, horizon=5.0)
    b = simulate_oracle(p, "pi", PAPER_GAINS, model, 1e-9 * math.pi / 180, horizon=5.0)
    assert _rel(b.metrics["itae"], a.metrics["itae"]) < 1e-9


@pytest.mark.slow
def test_linear_full_horizon_vs_spectral():
    p = PAPER_PARAMS
    ts, Xs, _ = spectral_reference(p, "pi", PAPER_GAINS, 4.998)
    res = simulate_oracle(p, "pi", PAPER_GAINS, "none", 0.0, horizon=4.998)
    ref = _piecewise_metrics(ts, Xs[:, :, 1], 1.0, 4.998)
    for key in ("itae", "iae", "ise", "itse"):
        assert _rel(res.metrics[key], ref[key]) < 1e-9
    for key in ("peak_time_s", "rise_time_s", "settling_time_s"):
        assert abs(res.metrics[key] - ref[key]) < 1e-8

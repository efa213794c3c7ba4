"""Independent high-accuracy reference simulator ("oracle") for the backlash study.

Derived from /work/shared/SPEC.md sections 2-7 only (not from the study's engine).

Model
-----
State x = [wm, wl, theta_d, theta_b, xi, z_y, z_w, q_ise, q_itse]

    Jm wm'      = Tm - bm wm - Ts
    Jl wl'      = Ts - bl wl
    theta_d'    = wm - wl
    theta_b'    = wm - wl + (k/c)(theta_d - theta_b)   (physical model, play mode; else 0)
    xi'         = e = r0 - wm                          (PI integrator)
    Tc z_y'     = -z_y + y(t - Td)                      (actuator lag of the non-derivative part)
    Tc z_w'     = -z_w + w(t - Td)                      (actuator lag of the derivative part)
    q_ise'      = e_l^2,  q_itse' = t e_l^2            (cross-check quadratures only)

    u  = y + kd * dw/dt          (y, w linear in the state, see _controller)
    Tm = z_y + kd (w(t - Td) - z_w) / Tc        = G(s) u,  G = exp(-Td s)/(1 + Tc s)

Signals at negative times are zero (rest, r = 0); for t >= 0, r = r0.

Numerics
--------
* scipy's DOP853 (the same Runge-Kutta class solve_ivp(method="DOP853") uses), driven step by
  step so that every accepted step's dense output is kept.  DOP853's dense output is a
  polynomial of degree 7 in time on each step; it is converted exactly (8 Chebyshev nodes)
  to a Chebyshev series per step and per state.
* Transport delay exact by the method of steps: delayed signals y(t-Td), w(t-Td) are
  evaluated from the stored Chebyshev series of past steps (never a Pade approximant).
  Every integration segment is at most Td long, so the history needed is always complete.
* Integration is broken at t = k Td (all k), at every mode switch, and at t_switch + j Td
  (j = 1..4), so the right-hand side is smooth inside every segment.
* Mode switches: all guards are linear in the state, so on each accepted step each guard is
  an exact degree-7 polynomial; its real roots are found from the Chebyshev colleague matrix
  (plus Newton polish).  Thus an excursion that leaves and re-enters a boundary inside one
  step is not missed (the trap of sign-change-only event detection).  After a restart the
  guard starts at zero; roots within 1e-12 s of the restart are ignored and only crossings
  from the valid to the invalid side (g' < 0) count; a fallback catches a guard that ends a
  step invalid without a detected crossing.  The state is set exactly on the boundary at
  every restart.
* Metrics from the per-step polynomials: integrals by 8-point Gauss-Legendre on sub-intervals
  split at the exact zeros of e_l (exact for these polynomial degrees), crossing times and
  the maximum of wl from polynomial roots.
"""
from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import chebyshev as npcheb
from scipy.integrate import DOP853

__all__ = ["OracleResult", "simulate_oracle", "PAPER_PARAMS", "PAPER_GAINS"]

PAPER_PARAMS = dict(Jm=0.4, Jl=5.6, bm=0.1, bl=1.0, k=3300.0, b=1.0, Td=0.006, Tc=0.004)
PAPER_GAINS = (48.1875, 96.7149, 5.9591, 0.5060)

WM, WL, THD, THB, XI, ZY, ZW, QISE, QITSE = range(9)
NS = 9

# ---------------------------------------------------------------- Chebyshev helpers
_N = 8  # DOP853 dense output: degree 7 polynomial per step
_jj = np.arange(_N)
_THETA = np.pi * (_jj + 0.5) / _N
_S_NODES = np.cos(_THETA)                      # Chebyshev points (1st kind) on [-1, 1]
_X_NODES = 0.5 * (_S_NODES + 1.0)               # same on [0, 1]
_CMAT = (2.0 / _N) * np.cos(np.outer(_jj, _THETA))
_CMAT[0] *= 0.5                                 # coef = values @ _CMAT.T
_CMAT_T = _CMAT.T.copy()
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)   # exact up to degree 15


def _clenshaw_vec(c, s):
    """Evaluate Chebyshev series with coefficient rows c (m, 8) at s (m,)."""
    b1 = np.zeros_like(s)
    b2 = np.zeros_like(s)
    s2 = 2.0 * s
    for kk in range(c.shape[1] - 1, 0, -1):
        b1, b2 = c[:, kk] + s2 * b1 - b2, b1
    return c[:, 0] + s * b1 - b2


def _cheb_real_roots(c, lo, hi):
    """Real roots of Chebyshev series c in [lo, hi] (subset of [-1, 1]), polished, sorted."""
    c = np.asarray(c, dtype=float)
    scale = np.max(np.abs(c))
    if scale == 0.0:
        return []
    n = len(c)
    while n > 1 and abs(c[n - 1]) <= 1e-15 * scale:
        n -= 1
    c = c[:n]
    if n < 2:
        return []
    if n == 2:
        r = np.array([-c[0] / c[1]])
    else:
        r = npcheb.chebroots(c)
    dc = npcheb.chebder(c)
    out = []
    for z in np.atleast_1d(r):
        if abs(z.imag) > 1e-5 or not np.isfinite(z.real):
            continue
        x = z.real
        if x < lo - 1e-6 or x > hi + 1e-6:
            continue
        for _ in range(5):  # Newton polish on the exact polynomial
            d = npcheb.chebval(x, dc)
            if d == 0.0:
                break
            step = npcheb.chebval(x, c) / d
            x -= step
            if abs(step) < 1e-16:
                break
        # discard near-real complex roots that are not roots (near-tangency, no crossing)
        if lo <= x <= hi and abs(npcheb.chebval(x, c)) <= 1e-10 * scale:
            out.append(x)
    out.sort()
    return out


# ---------------------------------------------------------------- result
@dataclass(frozen=True)
class OracleResult:
    metrics: dict
    switch_times: np.ndarray
    modes: list
    diverged: bool
    status: str = "ok"                 # ok | diverged | switch_cap
    t_end: float = 0.0
    n_steps: int = 0
    nfev: int = 0
    quad_check: dict = field(default_factory=dict)   # ODE-quadrature ise/itse (cross-check)
    n_interior_events: int = 0         # switches found inside a step whose ends are both valid
    _store: dict = field(default_factory=dict, repr=False)

    # -- dense evaluation -------------------------------------------------------
    def _locate(self, t):
        st = self._store
        t = np.atleast_1d(np.asarray(t, dtype=float))
        idx = np.searchsorted(st["t0"], t, side="right") - 1
        idx = np.clip(idx, 0, len(st["t0"]) - 1)
        s = 2.0 * (t - st["t0"][idx]) / st["h"][idx] - 1.0
        return idx, s

    def _state(self, comp, t):
        idx, s = self._locate(t)
        return _clenshaw_vec(self._store["coef"][idx, comp, :], s)

    def _eval_rows(self, key, t):
        idx, s = self._locate(t)
        return _clenshaw_vec(self._store[key][idx], s)

    def _out(self, vals, t):
        return vals if np.ndim(t) else vals[0]

    def wl(self, t):
        return self._out(self._state(WL, t), t)

    def wm(self, t):
        return self._out(self._state(WM, t), t)

    def theta_d(self, t):
        return self._out(self._state(THD, t), t)

    def theta_b(self, t):
        return self._out(self._state(THB, t), t)

    def Ts(self, t):
        return self._out(self._eval_rows("ts_coef", t), t)

    def mode_at(self, t):
        idx, _ = self._locate(t)
        m = self._store["mode"][idx]
        return m if np.ndim(t) else int(m[0])

    def Tm(self, t):
        st = self._store
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        zy = self._state(ZY, tt)
        if st["kd"] == 0.0:
            return self._out(zy, t)
        zw = self._state(ZW, tt)
        tau = tt - st["Td"]
        wd = np.zeros_like(tt)
        pos = tau >= 0.0
        if np.any(pos):
            wd[pos] = self._eval_rows("w_coef", tau[pos])
        return self._out(zy + st["kd"] * (wd - zw) / st["Tc"], t)


# ---------------------------------------------------------------- controller
def _controller(variant, gains, r0):
    """Return (ay, cy, aw, cw, kd): y = ay.x + cy, w = aw.x + cw for t >= 0, u = y + kd w'."""
    kp, ki, kp1, kd1 = (float(g) for g in gains)
    # e = r0 - wm ; basis: e -> (-1 on WM, +r0 const)
    ay = np.zeros(NS)
    aw = np.zeros(NS)

    def add_e(a, coef):
        a[WM] -= coef
        return coef * r0

    if variant == "pi":
        cy = add_e(ay, kp); ay[XI] += ki
        cw, kd = 0.0, 0.0
    elif variant == "parallel":
        cy = add_e(ay, kp + kp1); ay[XI] += ki
        cw = add_e(aw, 1.0); kd = kd1
    elif variant == "feedback":
        cy = add_e(ay, kp); ay[XI] += ki; ay[WM] -= kp1
        aw[WM] = 1.0; cw = 0.0; kd = -kd1
    elif variant == "series":
        # u = (kp1 + kd1 s) v,  v = kp e + ki xi  ->  y = kp1 v, w = v, kd = kd1
        cw = add_e(aw, kp); aw[XI] += ki
        ay = kp1 * aw; cy = kp1 * cw
        kd = kd1
    else:
        raise ValueError(f"unknown variant {variant!r}")
    return ay, float(cy), aw, float(cw), float(kd)


# ---------------------------------------------------------------- main entry
def simulate_oracle(params: dict, variant: str, gains: tuple, backlash_model: str,
                    alpha: float, horizon: float = 5.0, r0: float = 1.0,
                    rtol: float = 1e-12, atol: float = 1e-14, max_step: float = 2e-4,
                    max_switches: int = 5000, kink_delays: int = 4, load_nm: float = 0.0,
                    load_time: float = 0.0) -> OracleResult:
    Jm = float(params["Jm"]); Jl = float(params["Jl"]); bm = float(params["bm"])
    bl = float(params["bl"]); k = float(params["k"]); c = float(params["b"])
    Td = float(params["Td"]); Tc = float(params["Tc"])
    alpha = float(alpha); T = float(horizon); r0 = float(r0)
    if not (Tc > 0):
        raise ValueError("Tc must be > 0")
    if Td < 0 or T <= 0 or r0 <= 0:
        raise ValueError("need Td >= 0, horizon > 0, r0 > 0")
    if backlash_model not in ("none", "deadzone", "physical"):
        raise ValueError(f"unknown backlash model {backlash_model!r}")
    if alpha < 0:
        raise ValueError("alpha must be >= 0")
    if backlash_model != "none" and alpha == 0.0:
        backlash_model = "none"           # zero play: identical to the rigid-contact model
    if backlash_model == "physical" and not (c > 0):
        raise ValueError("physical backlash needs shaft damping b > 0")
    if Td > 0:
        max_step = min(max_step, Td)

    ay, cy, aw, cw, kd = _controller(variant, gains, r0)
    ayl = [float(v) for v in ay]
    awl = [float(v) for v in aw]
    use_w = kd != 0.0
    kc = k / c if c > 0 else 0.0
    bound = 1e3 * r0

    # ---- mode description: Ts functional (a, const), theta_b moving?, guards
    # guards: list of (a (NS,), const, target_mode); valid while a.x + const >= 0
    def unit(i, v=1.0):
        a = np.zeros(NS); a[i] = v; return a

    def ts_contact(var, off):       # k*(var - off) + c*(wm - wl)
        a = np.zeros(NS); a[var] = k; a[WM] += c; a[WL] -= c
        return a, -k * off

    zero_ts = (np.zeros(NS), 0.0)
    if backlash_model == "none":
        modes_def = {0: dict(ts=ts_contact(THD, 0.0), play=False, guards=[])}
        mode0 = 0
    elif backlash_model == "deadzone":
        modes_def = {
            0: dict(ts=zero_ts, play=False,
                    guards=[(unit(THD, -1.0), alpha, +1), (unit(THD, 1.0), alpha, -1)]),
            +1: dict(ts=ts_contact(THD, alpha), play=False, guards=[(unit(THD, 1.0), -alpha, 0)]),
            -1: dict(ts=ts_contact(THD, -alpha), play=False, guards=[(unit(THD, -1.0), -alpha, 0)]),
        }
        mode0 = 0
    else:
        tp = ts_contact(THD, alpha)
        tn = ts_contact(THD, -alpha)
        modes_def = {
            0: dict(ts=zero_ts, play=True,
                    guards=[(unit(THB, -1.0), alpha, +1), (unit(THB, 1.0), alpha, -1)]),
            +1: dict(ts=tp, play=False, guards=[(tp[0], tp[1], 0)]),
            -1: dict(ts=tn, play=False, guards=[(-tn[0], -tn[1], 0)]),
        }
        mode0 = 0

    # ---- history storage (per accepted step)
    st_t0, st_h, st_coef, st_mode = [], [], [], []
    hist_t0 = []          # python list for bisect
    hist_y = []           # tuples of 8 floats (Chebyshev coefs of y)
    hist_w = []
    hist_h = []

    def delayed(tau):
        i = bisect.bisect_right(hist_t0, tau) - 1
        if i < 0:
            i = 0
        s = 2.0 * (tau - hist_t0[i]) / hist_h[i] - 1.0
        s2 = 2.0 * s
        cyv = hist_y[i]
        b1 = b2 = 0.0
        for kk in (7, 6, 5, 4, 3, 2, 1):
            b1, b2 = cyv[kk] + s2 * b1 - b2, b1
        yv = cyv[0] + s * b1 - b2
        if not use_w:
            return yv, 0.0
        cwv = hist_w[i]
        b1 = b2 = 0.0
        for kk in (7, 6, 5, 4, 3, 2, 1):
            b1, b2 = cwv[kk] + s2 * b1 - b2, b1
        return yv, cwv[0] + s * b1 - b2

    def make_rhs(mode, active, Tl):
        ts_a, ts_c = modes_def[mode]["ts"]
        tsl = [float(v) for v in ts_a]
        ts_wm, ts_wl, ts_thd = tsl[WM], tsl[WL], tsl[THD]
        play = modes_def[mode]["play"]

        def rhs(t, x):
            wm, wl, thd, thb, xi, zy, zw, _q1, _q2 = x.tolist()
            if Td == 0.0:
                yd = ayl[WM] * wm + ayl[XI] * xi + cy
                wd = awl[WM] * wm + awl[XI] * xi + cw
            elif active:
                yd, wd = delayed(t - Td)
            else:
                yd = wd = 0.0
            Ts = ts_wm * wm + ts_wl * wl + ts_thd * thd + ts_c
            if use_w:
                Tm = zy + kd * (wd - zw) / Tc
                dzw = (wd - zw) / Tc
            else:
                Tm = zy
                dzw = 0.0
            el = r0 - wl
            return np.array([
                (Tm - bm * wm - Ts) / Jm,
                (Ts - bl * wl - Tl) / Jl,
                wm - wl,
                (wm - wl + kc * (thd - thb)) if play else 0.0,
                r0 - wm,
                (yd - zy) / Tc,
                dzw,
                el * el,
                t * el * el,
            ])
        return rhs

    # ---- breakpoints
    bps = []
    if Td > 0:
        nk = int(math.floor(T / Td + 1e-9))
        bps = [j * Td for j in range(1, nk + 1) if j * Td < T]
    if load_nm != 0.0:
        # the load step and its echoes through the delay (the state's slope kinks there)
        bps += [load_time + j * Td for j in range(kink_delays + 1) if 0 < load_time + j * Td < T]
    bps.append(T)
    heapq.heapify(bps)
    BP_MERGE = 1e-12

    t = 0.0
    x = np.zeros(NS)
    mode = mode0
    switch_times, switch_modes = [], []
    status = "ok"
    h_prev = None
    nfev_total = 0
    n_interior = 0
    restart = False        # True right after a mode switch
    MIN_DT = 1e-12         # ignore guard roots closer than this to a restart

    while t < T:
        while bps and bps[0] <= t + BP_MERGE:
            heapq.heappop(bps)
        t_bound = bps[0] if bps else T
        if t_bound > T:
            t_bound = T
        active = Td > 0 and t >= Td * (1 - 1e-12)
        loaded = load_nm != 0.0 and t >= load_time - BP_MERGE
        rhs = make_rhs(mode, active, load_nm if loaded else 0.0)
        guards = [(np.asarray(a, float), float(cst), tgt) for (a, cst, tgt) in modes_def[mode]["guards"]]
        ts_a, ts_c = modes_def[mode]["ts"]
        fs = None
        if h_prev is not None:
            fs = min(h_prev, max_step, t_bound - t)
        solver = DOP853(rhs, t, x, t_bound, max_step=max_step, rtol=rtol, atol=atol,
                        first_step=fs)
        first = True
        event = None
        while solver.status == "running":
            msg = solver.step()
            if solver.status == "failed":
                raise RuntimeError(f"DOP853 failed at t={solver.t}: {msg}")
            t_old, t_new = solver.t_old, solver.t
            h = t_new - t_old
            dense = solver.dense_output()
            vals = dense(t_old + _X_NODES * h)          # (NS, 8)
            coef = vals @ _CMAT_T                       # (NS, 8) Chebyshev coefs on [-1,1]
            # ---- guard scan
            if guards:
                s_lo = -1.0
                if first and restart:
                    s_lo = -1.0 + 2.0 * MIN_DT / h
                best = None
                for (ga, gc, tgt) in guards:
                    gco = ga @ coef
                    gco[0] += gc
                    if s_lo < 1.0:
                        if gco[0] - np.sum(np.abs(gco[1:])) > 0.0:
                            continue          # guard positive on the whole step
                        roots = _cheb_real_roots(gco, s_lo, 1.0)
                        dg = npcheb.chebder(gco)
                        hit = None
                        for r in roots:
                            if npcheb.chebval(r, dg) < 0.0:
                                hit = r
                                break
                        if hit is None and npcheb.chebval(1.0, gco) < 0.0:
                            # ended invalid without a detected crossing: earliest root or start
                            hit = roots[0] if roots else s_lo
                    else:
                        hit = None
                    if hit is not None and (best is None or hit < best[0]):
                        best = (hit, tgt, s_lo < 1.0 and npcheb.chebval(1.0, gco) >= 0.0)
                if best is not None:
                    event = (t_old + 0.5 * (best[0] + 1.0) * h, best[1])
                    if best[2]:
                        n_interior += 1   # guard valid at both ends of the step: a
                                          # sign-change test on step ends would miss it
            first = False
            # ---- store step
            st_t0.append(t_old); st_h.append(h); st_coef.append(coef); st_mode.append(mode)
            hist_t0.append(t_old); hist_h.append(h)
            ycoef = ay @ coef; ycoef[0] += cy
            hist_y.append(tuple(float(v) for v in ycoef))
            if use_w:
                wcoef = aw @ coef; wcoef[0] += cw
                hist_w.append(tuple(float(v) for v in wcoef))
            if event is not None:
                break
            h_prev = h
            # ---- divergence
            if abs(solver.y[WM]) > bound or abs(solver.y[WL]) > bound:
                status = "diverged"
                break
        nfev_total += solver.nfev
        if status == "diverged":
            t = solver.t
            break
        if event is not None:
            te, tgt = event
            xe = dense(te)
            # project exactly on the boundary of the new mode
            if backlash_model == "physical":
                if tgt != 0:
                    xe[THB] = tgt * alpha
                else:
                    sgn = mode
                    xe[THB] = sgn * alpha
                    xe[THD] = sgn * alpha - c * (xe[WM] - xe[WL]) / k   # Ts exactly 0
            elif backlash_model == "deadzone":
                side = tgt if tgt != 0 else mode
                xe[THD] = side * alpha
            t, x, mode = te, xe, tgt
            switch_times.append(te); switch_modes.append(int(tgt))
            if Td > 0:
                for j in range(1, kink_delays + 1):
                    tb = te + j * Td
                    if tb < T:
                        heapq.heappush(bps, tb)
            restart = True
            if h_prev is None:
                h_prev = max_step
            if len(switch_times) >= max_switches:
                status = "switch_cap"
                break
        else:
            t = solver.t
            x = solver.y.copy()
            restart = False

    diverged = status == "diverged"
    store = dict(t0=np.asarray(st_t0), h=np.asarray(st_h), coef=np.asarray(st_coef),
                 mode=np.asarray(st_mode, dtype=int), Td=Td, Tc=Tc, kd=kd)
    # per-step Ts, y, w coefficient rows
    coefs = store["coef"]
    ts_rows = np.zeros((len(st_t0), _N))
    for m, md in modes_def.items():
        sel = store["mode"] == m
        if np.any(sel):
            a, cst = md["ts"]
            ts_rows[sel] = np.einsum("i,nik->nk", np.asarray(a, float), coefs[sel])
            ts_rows[sel, 0] += cst
    store["ts_coef"] = ts_rows
    store["w_coef"] = np.asarray(hist_w) if use_w else np.zeros((len(st_t0), _N))
    store["y_coef"] = np.asarray(hist_y)
    # valid end of each step
    ends = np.empty(len(st_t0))
    ends[:-1] = store["t0"][1:]
    ends[-1] = t
    store["t1"] = ends

    if status == "ok":
        metrics = _metrics(store, r0, T)
        quad = dict(ise=float(x[QISE]), itse=float(x[QITSE]))
    else:
        metrics = {kk: None for kk in ("itae", "iae", "ise", "itse", "overshoot_pct",
                                       "rise_time_s", "settling_time_s", "steady_state_error",
                                       "peak_time_s")}
        metrics["settled"] = False
        quad = {}
    return OracleResult(metrics=metrics, switch_times=np.asarray(switch_times),
                        modes=switch_modes, diverged=diverged, status=status, t_end=float(t),
                        n_steps=len(st_t0), nfev=int(nfev_total), quad_check=quad,
                        n_interior_events=n_interior,
                        _store=store)


# ---------------------------------------------------------------- metrics
def _step_ranges(store):
    t0, h, t1 = store["t0"], store["h"], store["t1"]
    sb = np.minimum(2.0 * (t1 - t0) / h - 1.0, 1.0)
    return t0, h, sb


def _first_crossing(store, level):
    """First time wl >= level (wl(0) = 0 < level)."""
    t0, h, sb = _step_ranges(store)
    c = store["coef"][:, WL, :].copy()
    c[:, 0] -= level
    ub = c[:, 0] + np.sum(np.abs(c[:, 1:]), axis=1)
    for i in np.nonzero(ub >= 0.0)[0]:
        if npcheb.chebval(-1.0, c[i]) >= 0.0:
            return float(t0[i])
        roots = _cheb_real_roots(c[i], -1.0, sb[i])
        for r in roots:
            return float(t0[i] + 0.5 * (r + 1.0) * h[i])
        if npcheb.chebval(sb[i], c[i]) >= 0.0:
            return float(t0[i] + 0.5 * (sb[i] + 1.0) * h[i])
    return None


def _max_wl(store):
    t0, h, sb = _step_ranges(store)
    c = store["coef"][:, WL, :]
    v_end = _clenshaw_vec(c, sb)
    v_start = c @ ((-1.0) ** np.arange(_N))
    i0 = int(np.argmax(v_start))
    i1 = int(np.argmax(v_end))
    if v_start[i0] >= v_end[i1]:
        best_v, best_t = float(v_start[i0]), float(t0[i0])
    else:
        best_v, best_t = float(v_end[i1]), float(t0[i1] + 0.5 * (sb[i1] + 1.0) * h[i1])
    ub = c[:, 0] + np.sum(np.abs(c[:, 1:]), axis=1)
    for i in np.nonzero(ub >= best_v)[0]:
        for r in _cheb_real_roots(npcheb.chebder(c[i]), -1.0, sb[i]):
            v = float(npcheb.chebval(r, c[i]))
            if v > best_v:
                best_v, best_t = v, float(t0[i] + 0.5 * (r + 1.0) * h[i])
    return best_v, best_t


def _last_exceed(store, r0, tol):
    """Last time |e_l| = tol (given |e_l(T)| <= tol)."""
    t0, h, sb = _step_ranges(store)
    e = -store["coef"][:, WL, :].copy()
    e[:, 0] += r0
    ub = np.abs(e[:, 0]) + np.sum(np.abs(e[:, 1:]), axis=1)
    for i in np.nonzero(ub >= tol)[0][::-1]:
        best = None
        for off in (tol, -tol):
            ci = e[i].copy(); ci[0] -= off
            rts = _cheb_real_roots(ci, -1.0, sb[i])
            if rts:
                r = rts[-1]
                if best is None or r > best:
                    best = r
        if best is not None:
            return float(t0[i] + 0.5 * (best + 1.0) * h[i])
    return 0.0


def _integrals(store, r0):
    t0, h, sb = _step_ranges(store)
    e = -store["coef"][:, WL, :].copy()
    e[:, 0] += r0
    n = len(t0)
    sa = -np.ones(n)
    ub = np.abs(e[:, 0]) - np.sum(np.abs(e[:, 1:]), axis=1)   # >0: no sign change
    tot = np.zeros(4)   # itae, iae, ise, itse

    def accumulate(idx, a, b, sign):
        # Gauss-Legendre on [a, b] (s variable) for steps idx
        mid = 0.5 * (a + b); half = 0.5 * (b - a)
        res = np.zeros(4)
        for xg, wg in zip(_GL_X, _GL_W):
            s = mid + half * xg
            ev = _clenshaw_vec(e[idx], s)
            tt = t0[idx] + 0.5 * (s + 1.0) * h[idx]
            jac = half * 0.5 * h[idx] * wg
            ae = ev * sign if sign is not None else np.abs(ev)
            res += np.array([np.sum(jac * tt * ae), np.sum(jac * ae),
                             np.sum(jac * ev * ev), np.sum(jac * tt * ev * ev)])
        return res

    simple = np.nonzero(ub > 0)[0]
    if len(simple):
        sg = np.sign(e[simple, 0])
        tot += accumulate(simple, sa[simple], sb[simple], sg)
    for i in np.nonzero(ub <= 0)[0]:
        roots = _cheb_real_roots(e[i], -1.0, sb[i])
        pts = [-1.0] + [r for r in roots if -1.0 < r < sb[i]] + [sb[i]]
        for a, b in zip(pts[:-1], pts[1:]):
            if b <= a:
                continue
            m = 0.5 * (a + b)
            sgn = np.sign(npcheb.chebval(m, e[i]))
            tot += accumulate(np.array([i]), np.array([a]), np.array([b]), np.array([sgn]))
    return tot


def _metrics(store, r0, T):
    itae, iae, ise, itse = (float(v) for v in _integrals(store, r0))
    t0, h, sb = _step_ranges(store)
    wl_T = float(npcheb.chebval(sb[-1], store["coef"][-1, WL, :]))
    eT = abs(r0 - wl_T)
    t10 = _first_crossing(store, 0.1 * r0)
    t90 = _first_crossing(store, 0.9 * r0)
    rise = (t90 - t10) if (t10 is not None and t90 is not None) else None
    vmax, tmax = _max_wl(store)
    overshoot = max(0.0, vmax - r0) / r0 * 100.0
    tol = 0.02 * r0
    if eT > tol:
        settling = None
    else:
        settling = _last_exceed(store, r0, tol)
    return dict(itae=itae, iae=iae, ise=ise, itse=itse, overshoot_pct=overshoot,
                rise_time_s=rise, settling_time_s=settling, steady_state_error=eT,
                peak_time_s=tmax, settled=settling is not None)

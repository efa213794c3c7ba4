"""Cross-check engine: CasADi's own integrator with zero-crossing events, delay by Pade.

``engine="casadi"`` simulates the loop of :func:`study.plant.symbolic_loop` by an
independent route, to cross-check the exact engine:

* the dynamics, guards and delayed signals come only from the symbolic model;
  plant parameters, gains, ``r0`` and a call's start time are the integrator's
  parameters, so one built integrator serves every gain set and plant;
* the delay of ``U = (a, b)`` is a balanced Pade realisation of order
  ``pade_order`` (the one modelling difference from the exact engine);
* ``casadi.integrator(..., "erk")`` (adaptive RK 5(4)) with the mode switches as
  CasADi events: an indicator ``eps - g(x)`` per guard of the active mode, and a
  ``transition`` that sets the mode, resets ``theta_b`` and records the event in
  "memo" states; an output interval holding several switches is integrated
  again on a finer grid; divergence is an event that freezes the state;
* the metrics come from :func:`study.accumulator.accumulate_cubic` on the cubic
  Hermite curve of ``wl`` through every output time and switch (values and
  slopes; the exact engine adds the curvatures, a quintic piece).

CasADi 3.8.2's event support, as measured (the first points are pinned by toy
problems in ``tests/test_casadi_engine.py``): events fire only on a positive to
non-positive crossing (hence ``eps - g``, ``_EPS_GUARD``); ``max_events``
defaults to 20 a call (set here from the chatter cap); ``cvodes`` fails with
events and ``idas``, ``rk``, ``collocation`` ignore them; an excursion that
crosses and returns within one integrator step is missed, so the active guards
are checked at every output time (``max_guard_violation``, a warning above
1e-9). Accuracy (pi, Table 3's gains, 5 s): ITAE within about 2e-11 of the
solve_ivp oracle for every backlash model; Pade(5) of the 6 ms delay moves ITAE
by about 1e-12. With a derivative path the Pade feedthrough passes ``b`` straight
to ``Tm``: the series variant diverges at 2 ms against 16.5 ms with the exact
delay. Cost: about 40 us an integrator step, a quarter of a second a 5 s
simulation: a cross-check, not an optimiser's engine.
"""

from __future__ import annotations

import contextlib
import io
import math
import sys
import time
import warnings
from dataclasses import dataclass
from functools import cache, lru_cache

import casadi as ca
import control as ct
import numpy as np
import scipy.linalg as sla

from . import accumulator as ac
from .engine import Trace
from .errors import StudyError, ToolError
from .plant import N_STATES, PARAM_NAMES, param_vector, symbolic_loop

__all__ = ["CasadiEngine", "simulate_casadi", "pade_realisation", "PLUGIN"]

PLUGIN = "erk"
_CHUNK = 1000  # output intervals per integrator call
_SUB = 32  # sub-grid points when an output interval holds several switches
_MAX_DEPTH = 4
_NP = len(PARAM_NAMES)
# parameter vector of the integrator: plant (PARAM_NAMES), gains, r0, start time of the call, bound
_I_GAINS = slice(_NP, _NP + 4)
_I_R0 = _NP + 4
_I_T0 = _NP + 5
_I_BOUND = _NP + 6  # divergence bound on |wm|, |wl| (rad/s)
_NPAR = _NP + 7
# the indicators are eps - g: right after a switch the new mode's guards sit at g = 0, and an
# indicator starting at exactly 0 never fires in CasADi 3.8.2; the offset (switch time bias
# eps / |dg/dt|, about 1e-14 s here) lets a graze that leaves again at once be seen
_EPS_GUARD = 1e-12
_GUARD_TOL = 1e-9  # an active guard above this at an output time means a missed switch (warning)
_ALPHA_MIN = 1e-9  # rad: below, the backlash models are integrated as `none`


def pade_realisation(order: int):
    """Balanced state-space realisation ``(A, B, C, D)`` of the Pade approximant of ``exp(-s)``.

    For a delay ``Td`` use ``(A/Td, B/Td, C, D)``. The approximant is all-pass,
    so its balanced realisation has unit Gramians: well scaled for error control,
    unlike the controllable canonical form (entries up to 1.7e7 at order 7).
    """
    order = int(order)
    if order < 1:
        raise StudyError(f"pade_order must be an integer >= 1, got {order}")
    num, den = ct.pade(1.0, order)
    s = ct.tf2ss(ct.tf(num, den))
    A, B, C, D = (np.asarray(v, dtype=float) for v in (s.A, s.B, s.C, s.D))
    Wc = sla.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
    Lc = np.linalg.cholesky(0.5 * (Wc + Wc.T))
    Lo = np.linalg.cholesky(0.5 * (Wo + Wo.T))
    Us, sv, Vt = np.linalg.svd(Lo.T @ Lc)
    T = Lc @ Vt.T / np.sqrt(sv)
    Ti = (Us / np.sqrt(sv)).T @ Lo.T
    return Ti @ A @ T, Ti @ B, C @ T, D


@dataclass(frozen=True)
class _Layout:
    """Where things sit in the integrator's state vector ``X``."""

    n_pade: int
    nx: int
    mode: int  # the backlash mode (-1, 0, +1), zero derivative, set by the transition
    za: slice  # Pade states of a
    zb: slice  # Pade states of b
    frozen: int  # 1 once |wm| or |wl| reached the divergence bound (an event): the dynamics stop
    tau: int  # memo: time of the last event
    count: int  # memo: number of events so far
    index: int  # memo: index of the last indicator that fired
    memo: slice  # memo: pre-event copy of [x (6), za, zb]


def _layout(n: int) -> _Layout:
    za = slice(N_STATES + 1, N_STATES + 1 + n)
    zb = slice(N_STATES + 1 + n, N_STATES + 1 + 2 * n)
    frozen = N_STATES + 1 + 2 * n
    tau = frozen + 1
    memo = slice(tau + 3, tau + 3 + N_STATES + 2 * n)
    return _Layout(n, memo.stop, N_STATES, za, zb, frozen, tau, tau + 1, tau + 2, memo)


@dataclass(frozen=True)
class _Built:
    lay: _Layout
    dae: dict
    transition: ca.Function  # (index, t, X, z, P, u) -> (X+, z+)
    signals: ca.Function  # (X, P) -> (Ts, Tm, u, dwl/dt) of the mode in X
    guard_max: ca.Function  # (X, P) -> max over the active mode's guards of g (-inf: none)


def _select(mode, values: dict):
    """``values[mode]`` as an SX expression of the numeric mode state."""
    ms = list(values)
    out = ca.SX(values[ms[0]])
    for m in ms[1:]:
        out = ca.if_else(mode == m, values[m], out)
    return out


@cache
def _build(backlash_model: str, variant: str, pade_order: int, quadratures: bool) -> _Built:
    """The hybrid DAE, its transition and output functions, from :func:`study.plant.symbolic_loop`."""
    L = symbolic_loop(backlash_model, variant)
    n = int(pade_order)
    lay = _layout(n)
    Ah, Bh, Ch, Dh = pade_realisation(n)
    X = ca.SX.sym("X", lay.nx)
    P = ca.SX.sym("P", _NPAR)
    t = ca.SX.sym("t")
    x = X[:N_STATES]
    mode = X[lay.mode]
    za, zb = X[lay.za], X[lay.zb]
    p, gains, r = P[:_NP], P[_I_GAINS], P[_I_R0]
    Td, Tc = P[PARAM_NAMES.index("Td")], P[PARAM_NAMES.index("Tc")]
    ours = ca.vertcat(x, r, p, gains)
    theirs = ca.vertcat(L.x, L.r, L.p, L.gains)

    a = ca.substitute(L.a, theirs, ours)
    b = ca.substitute(L.b, theirs, ours)
    d = float(Dh[0, 0])
    Ua = ca.mtimes(ca.DM(Ch), za) + d * a  # U = Cp zp + Dp [a, b]
    Ub = ca.mtimes(ca.DM(Ch), zb) + d * b
    dza = (ca.mtimes(ca.DM(Ah), za) + ca.DM(Bh) * a) / Td
    dzb = (ca.mtimes(ca.DM(Ah), zb) + ca.DM(Bh) * b) / Td

    def sub(e):
        return ca.substitute(ca.substitute(ca.SX(e), L.U, ca.vertcat(Ua, Ub)), theirs, ours)

    f = {m: sub(L.f[m]) for m in L.modes}
    Ts = {m: sub(L.Ts[m]) for m in L.modes}
    fx = _select(mode, f)
    live = 1 - X[lay.frozen]
    ode = ca.vertcat(live * fx, 0, live * dza, live * dzb, ca.SX.zeros(lay.nx - lay.frozen))
    dae = {"x": X, "p": P, "t": t, "ode": ode}
    if quadratures:
        el = r - x[1]
        tabs = P[_I_T0] + t
        dae["quad"] = ca.vertcat(tabs * ca.fabs(el), ca.fabs(el), el * el, tabs * el * el)

    # one indicator per (mode, guard): eps - g while its mode is active (CasADi fires on + to -), else 1;
    # then two for divergence, bound - |wm| and bound - |wl|, whose event freezes the state
    glist = [(m, gd) for m in L.modes for gd in L.guards[m]]
    ng = len(glist)
    bound = P[_I_BOUND]
    dae["zero"] = ca.vertcat(
        *[ca.if_else(mode == m, _EPS_GUARD - sub(gd.g), 1.0) for m, gd in glist],
        bound - ca.fabs(x[0]), bound - ca.fabs(x[1]),
    )
    idx = ca.SX.sym("index")
    t_ev = ca.SX.sym("t_ev")
    new_mode = mode
    theta_b = x[3]
    for j, (_m, gd) in enumerate(glist):
        new_mode = ca.if_else(idx == j, gd.target, new_mode)
        if gd.reset_theta_b is not None:
            theta_b = ca.if_else(idx == j, sub(gd.reset_theta_b), theta_b)
    switched = ca.vertcat(
        x[:3], theta_b, x[4:], new_mode, za, zb, X[lay.frozen],
        P[_I_T0] + t_ev, X[lay.count] + 1, idx, x, za, zb,
    )
    frozen = ca.vertcat(X[: lay.frozen], 1, X[lay.frozen + 1:])
    post = ca.if_else(idx < ng, switched, frozen) if ng else frozen
    transition = ca.Function(
        "transition", [idx, t_ev, X, ca.SX(0, 1), P, ca.SX(0, 1)], [post, ca.SX(0, 1)],
        ca.event_in(), ca.event_out(),
    )
    gmax = {m: ca.SX(-ca.inf) for m in L.modes}
    for m in L.modes:
        if L.guards[m]:
            gmax[m] = ca.mmax(ca.vertcat(*[sub(gd.g) for gd in L.guards[m]]))
    guard_max = ca.Function("guard_max", [X, P], [_select(mode, gmax)])

    # outputs: Ts of the mode, Tm = q + Ub, u = a + b + Tc db/dt (= y + kd dw/dt), dwl/dt of the mode
    dbdt = ca.mtimes(ca.jacobian(b, x), fx[:N_STATES])
    signals = ca.Function("signals", [X, P], [_select(mode, Ts), x[5] + Ub, a + b + Tc * dbdt, fx[1]])
    return _Built(lay, dae, transition, signals, guard_max)


@lru_cache(maxsize=64)
def _integrator(key, n_out, dt, last, reltol, abstol, max_events):
    """The erk integrator from 0 over the grid ``dt, 2 dt, ..., (n_out - 1) dt, last``."""
    B = _build(*key)
    grid = [dt * (i + 1) for i in range(n_out - 1)] + [last]
    opts = {
        "reltol": reltol, "abstol": abstol, "max_num_steps": 1_000_000,
        "transition": B.transition, "max_events": int(max_events), "event_tol": 1e-14,
    }
    with _without_event_notice():
        return ca.integrator("casadi_engine_" + "_".join(map(str, key)), PLUGIN, B.dae, 0.0, grid, opts)


EVENT_NOTICE = "Event support is experimental"  # CasADi's warning on building every integrator with events


@contextlib.contextmanager
def _without_event_notice():
    """Drop CasADi's :data:`EVENT_NOTICE` (written to ``sys.stderr`` per integrator built); pass the rest on.

    The notice is not shown at all: the user cannot act on it, and the measured
    limits of the event support are documented in this module's docstring.
    """
    caught = io.StringIO()
    try:
        with contextlib.redirect_stderr(caught):
            yield
    finally:
        rest = [line for line in caught.getvalue().splitlines(keepends=True) if EVENT_NOTICE not in line]
        sys.stderr.write("".join(rest))


def _call(F, X0, P):
    """Integrate; return (X at the grid as DM (nx, n), qf as DM, steps, events)."""
    try:
        r = F(x0=X0, p=P)
    except RuntimeError as exc:
        msg = str(exc)
        if "max_events" in msg or "TOO_MANY_EVENTS" in msg:
            raise StudyError(
                "casadi engine: more mode switches than max_events in one integrator call "
                "(chattering); use the exact engine (study.simulate), which caps switches per step"
            ) from None
        raise ToolError(f"casadi engine: the integrator failed: {msg.strip().splitlines()[-1]}") from None
    st = F.stats()
    return r["xf"], r["qf"], int(st.get("n_steps", 0)), int(st.get("n_events", 0))


def _accumulate_all(acc, t, y, dyL, dyR, r0):
    """Hermite pieces between consecutive nodes: right slope at a piece's start, left at its end.

    A Python loop over the jitted :func:`study.accumulator.accumulate_cubic` (about 2 us a piece): a
    numba-cached wrapper here would not see later edits of accumulator.py (numba's cache tracks
    only the wrapper's own file).
    """
    t, y, dyL, dyR = (np.asarray(v, dtype=float).tolist() for v in (t, y, dyL, dyR))
    f = ac.accumulate_cubic
    for i in range(len(t) - 1):
        f(acc, t[i], t[i + 1], y[i], y[i + 1], dyR[i], dyL[i + 1], r0)


class _Run:
    """One simulation's integration state (keeps :func:`simulate_casadi` readable)."""

    def __init__(self, key, Pbase, dt, reltol, abstol, cap_per):
        self.key = key
        self.B = _build(*key)
        self.lay = self.B.lay
        self.Pbase = Pbase
        self.dt = dt
        self.tol = (reltol, abstol)
        self.cap_per = cap_per
        self.n_steps = 0
        self.n_events = 0
        self.refined = 0
        self.unresolved = 0

    def integrate(self, X0, t0, n_out, dt, last):
        F = _integrator(self.key, n_out, dt, last, *self.tol, self.cap_per * n_out + 16)
        P = self.Pbase.copy()
        P[_I_T0] = t0
        Xc, Qc, ns, ne = _call(F, X0, P)
        self.n_steps += ns
        self.n_events += ne
        return Xc, Qc

    def one_event(self, Xa, Xb):
        """The event between samples ``Xa`` and ``Xb`` when it is the only one there."""
        lay = self.lay
        tau = float(Xb[lay.tau])
        Xpre = Xb.copy()
        memo = Xb[lay.memo]
        Xpre[:N_STATES] = memo[:N_STATES]
        Xpre[lay.za] = memo[N_STATES:N_STATES + lay.n_pade]
        Xpre[lay.zb] = memo[N_STATES + lay.n_pade:]
        Xpre[lay.mode] = Xa[lay.mode]
        Xpost = np.array(self.B.transition(Xb[lay.index], tau, Xpre, [], self.Pbase, [])[0]).ravel()
        return tau, Xpre, Xpost

    def events(self, Xa, Xb, ta, tb, depth=0):
        """Every event between samples ``Xa`` (at ``ta``) and ``Xb`` (at ``tb``), in order."""
        c = int(round(Xb[self.lay.count] - Xa[self.lay.count]))
        if c == 0:
            return []
        if c == 1:
            return [self.one_event(Xa, Xb)]
        if depth >= _MAX_DEPTH:  # Zeno-like: keep the last switch, count the rest as unresolved
            self.unresolved += c - 1
            return [self.one_event(Xa, Xb)]
        # several events: integrate this interval again on a sub-grid from its start
        self.refined += 1
        h = (tb - ta) / _SUB
        Xc, _ = self.integrate(Xa, ta, _SUB, h, tb - ta)
        Xc = np.hstack([Xa[:, None], np.array(Xc)])
        out = []
        for i in range(_SUB):
            out += self.events(Xc[:, i], Xc[:, i + 1], ta + i * h, tb if i == _SUB - 1 else ta + (i + 1) * h,
                               depth + 1)
        return out


def _check_options(pade_order, output_dt, reltol, abstol):
    if isinstance(pade_order, bool) or not isinstance(pade_order, (int, np.integer)) or pade_order < 1:
        raise StudyError(f"pade_order must be an integer >= 1, got {pade_order!r}")
    try:
        dt = float(output_dt)
    except (TypeError, ValueError):
        raise StudyError(f"output_dt must be a number, got {output_dt!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise StudyError(f"output_dt must be a finite number > 0, got {output_dt}")
    for name, v in (("reltol", reltol), ("abstol", abstol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise StudyError(f"{name} must be a finite number > 0, got {v!r}")
    return dt


class CasadiEngine:
    """The cross-check engine behind ``engine="casadi"`` (see the module docstring)."""

    name = "casadi"

    @staticmethod
    def run_many(model, scenario, G):
        """One integration per gain set (no batching: the integrator's overhead is per call)."""
        traces = [CasadiEngine.run_one(model, scenario, g, trajectory=False) for g in G]
        return (np.array([t.acc for t in traces]), np.array([t.flags for t in traces], np.int64),
                np.array([t.n_switches for t in traces], np.int64))

    @staticmethod
    def run_one(model, scenario, gains, trajectory: bool = True, pade_order: int = 5, output_dt: float = 5e-4, *,
                reltol: float = 1e-9, abstol: float = 1e-11, quadratures: bool = False) -> Trace:
        """One gain set; the options are those of :func:`simulate_casadi`."""
        if scenario.has_load_step:
            raise StudyError("the casadi engine does not model a load step (--load-step); use the exact engine")
        return _run(model, scenario, np.asarray(gains, float), pade_order, output_dt, reltol, abstol, quadratures,
                    trajectory)


def simulate_casadi(model=None, variant=None, gains=None, backlash_model=None, backlash_deg=None, horizon=None,
                    r0=None, play=None, pade_order: int = 5, output_dt: float = 5e-4, *, reltol: float = 1e-9,
                    abstol: float = 1e-11, quadratures: bool = False, scenario=None):
    """:func:`study.simulate` with ``engine="casadi"``.

    Parameters as :func:`study.simulate`, and

    pade_order : int
        Order of the Pade approximant of each delayed signal (default 5).
    output_dt : float
        Output grid, s (default 0.5 ms); every switch time is added to it.
    reltol, abstol : float
        The integrator's tolerances (default 1e-9, 1e-11: ITAE within about
        2e-11 of the solve_ivp oracle for pi + Table 3).
    quadratures : bool
        Also integrate ``t|e_l|, |e_l|, e_l^2, t e_l^2`` with the ODE
        (``params["quad_metrics"]``), a check of the Hermite metrics.

    Returns
    -------
    Response
        ``params["engine"] == "casadi"``; ``params`` also holds ``pade_order``,
        ``integrator``, the tolerances, ``n_steps``, ``n_events``, ``dynamics``,
        ``max_guard_violation``, ``refined_intervals``, ``unresolved_switches``
        and ``wall_time_s``.
    """
    from .simulation import simulate

    return simulate(model, variant, gains, backlash_model, backlash_deg, horizon, r0, play, scenario=scenario,
                    engine="casadi", pade_order=pade_order, output_dt=output_dt, reltol=reltol, abstol=abstol,
                    quadratures=quadratures)


def _run(model, sc, g, pade_order, output_dt, reltol, abstol, quadratures, trajectory) -> Trace:
    t_wall = time.perf_counter()
    dt = _check_options(pade_order, output_dt, reltol, abstol)
    variant = sc.variant

    # with no play the backlash models are the rigid contact of `none` (their two contact surfaces
    # coincide, which an event on eps - g cannot separate): integrate that
    dynamics = "none" if sc.alpha < _ALPHA_MIN else sc.backlash_model
    key = (dynamics, variant, int(pade_order), bool(quadratures))
    bound = model.numerics.divergence_bound * sc.r0
    Pbase = np.concatenate([param_vector(model.plant, sc.alpha), g, [sc.r0, 0.0, bound]])
    run = _Run(key, Pbase, dt, float(reltol), float(abstol), int(model.numerics.max_switches_per_step))
    B, lay = run.B, run.lay
    T = sc.horizon
    N = max(1, math.ceil(T / dt - 1e-9))
    tgrid = np.arange(N + 1) * dt
    tgrid[-1] = T

    X0 = np.zeros(lay.nx)
    X0[lay.mode] = 1.0 if dynamics == "none" else 0.0  # at rest, gear centred in the play
    chunks_np, sig_chunks, gmax_chunks = [X0[:, None]], [], []
    sig0 = B.signals(X0, Pbase)
    sig_chunks.append([np.array(v).ravel() for v in sig0])
    quad = np.zeros(4)
    flags = 0
    t_div = math.nan
    k0 = 0
    while k0 < N:
        k1 = min(k0 + _CHUNK, N)
        n_out = k1 - k0
        last = n_out * dt if k1 < N else T - tgrid[k0]
        Xc, Qc = run.integrate(chunks_np[-1][:, -1], tgrid[k0], n_out, dt, last)
        Xn = np.array(Xc)
        bad = np.flatnonzero((Xn[lay.frozen] > 0.5) | ~((np.abs(Xn[0]) <= bound) & (np.abs(Xn[1]) <= bound)))
        if bad.size:  # diverged: stop at the first output time at (frozen) or beyond the bound
            j = int(bad[0])
            Xc, Xn = Xc[:, : j + 1], Xn[:, : j + 1]
            flags |= ac.DIVERGED
            t_div = float(tgrid[k0 + j + 1])
            k1 = k0 + j + 1
        chunks_np.append(Xn)
        sig_chunks.append([np.array(v).ravel() for v in B.signals(Xc, Pbase)])
        gmax_chunks.append(np.array(B.guard_max(Xc, Pbase)).ravel())
        if quadratures and Qc.numel():
            quad += np.array(Qc)[:, -1]
        k0 = k1
        if flags & ac.DIVERGED:
            break
    Xg = np.hstack(chunks_np)  # (nx, K + 1) at tgrid[: K + 1]
    K = Xg.shape[1] - 1
    tg = tgrid[: K + 1]
    Sg = np.vstack([np.concatenate(col) for col in zip(*sig_chunks)])  # (4, K + 1)

    # switches: read from the memo states; an interval with several is integrated again, finer
    ev_at = {}
    for k in np.flatnonzero(np.diff(Xg[lay.count]) > 0.5):
        ev_at[int(k)] = run.events(Xg[:, k], Xg[:, k + 1], float(tg[k]), float(tg[k + 1]))

    # nodes of the output (and of the Hermite curve of wl): grid, plus every switch (post-switch state
    # recorded, as the exact engine does; the left slope of wl there is the old mode's)
    cols_t, cols_X, cols_S, cols_dL = [tg], [Xg], [Sg], [Sg[3]]
    sw_t, sw_m = [], []
    for evs in ev_at.values():
        for tau, Xpre, Xpost in evs:
            s_pre = np.array([float(v) for v in B.signals(Xpre, Pbase)])
            s_post = np.array([float(v) for v in B.signals(Xpost, Pbase)])
            cols_t.append(np.array([tau]))
            cols_X.append(Xpost[:, None])
            cols_S.append(s_post[:, None])
            cols_dL.append(np.array([s_pre[3]]))
            sw_t.append(tau)
            sw_m.append(int(round(Xpost[lay.mode])))
    t_out = np.concatenate(cols_t)
    # grid first, then switches: a stable sort puts a switch right after a grid time it equals
    order = np.argsort(t_out, kind="stable")
    t_out = t_out[order]
    X_out = np.hstack(cols_X)[:, order]
    S_out = np.hstack(cols_S)[:, order]
    dL = np.concatenate(cols_dL)[order]
    dR = S_out[3]
    swo = np.argsort(np.array(sw_t), kind="stable")
    sw_t = np.array(sw_t, dtype=float)[swo]
    sw_m = np.array(sw_m, dtype=np.int64)[swo]

    # SPEC section 7 metrics on the Hermite curve of wl through every node
    acc = np.zeros(ac.N_ACC)
    ac.acc_init(acc)
    acc[ac.I_WMAX] = 0.0
    acc[ac.I_TPEAK] = 0.0
    wl = np.ascontiguousarray(X_out[1])
    _accumulate_all(acc, t_out, wl, dL, dR, sc.r0)
    acc[ac.I_EEND] = sc.r0 - wl[-1]
    if flags & ac.DIVERGED:
        acc[ac.I_TDIV] = t_div
    if run.unresolved:
        flags |= ac.CHATTER
    nsw = len(sw_t) + run.unresolved

    gm = np.concatenate(gmax_chunks) if gmax_chunks else np.zeros(0)
    gm = gm[np.isfinite(gm)]
    gviol = float(np.max(gm)) if gm.size else None
    if gviol is not None and gviol > _GUARD_TOL:
        warnings.warn(
            f"casadi engine: an active guard is violated by {gviol:.3g} at an output time (a switch was "
            "missed, e.g. a graze inside one step); trust the exact engine (study.simulate) here",
            RuntimeWarning, stacklevel=2,
        )
    extra = {
        "pade_order": int(pade_order), "integrator": PLUGIN, "reltol": float(reltol), "abstol": float(abstol),
        "output_dt_s": dt, "n_steps": run.n_steps, "n_events": run.n_events,
        "quad_metrics": (dict(zip(("itae", "iae", "ise", "itse"), map(float, quad)))
                         if quadratures and not flags & ac.DIVERGED else None),
        "dynamics": dynamics, "max_guard_violation": gviol,
        "refined_intervals": run.refined, "unresolved_switches": run.unresolved,
        "wall_time_s": time.perf_counter() - t_wall,
    }
    signals = {"t": t_out, "x": X_out[:N_STATES].T.copy(), "mode": np.rint(X_out[lay.mode]).astype(np.int64),
               "Ts": S_out[0].copy(), "Tm": S_out[1].copy(), "u": S_out[2].copy()} if trajectory else {}
    return Trace(acc, flags, nsw, signals, sw_t, sw_m, extra)

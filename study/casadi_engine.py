"""Cross-check engine: CasADi's own integrator with zero-crossing events, delay by Pade.

:func:`simulate_casadi` simulates the same closed loop as :func:`study.simulate`
by an independent route, to cross-check the exact engine:

* the dynamics come only from :func:`study.plant.symbolic_loop` (the symbolic
  hybrid model): ``f[mode]``, ``Ts[mode]``, the guards and the delayed signals
  ``a``, ``b``; nothing is copied by hand. Plant parameters, gains, ``r0`` and
  the start time of a call enter as the integrator's parameter vector ``p``, so
  one built integrator serves every gain set and plant;
* the transport delay of ``U = (a, b)`` is a Pade approximant of order
  ``pade_order`` each (``control.pade`` + ``control.tf2ss`` for ``Td = 1``,
  brought to a balanced realisation and scaled by ``1/Td``), appended as extra
  states: ``U = Cp zp + Dp [a, b]``. Pade is the one modelling difference from
  the exact engine (which keeps the delay exact);
* the integrator is ``casadi.integrator(..., "erk", ...)`` (adaptive RK 5(4),
  dense output), with the mode switches as CasADi events: the DAE's ``zero``
  output holds one indicator per guard, ``eps - g(x)`` while its mode is active and
  ``1`` otherwise, and a ``transition`` function sets the new mode (a state
  with zero derivative), applies the reset of ``theta_b`` and stores the event
  time, the guard's index, a counter and the pre-event state in "memo" states,
  from which the switch times and states are read back exactly;
* divergence is an event too: indicators ``bound - |wm|`` and ``bound - |wl|``
  (``bound = numerics.divergence_bound * r0``) whose transition freezes the
  state (a ``frozen`` state multiplies the right-hand side by 0), so a fast
  divergence cannot run into inf; the run stops at the first output time after
  it, which is where the exact engine stops (the run is split in calls of
  ``_CHUNK`` output intervals; the loop is autonomous, so the same integrator
  restarts from the last output);
* the metrics of SPEC section 7 come from :func:`study.engine.accumulate` on
  the cubic Hermite curve of ``wl`` through every output time and switch,
  with the exact slope ``dwl/dt`` of the mode's dynamics at both ends (left
  and right slopes at a switch), as the exact engine does. With
  ``quadratures=True`` the integrator also integrates ``t|e_l|``, ``|e_l|``,
  ``e_l^2``, ``t e_l^2`` (``params["quad_metrics"]``), a check of that
  Hermite construction.

What CasADi 3.8.2's event support does (measured here; the first three points
and the cvodes failure are pinned by toy problems in ``tests/test_casadi_engine.py``):

* ``erk`` (and ``rosenbrock``) run DAEs with ``zero`` + ``transition``; an
  event fires only when an indicator goes from positive to non-positive
  (``sin t`` on [0, 30] gives 5 events, at pi, 3 pi, ..., not 9). An indicator
  that starts at 0 (or below) and goes negative never fires; one at 1e-300
  does. The guards of study.plant fire on ``g`` crossing zero upwards, so the
  indicator is ``eps - g`` (``_EPS_GUARD`` = 1e-12): after a switch the new
  mode's guards start at ``g = 0``, and without the offset a graze that turns
  straight back out of the new mode would never fire (with ``alpha = 0`` the
  physical model then stayed in the play: ITAE 3.96 instead of 0.0718). A play
  below ``_ALPHA_MIN`` is integrated as ``none`` (the models coincide);
* ``max_events`` defaults to 20 per call; exceeding it raises
  ``IVP_TOO_MANY_EVENTS`` (an error, not a silent stop). Here it is set to
  ``numerics.max_switches_per_step`` times the call's number of output
  intervals; more than that in one call is reported as chattering
  (:class:`study.errors.StudyError`: use the exact engine);
* the transition's ``index`` input is the 0-based index of the indicator
  that fired; quadratures run on through events; event times are located to
  about 1e-10 s (relative to the oracle: switch times within 1e-9 s);
  ``event_tol`` 1e-14 changed nothing measurable;
* an excursion that crosses and returns within one step is missed: the sign is
  tested at step ends only (a toy dip of 1e-4 below zero inside one step was
  not seen). Here the steps average 0.8 ms (about 6400 in 5 s at reltol 1e-9),
  so a contact shorter than that could be missed; the active guards are checked
  at every output time (``params["max_guard_violation"]``; above 1e-9 a
  ``RuntimeWarning`` says a switch was missed), and
  on 20 gain sets within +-30 % of Table 3 (3 to 204 switches) the switch
  counts equal the exact engine's;
* ``cvodes`` fails with events (``CV_ILL_INPUT``, "tout too far back");
  ``idas``, ``rk`` and ``collocation`` run but report no events (no
  ``n_events`` in ``stats()``): they ignore them. ``rosenbrock`` locates
  events; not pursued (explicit erk is accurate and the loop is only mildly
  stiff: the physical model's in-play time constant c/k is 0.3 ms).

Events were workable, so there is no mode-by-mode fallback. When two or more
switches fall in one output interval, the memo states hold only the last one;
that interval is integrated again from its start on a sub-grid of ``_SUB``
points (recursively, at most ``_MAX_DEPTH`` levels) to read every switch.

Accuracy (pi, Table 3 gains, 5 s): ITAE within 1e-11 to 2e-11 of the solve_ivp
oracle of ``tests/oracle.py`` (exact delay) for none / deadzone / physical; Pade
3 -> 5 changes ITAE by 7e-9 to 2.4e-8, 5 -> 7 by about 1e-12. Pointwise the Pade
realisation differs from the exact delay during the first two delays: its direct
feedthrough (``Dp = -1`` for odd orders) makes ``q`` and ``Tm`` move before
``t = Td`` (up to 2.5 N m in ``q``, 2e-3 rad/s in ``wm`` for Pade(5)); after
``t = 0.02 s`` ``wl`` agrees with the exact engine to better than 1e-8 rad/s.

For variants with a derivative path (kd != 0) the feedthrough also passes the
large signal ``b = (kd/Tc) w`` straight to ``Tm``: the series variant with
Table 3's gains diverges at 2 ms with Pade(5) against 16.5 ms with the exact
delay (both diverge; its Pade closed loop has a pole at +4080 rad/s).

Cost: the integrator's per-step overhead dominates (about 6 us per right-hand
side call whether the DAE is interpreted or jit-compiled, measured), about
40 us a step on this shared 2-core machine: 0.24-0.27 s a simulation of 5 s
(about 6400 steps; median of 5, load about 1.4), some 25x the exact engine's
9-12 ms, plus 0.7 s to build the integrator on first use. It is a cross-check,
not a tool for an optimiser's population.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from functools import cache, lru_cache

import casadi as ca
import control as ct
import numpy as np
import scipy.linalg as sla

from . import engine
from .errors import StudyError
from .linear import loop_matrix
from .model_spec import Model, load_model
from .plant import GAIN_NAMES, N_STATES, PARAM_NAMES, STATE_NAMES, param_vector, symbolic_loop
from .simulation import Response, _finalise, _scenario, check_gains

__all__ = ["simulate_casadi", "pade_realisation", "PLUGIN"]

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
    n_guards: int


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
    return _Built(lay, dae, transition, signals, guard_max, ng)


@lru_cache(maxsize=64)
def _integrator(key, n_out, dt, last, reltol, abstol, max_events):
    """The erk integrator from 0 over the grid ``dt, 2 dt, ..., (n_out - 1) dt, last``."""
    B = _build(*key)
    grid = [dt * (i + 1) for i in range(n_out - 1)] + [last]
    opts = {
        "reltol": reltol, "abstol": abstol, "max_num_steps": 1_000_000,
        "transition": B.transition, "max_events": int(max_events), "event_tol": 1e-14,
    }
    return ca.integrator("casadi_engine_" + "_".join(map(str, key)), PLUGIN, B.dae, 0.0, grid, opts)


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
        raise StudyError(f"casadi engine: the integrator failed: {msg.strip().splitlines()[-1]}") from None
    st = F.stats()
    return r["xf"], r["qf"], int(st.get("n_steps", 0)), int(st.get("n_events", 0))


def _accumulate_all(acc, t, y, dyL, dyR, r0):
    """Hermite pieces between consecutive nodes: right slope at a piece's start, left at its end.

    A Python loop over the jitted :func:`study.engine.accumulate` (about 2 us a piece): a
    numba-cached wrapper here would not see later edits of engine.py (numba's cache tracks
    only the wrapper's own file).
    """
    t, y, dyL, dyR = (np.asarray(v, dtype=float).tolist() for v in (t, y, dyL, dyR))
    f = engine.accumulate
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


def simulate_casadi(
    model: Model | str | None = None, variant: str = "pi", gains=None, backlash_model: str | None = None,
    backlash_deg: float | None = None, horizon: float | None = None, r0: float | None = None,
    play: str = "total", pade_order: int = 5, output_dt: float = 5e-4, *,
    reltol: float = 1e-9, abstol: float = 1e-11, quadratures: bool = False,
) -> Response:
    """Simulate one gain set with CasADi's ``erk`` integrator, events and a Pade delay.

    Parameters as :func:`study.simulate`, and

    pade_order : int
        Order of the Pade approximant of each delayed signal (default 5).
    output_dt : float
        Output grid, s (default 0.5 ms, the exact engine's step); every switch
        time is added to it.
    reltol, abstol : float
        The integrator's tolerances (default 1e-9, 1e-11: ITAE within about
        2e-11 of the solve_ivp oracle of ``tests/oracle.py`` for pi + Table 3;
        1e-8 gave 3e-11 with 25 % fewer steps, 1e-10 2e-11 with 45 % more).
    quadratures : bool
        Also integrate ``t|e_l|, |e_l|, e_l^2, t e_l^2`` with the ODE
        (``params["quad_metrics"]``), a check of the Hermite metrics: ISE and
        ITSE agree to about 1e-10; the kinks of ``|e_l|`` inside steps leave the
        quadratures of ITAE and IAE about 3e-8 off (the Hermite values are
        the accurate ones: 2e-11 from the oracle).

    Returns
    -------
    Response
        ``params["engine"] == "casadi"``; ``params`` also holds ``pade_order``,
        ``integrator``, the tolerances, ``n_steps``, ``n_events`` (switches
        and the divergence event), ``dynamics`` (the backlash model
        integrated: ``none`` when the play is 0), ``max_guard_violation`` (max
        over the output times of the active mode's guards ``g``; above 1e-9 a
        ``RuntimeWarning`` says a switch was missed), ``refined_intervals``,
        ``unresolved_switches`` and ``wall_time_s``.
    """
    t_wall = time.perf_counter()
    model = model if isinstance(model, Model) else load_model(model)
    G = check_gains(model.published_gains if gains is None else gains)
    if G.shape[0] != 1:
        raise StudyError("simulate_casadi takes one gain set")
    sc = _scenario(model, variant, backlash_model, backlash_deg, horizon, r0, play)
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

    # with no play the backlash models are the rigid contact of `none` (their two contact surfaces
    # coincide, which an event on eps - g cannot separate): integrate that
    dynamics = "none" if sc.alpha < _ALPHA_MIN else sc.backlash_model
    key = (dynamics, variant, int(pade_order), bool(quadratures))
    bound = model.numerics.divergence_bound * sc.r0
    Pbase = np.concatenate([param_vector(model.plant, sc.alpha), G[0], [sc.r0, 0.0, bound]])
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
            flags |= engine.DIVERGED
            t_div = float(tgrid[k0 + j + 1])
            k1 = k0 + j + 1
        chunks_np.append(Xn)
        sig_chunks.append([np.array(v).ravel() for v in B.signals(Xc, Pbase)])
        gmax_chunks.append(np.array(B.guard_max(Xc, Pbase)).ravel())
        if quadratures and Qc.numel():
            quad += np.array(Qc)[:, -1]
        k0 = k1
        if flags & engine.DIVERGED:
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
    acc = np.zeros(engine.N_ACC)
    engine.acc_init(acc)
    acc[engine.I_WMAX] = 0.0
    acc[engine.I_TPEAK] = 0.0
    wl = np.ascontiguousarray(X_out[1])
    _accumulate_all(acc, t_out, wl, dL, dR, sc.r0)
    acc[engine.I_EEND] = sc.r0 - wl[-1]
    acc[engine.I_TEND] = t_out[-1]
    if flags & engine.DIVERGED:
        acc[engine.I_TDIV] = t_div
    if run.unresolved:
        flags |= engine.CHATTER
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
    stable_lin = bool(np.max(np.linalg.eigvals(loop_matrix(model.plant, variant, G[0])).real) < 0)
    metrics = _finalise(acc, flags, nsw, sc, stable_lin)
    params = {
        "model": model.name, "model_path": model.path, "variant": variant,
        "backlash_model": sc.backlash_model, "backlash_deg": sc.backlash_deg, "play": play,
        "alpha_rad": sc.alpha, "horizon_s": sc.horizon, "r0": sc.r0,
        "gains": dict(zip(GAIN_NAMES, map(float, G[0]))), "engine": "casadi", "pade_order": int(pade_order),
        "integrator": PLUGIN, "reltol": float(reltol), "abstol": float(abstol), "output_dt_s": dt,
        "plant": model.plant.as_dict(), "n_steps": run.n_steps, "n_events": run.n_events,
        "quad_metrics": (dict(zip(("itae", "iae", "ise", "itse"), map(float, quad)))
                         if quadratures and not flags & engine.DIVERGED else None),
        "dynamics": dynamics, "max_guard_violation": gviol,
        "refined_intervals": run.refined, "unresolved_switches": run.unresolved,
        "wall_time_s": time.perf_counter() - t_wall,
    }
    sig = {name: X_out[i].copy() for i, name in enumerate(STATE_NAMES)}
    return Response(
        t=t_out, Ts=S_out[0].copy(), Tm=S_out[1].copy(), u=S_out[2].copy(),
        mode=np.rint(X_out[lay.mode]).astype(np.int64), switch_times=sw_t, switch_modes=sw_m,
        metrics=metrics, params=params, **sig,
    )

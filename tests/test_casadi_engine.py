"""The CasADi cross-check engine (study.casadi_engine) against the exact engine (study.simulate).

Fast tests (the default run, well under a minute): CasADi 3.8.2's event facts on toy problems,
the Pade realisation, pi + Table 3 gains under none / deadzone / physical backlash against the
exact engine (ITAE, overshoot, switches), the convergence in the Pade order (3, 5, 7), the
refinement of output intervals holding several switches, divergence and input validation.

Slow tests (``-m slow`` or ORACLE_SLOW=1, as in test_oracle_selfcheck.py): a +-30 % population
around Table 3, and the solve_ivp oracle of tests/oracle.py (exact delay) against both engines.

Run: /work/main/.venv/bin/python -m pytest tests/test_casadi_engine.py -q -p no:cacheprovider
(add -s to see the measured numbers).
"""

import math
import os
import sys
import time

import casadi as ca
import control as ct
import numpy as np
import pytest

import study
from study.casadi_engine import pade_realisation, simulate_casadi
from study.errors import StudyError

BACKLASH = ("none", "deadzone", "physical")


@pytest.fixture(scope="module")
def model():
    return study.load_model()


class _Runs:
    """Simulations shared by the tests of this module (each computed once)."""

    def __init__(self, model):
        self.model = model
        self.gains = model.published_gains
        self._exact, self._casadi = {}, {}

    def exact(self, bm):
        if bm not in self._exact:
            study.simulate(self.model, "pi", self.gains, bm, 1.0, 5.0)  # jit warm-up
            t = time.perf_counter()
            r = study.simulate(self.model, "pi", self.gains, bm, 1.0, 5.0)
            self._exact[bm] = (r, time.perf_counter() - t)
        return self._exact[bm][0]

    def casadi(self, bm, n=5):
        if (bm, n) not in self._casadi:
            t = time.perf_counter()
            r = simulate_casadi(self.model, "pi", self.gains, bm, 1.0, 5.0, pade_order=n)
            self._casadi[(bm, n)] = (r, time.perf_counter() - t)
        return self._casadi[(bm, n)][0]

    def time_of(self, bm, n=None):
        return self._exact[bm][1] if n is None else self._casadi[(bm, n)][1]


@pytest.fixture(scope="module")
def runs(model):
    return _Runs(model)


def _rel(a, b):
    return (a - b) / abs(b)


# ------------------------------------------------------------------ CasADi 3.8.2 event facts


def _toy(max_events=None, plugin="erk"):
    """x = (sin t, cos t, events so far, time of the last event, sum of 10^k * (index + 1))."""
    x = ca.SX.sym("x", 5)
    dae = {"x": x, "ode": ca.vertcat(x[1], -x[0], 0, 0, 0), "zero": ca.vertcat(x[0], x[1] - 0.5)}
    idx, t = ca.SX.sym("i"), ca.SX.sym("t")
    post = ca.vertcat(x[0], x[1], x[2] + 1, t, 10 * x[4] + idx + 1)
    tr = ca.Function("tr", [idx, t, x, ca.SX(0, 1), ca.SX(0, 1), ca.SX(0, 1)], [post, ca.SX(0, 1)],
                     ca.event_in(), ca.event_out())
    opts = {"transition": tr}
    if plugin == "erk":
        opts.update(reltol=1e-10, abstol=1e-12)
    if max_events is not None:
        opts["max_events"] = max_events
    return ca.integrator("toy", plugin, dae, 0.0, [4.0], opts)


def test_casadi_events_fire_on_positive_to_negative_only():
    # on [0, 4]: cos t - 0.5 falls through zero at pi/3 (index 1), sin t at pi (index 0);
    # sin's rise at 0 and cos's rise at 5 pi/3 (> 4) give nothing
    F = _toy(max_events=100)
    xf = np.array(F(x0=[0, 1, 0, 0, 0])["xf"]).ravel()
    assert xf[2] == 2 and F.stats()["n_events"] == 2
    assert xf[4] == 21  # indices 1 then 0: the transition's index input is 0-based
    assert abs(xf[3] - math.pi) < 1e-9  # event times located on the dense output


def test_casadi_max_events_default_is_20_and_raises():
    x = ca.SX.sym("x", 2)
    tr = ca.Function("tr", [ca.SX.sym("i"), ca.SX.sym("t"), x, ca.SX(0, 1), ca.SX(0, 1), ca.SX(0, 1)],
                     [x, ca.SX(0, 1)], ca.event_in(), ca.event_out())
    dae = {"x": x, "ode": ca.vertcat(x[1], -x[0]), "zero": x[0]}
    F = ca.integrator("many", "erk", dae, 0.0, [2 * math.pi * 25], {"transition": tr})
    with pytest.raises(RuntimeError, match="max_events = 20"):
        F(x0=[0, 1])


def test_casadi_indicator_starting_at_zero_does_not_fire():
    x = ca.SX.sym("x", 2)
    tr = ca.Function("tr", [ca.SX.sym("i"), ca.SX.sym("t"), x, ca.SX(0, 1), ca.SX(0, 1), ca.SX(0, 1)],
                     [ca.vertcat(x[0], x[1] + 1), ca.SX(0, 1)], ca.event_in(), ca.event_out())
    F = ca.integrator("z", "erk", {"x": x, "ode": ca.vertcat(-1, 0), "zero": x[0]}, 0.0, [1.0],
                      {"transition": tr, "max_events": 10})
    assert np.array(F(x0=[0.0, 0])["xf"])[1, 0] == 0  # starts at 0, goes negative: no event
    assert np.array(F(x0=[1e-300, 0])["xf"])[1, 0] == 1  # starts positive: one event


def test_casadi_cvodes_rejects_events():
    with pytest.raises(RuntimeError, match="CV_ILL_INPUT"):
        _toy(max_events=100, plugin="cvodes")(x0=[0, 1, 0, 0, 0])


# ------------------------------------------------------------------ Pade realisation


@pytest.mark.parametrize("order", [3, 5, 7])
def test_pade_realisation_is_the_pade_approximant(order):
    Td = 0.006
    A, B, C, D = pade_realisation(order)
    num, den = ct.pade(Td, order)
    w = np.logspace(0, 4.5, 40)
    s = 1j * w
    H_tf = np.polyval(num, s) / np.polyval(den, s)
    H_ss = np.array([(C @ np.linalg.solve(si * np.eye(order) - A / Td, B / Td))[0, 0] + D[0, 0] for si in s])
    assert np.max(np.abs(H_ss - H_tf)) < 1e-9
    # balanced: both Gramians are the identity (all-pass), so the states are well scaled
    import scipy.linalg as sla

    Wc = sla.solve_continuous_lyapunov(A, -B @ B.T)
    assert np.allclose(Wc, np.eye(order), atol=1e-8)


# ------------------------------------------------------------------ against the exact engine

# measured against the exact engine as it stood at 17:58 on 2026-12-14: ITAE relative difference
# 1e-12 (none), 1e-11 (deadzone), 2e-11 (physical); against its version of 17:30 (cubic history,
# no split at switches) 6e-9, 5e-8, 2e-7, and of 17:54 1e-12, 4e-7, 4e-7. The solve_ivp oracle
# (exact delay, test_against_oracle) keeps the CasADi engine within 2e-11 throughout, so those
# differences were the exact engine's. The bound is the contract's 1e-6.
ITAE_TOL = 1e-6


@pytest.mark.parametrize("bm", BACKLASH)
def test_matches_exact_engine(runs, bm):
    e, c = runs.exact(bm), runs.casadi(bm)
    me, mc = e.metrics, c.metrics
    d_itae = _rel(mc["itae"], me["itae"])
    d_os = mc["overshoot_pct"] - me["overshoot_pct"]
    print(
        f"\n[{bm}] ITAE exact {me['itae']:.12g} casadi {mc['itae']:.12g} rel {d_itae:+.2e} | "
        f"overshoot {me['overshoot_pct']:.9g} / {mc['overshoot_pct']:.9g} % (diff {d_os:+.2e}) | "
        f"switches {me['n_switches']} / {mc['n_switches']} | time exact {runs.time_of(bm) * 1e3:.1f} ms, "
        f"casadi {runs.time_of(bm, 5) * 1e3:.0f} ms ({c.params['n_steps']} erk steps)"
    )
    assert abs(d_itae) < ITAE_TOL
    assert mc["n_switches"] == me["n_switches"]
    assert np.array_equal(c.switch_modes, e.switch_modes)
    if len(e.switch_times):
        assert np.max(np.abs(c.switch_times - e.switch_times)) < 1e-5
    assert abs(d_os) < 1e-4
    for k in ("iae", "ise", "itse"):
        assert abs(_rel(mc[k], me[k])) < 1e-6, k
    for k in ("rise_time_s", "peak_time_s", "settling_time_s"):
        assert abs(mc[k] - me[k]) < 1e-4, k
    assert mc["stable"] == me["stable"] and mc["settled"] == me["settled"]
    assert not mc["diverged"] and not mc["chattering"]
    # every output time satisfies the active mode's guards (no missed switch seen at the samples)
    gv = c.params["max_guard_violation"]
    assert gv is None or gv <= 1e-12


@pytest.mark.parametrize("bm", BACKLASH)
def test_pade_order_converges(runs, bm):
    I3, I5, I7 = (runs.casadi(bm, n).metrics["itae"] for n in (3, 5, 7))
    d35, d57 = abs(_rel(I5, I3)), abs(_rel(I7, I5))
    print(f"\n[{bm}] ITAE Pade 3 {I3:.14g}, 5 {I5:.14g}, 7 {I7:.14g}: |5-3| {d35:.1e}, |7-5| {d57:.1e}")
    # measured: |5-3| about 7e-9 to 2e-8, |7-5| about 1e-12
    assert d35 < 1e-6
    assert d57 < 1e-10
    assert d57 < 0.1 * d35
    assert all(runs.casadi(bm, n).metrics["n_switches"] == runs.casadi(bm, 5).metrics["n_switches"]
               for n in (3, 7))


def test_response_contents(runs):
    c = runs.casadi("physical")
    p = c.params
    assert p["engine"] == "casadi" and p["pade_order"] == 5 and p["integrator"] == "erk"
    assert np.all(np.diff(c.t) >= 0) and c.t[0] == 0 and c.t[-1] == 5.0
    assert len(c.t) == 10001 + len(c.switch_times)
    assert np.all(np.isin(c.switch_times, c.t))
    n = len(c.t)
    for name in ("wm", "wl", "theta_d", "theta_b", "xi", "q", "Ts", "Tm", "u", "mode"):
        assert getattr(c, name).shape == (n,)
    assert set(np.unique(c.mode)) <= {-1, 0, 1}
    assert np.all(c.Ts[c.mode == 0] == 0.0)  # no torque in the play
    assert np.all(np.abs(c.theta_b) <= c.params["alpha_rad"] * (1 + 1e-9))
    # pi: u = kp e + ki xi
    kp, ki = p["gains"]["kp"], p["gains"]["ki"]
    assert np.allclose(c.u, kp * (1.0 - c.wm) + ki * c.xi, rtol=1e-12, atol=1e-9)
    df = c.to_pandas()
    assert list(df.columns[:7]) == ["t", "wm", "wl", "Ts", "Tm", "u", "mode"]
    d = c.to_json_dict()
    assert d["variant"] == "pi" and d["itae"] == c.metrics["itae"]


def test_quadratures_check_the_hermite_metrics(model):
    c = simulate_casadi(model, "pi", model.published_gains, "physical", 1.0, 5.0, quadratures=True)
    q, m = c.params["quad_metrics"], c.metrics
    # e_l^2 is smooth inside steps; |e_l| has kinks the RK quadrature only approximates (measured 2e-8)
    assert abs(_rel(q["ise"], m["ise"])) < 1e-9 and abs(_rel(q["itse"], m["itse"])) < 1e-9
    assert abs(_rel(q["itae"], m["itae"])) < 2e-7 and abs(_rel(q["iae"], m["iae"])) < 2e-7


def test_several_switches_in_one_output_interval(runs, model):
    """A coarse output grid puts several switches in one interval: they are all recovered."""
    fine = runs.casadi("deadzone")
    coarse = simulate_casadi(model, "pi", model.published_gains, "deadzone", 1.0, 5.0, output_dt=0.05)
    assert coarse.params["refined_intervals"] > 0
    assert np.array_equal(coarse.switch_modes, fine.switch_modes)
    assert np.max(np.abs(coarse.switch_times - fine.switch_times)) < 1e-9
    assert coarse.params["unresolved_switches"] == 0


@pytest.mark.parametrize("bm", ["deadzone", "physical"])
def test_zero_play_is_rigid_contact(runs, model, bm):
    c = simulate_casadi(model, "pi", model.published_gains, bm, 0.0, 5.0)
    assert c.params["dynamics"] == "none" and c.metrics["n_switches"] == 0
    assert c.metrics["itae"] == pytest.approx(runs.casadi("none").metrics["itae"], rel=1e-12)


def test_divergence_stops(model):
    G = (100.0, 96.7149, 0.0, 0.0)  # linearised loop unstable
    e = study.simulate(model, "pi", G, "none", 1.0, 5.0)
    # on the exact engine's grid, the first output time beyond the bound is the same
    c = simulate_casadi(model, "pi", G, "none", 1.0, 5.0, output_dt=model.numerics.h)
    assert c.metrics["diverged"] and not c.metrics["stable"]
    assert c.metrics["itae"] is None and c.metrics["overshoot_pct"] is None
    assert c.metrics["t_diverged_s"] == pytest.approx(e.metrics["t_diverged_s"], abs=1e-9)
    assert c.t[-1] == pytest.approx(c.metrics["t_diverged_s"])
    # the divergence event froze the state where |wm| or |wl| reached the bound
    bound = model.numerics.divergence_bound
    assert max(abs(c.wm[-1]), abs(c.wl[-1])) == pytest.approx(bound, rel=1e-6)
    assert np.all((np.abs(c.wm[:-1]) < bound) & (np.abs(c.wl[:-1]) < bound))


def test_fast_divergence_stops_before_overflow(model):
    """series with Table 3 gains diverges within milliseconds; the event stops it before inf.

    (Before the divergence event, a 0.5 s integrator call ran into inf here.) The times differ:
    the exact delay diverges at 16.5 ms; Pade(5), whose feedthrough Dp = -1 passes the large
    derivative signal b = (kd/Tc) w at once, at 2 ms (its closed loop has a pole at +4080 rad/s,
    Pade(4) +676, Pade(6) +1000).
    """
    e = study.simulate(model, "series", None, "none", 1.0, 5.0)
    c = simulate_casadi(model, "series", None, "none", 1.0, 5.0)
    assert e.metrics["diverged"] and c.metrics["diverged"]
    assert c.metrics["t_diverged_s"] < 0.02 and e.metrics["t_diverged_s"] < 0.02
    assert np.all(np.isfinite(c.wm)) and np.all(np.isfinite(c.u)) and np.all(np.isfinite(c.Tm))


@pytest.mark.parametrize("kw", [
    {"pade_order": 0}, {"pade_order": 2.5}, {"output_dt": 0.0}, {"output_dt": float("nan")},
    {"variant": "nope"}, {"gains": (1, 2, 3)}, {"gains": (-1, 1, 1, 1)}, {"backlash_model": "x"},
    {"horizon": -1.0}, {"reltol": 0.0},
])
def test_bad_input(model, kw):
    with pytest.raises(StudyError):
        simulate_casadi(model, **{"variant": "pi", **kw})


# ------------------------------------------------------------------ slow


@pytest.mark.slow
@pytest.mark.parametrize("bm", ["deadzone", "physical"])
def test_population_matches_exact_engine(model, bm):
    """+-30 % around Table 3: the same switches; ITAE agrees (1e-9 now; 3e-6 with the 17:30 exact engine)."""
    rng = np.random.default_rng(1)
    g0 = np.array(model.published_gains)
    worst = 0.0
    for _ in range(10):
        G = g0 * rng.uniform(0.7, 1.3, 4)
        e = study.simulate(model, "pi", G, bm, 1.0, 5.0)
        c = simulate_casadi(model, "pi", G, bm, 1.0, 5.0)
        assert c.metrics["n_switches"] == e.metrics["n_switches"]
        assert c.metrics["diverged"] == e.metrics["diverged"]
        if e.metrics["itae"] is not None:
            worst = max(worst, abs(_rel(c.metrics["itae"], e.metrics["itae"])))
    print(f"\n[{bm}] population: worst ITAE relative difference {worst:.1e}")
    assert worst < 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("bm", BACKLASH)
def test_against_oracle(runs, bm):
    """The solve_ivp oracle keeps the delay exact: the CasADi engine's only model error is Pade(5)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from oracle import PAPER_PARAMS, simulate_oracle

    alpha = 0.0 if bm == "none" else math.radians(0.5)
    o = simulate_oracle(PAPER_PARAMS, "pi", runs.gains, bm, alpha)
    c, e = runs.casadi(bm), runs.exact(bm)
    dc = _rel(c.metrics["itae"], o.metrics["itae"])
    de = _rel(e.metrics["itae"], o.metrics["itae"])
    print(f"\n[{bm}] ITAE vs oracle: casadi {dc:+.1e}, exact engine {de:+.1e}")
    assert abs(dc) < 1e-9  # measured 1e-11 to 2e-11
    assert len(o.switch_times) == len(c.switch_times)
    if len(c.switch_times):
        assert np.max(np.abs(c.switch_times - np.asarray(o.switch_times))) < 1e-8  # measured 1e-9

"""The load-torque step of SPEC section 9 (``load_step_nm``, ``load_step_time_s``) against the oracle.

The load torque enters the load's equation from its time on; the exact engine
takes it as three more mode slots entered at a grid point. Checked here: off is
bit-identical to the paper's scenario; on, the SPEC section 7 metrics and the
recovery metrics (:data:`study.metrics.LOAD_METRIC_KEYS`) agree with the
independent solve_ivp-class oracle (tests/oracle.py) to the accuracy contract;
the rigid loop is linear in the load; the PI's integral action rejects it.
"""

import math
import os
import sys

import numpy as np
import pytest
from scipy import integrate, optimize

import study
from study.errors import StudyError
from study.metrics import LOAD_METRIC_KEYS

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from oracle import simulate_oracle  # noqa: E402

MODEL = study.load_model()
PAPER = MODEL.published_gains
T_LOAD, LOAD = 2.5, 2.0  # s, N m: a tenth of the motor torque at the step's start
BAND = 0.02


def scenario(variant="pi", bm="physical", load=LOAD, t_load=T_LOAD, horizon=5.0):
    return study.Scenario.from_model(MODEL, variant=variant, backlash_model=bm, horizon=horizon,
                                     load_step_nm=load, load_step_time_s=t_load)


def oracle_recovery(o, t_load, horizon, r0=1.0):
    """The recovery metrics from the oracle's dense output, by scipy (independent of the accumulator)."""
    t = np.linspace(t_load, horizon, 20001)
    wl = o.wl(t)
    i = int(np.argmin(wl))
    lo, hi = t[max(i - 1, 0)], t[min(i + 1, len(t) - 1)]
    res = optimize.minimize_scalar(lambda s: float(o.wl(np.array([s]))[0]), bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-10})
    out_band = np.abs(r0 - wl) > BAND * r0
    if not out_band.any():
        recovery = 0.0
    else:
        j = int(np.flatnonzero(out_band)[-1])
        f = lambda s: abs(r0 - float(o.wl(np.array([s]))[0])) - BAND * r0  # noqa: E731
        recovery = optimize.brentq(f, t[j], t[j + 1], xtol=1e-12) - t_load
    pts = list(np.arange(t_load, horizon, MODEL.plant.Td / 4)) + [horizon]
    iae = sum(integrate.quad(lambda s: abs(r0 - float(o.wl(np.array([s]))[0])), a, b, epsabs=1e-14, epsrel=1e-12,
                             limit=200)[0] for a, b in zip(pts[:-1], pts[1:]))
    return {"load_dip_pct": (r0 - res.fun) / r0 * 100, "load_dip_time_s": res.x, "recovery_time_s": recovery,
            "iae_load": iae}


def test_off_is_the_paper_scenario():
    base = study.simulate(MODEL, trajectory=False).metrics
    off = study.simulate(MODEL, scenario=scenario(load=0.0), trajectory=False).metrics
    assert off == base
    assert not set(LOAD_METRIC_KEYS) & set(off)
    assert "load_step_nm" not in study.simulate(MODEL, trajectory=False).params


@pytest.mark.slow
@pytest.mark.parametrize("variant,bm", [("pi", "physical"), ("parallel", "deadzone"), ("feedback", "none")])
def test_against_oracle(variant, bm):
    sc = scenario(variant, bm)
    r = study.simulate(MODEL, scenario=sc)
    o = simulate_oracle(MODEL.plant.as_dict(), variant, PAPER, bm, sc.alpha, sc.horizon, max_step=MODEL.plant.Td,
                        load_nm=LOAD, load_time=T_LOAD)
    m, om = r.metrics, o.metrics
    for k in ("itae", "iae", "ise", "itse"):
        assert m[k] == pytest.approx(om[k], rel=1e-6), k
    assert m["overshoot_pct"] == pytest.approx(om["overshoot_pct"], abs=1e-4)
    assert m["n_switches"] == len(o.switch_times)
    np.testing.assert_allclose(r.switch_times, o.switch_times, atol=1e-8)
    after = r.t > T_LOAD
    np.testing.assert_allclose(r.wl[after], o.wl(r.t[after]), atol=1e-8)
    ref = oracle_recovery(o, T_LOAD, sc.horizon)
    assert m["load_dip_pct"] == pytest.approx(ref["load_dip_pct"], abs=1e-4)
    assert m["load_dip_time_s"] == pytest.approx(ref["load_dip_time_s"], abs=1e-5)
    assert m["recovery_time_s"] == pytest.approx(ref["recovery_time_s"], abs=1e-5)
    assert m["iae_load"] == pytest.approx(ref["iae_load"], rel=1e-6)
    assert m["load_dip_pct"] > 1.0  # the load is felt: a real dip, not a no-op


def test_load_at_time_zero_against_oracle():
    sc = scenario("pi", "deadzone", t_load=0.0, horizon=1.0)
    r = study.simulate(MODEL, scenario=sc, trajectory=False).metrics
    o = simulate_oracle(MODEL.plant.as_dict(), "pi", PAPER, "deadzone", sc.alpha, 1.0, max_step=MODEL.plant.Td,
                        load_nm=LOAD, load_time=0.0)
    assert r["itae"] == pytest.approx(o.metrics["itae"], rel=1e-6)
    assert r["iae_load"] == pytest.approx(r["iae"], rel=1e-12)  # everything is after the step


def test_rigid_loop_is_linear_in_the_load():
    """Without backlash the loop is linear: the speed's deviation from the unloaded response scales with the load."""
    t_load = 2.4  # on the grid of pi's own step (1.5 ms), which the unloaded run takes
    base = study.simulate(MODEL, scenario=scenario(bm="none", load=0.0, t_load=t_load))
    d1 = study.simulate(MODEL, scenario=scenario(bm="none", load=1.0, t_load=t_load)).wl - base.wl
    d3 = study.simulate(MODEL, scenario=scenario(bm="none", load=3.0, t_load=t_load)).wl - base.wl
    assert np.abs(d1).max() > 1e-3
    np.testing.assert_allclose(d3, 3 * d1, atol=1e-10)
    assert np.all(d1[base.t <= t_load] == 0.0)  # causal: nothing before the step


def test_integral_action_rejects_the_load():
    m = study.simulate(MODEL, scenario=scenario(horizon=20.0), trajectory=False).metrics
    assert m["settled"] and m["steady_state_error"] < 1e-4
    assert 0.0 < m["recovery_time_s"] < 20.0 - T_LOAD


def test_evaluate_batches_the_load_step():
    G = np.array([PAPER, np.array(PAPER) * 1.1])
    df = study.evaluate(MODEL, gains=G, scenario=scenario())
    one = study.simulate(MODEL, gains=G[1], scenario=scenario(), trajectory=False).metrics
    for k in LOAD_METRIC_KEYS + ("itae",):
        assert df[k].iloc[1] == one[k], k


@pytest.mark.parametrize("kw,match", [
    (dict(t_load=2.5004), "not a multiple"),
    (dict(t_load=6.0), "not inside the horizon"),
    (dict(load=math.nan), "finite"),
    (dict(t_load=-1.0), ">= 0"),
])
def test_bad_load_steps(kw, match):
    with pytest.raises(StudyError, match=match):
        study.simulate(MODEL, scenario=scenario(**kw), trajectory=False)


def test_casadi_refuses_a_load_step():
    with pytest.raises(StudyError, match="load step"):
        study.simulate(MODEL, scenario=scenario(), engine="casadi")


def test_a_load_step_off_the_pi_grid_runs_on_the_model_step():
    """pi steps by h_pi (1.5 ms) where the load step falls on that grid (2.4 s), by h (1 ms) where not (2.5 s)."""
    from study.engine import step_s
    assert step_s(MODEL, scenario(t_load=2.4)) == 0.0015
    assert step_s(MODEL, scenario(t_load=2.5)) == 0.001
    assert step_s(MODEL, scenario(variant="parallel", t_load=2.4)) == 0.001
    assert step_s(MODEL, study.Scenario.from_model(MODEL, variant="pi")) == 0.0015
    r = study.simulate(MODEL, scenario=scenario(t_load=2.5))
    assert r.params["h_s"] == 0.001 and np.isfinite(r.metrics["iae_load"])

"""The exact engine against the independent solve_ivp oracle (tests/oracle.py).

Issue 2's accuracy contract: for every variant and backlash model whose loop is
stable, for the paper's gains and a few others, ITAE, IAE, ISE and ITSE within
1e-6 relative, overshoot within 1e-4 percentage points, rise, peak and
settling times within 1e-5 s, and the same number of mode switches.
"""

import dataclasses
import math
import os
import sys

import numpy as np
import pytest

import study
from study.model_spec import with_plant

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from oracle import simulate_oracle  # noqa: E402

MODEL = study.load_model()
PAPER = MODEL.published_gains
GAIN_SETS = {
    "paper": PAPER,
    "softer": tuple(np.array(PAPER) * [0.7, 0.8, 1.2, 0.9]),
    "many-switches": tuple(np.array(PAPER) * [1.137, 0.955, 0.997, 1.106]),
}
CASES = [(v, bm, g) for v in ("pi", "parallel", "feedback") for bm in ("none", "deadzone", "physical")
         for g in GAIN_SETS]
# series is unstable with the paper's gains (tested in test_linear); these are stable
CASES += [("series", bm, "series-stable") for bm in ("none", "deadzone", "physical")]
GAIN_SETS["series-stable"] = (8.0, 16.0, 1.0, 0.05)
INTEGRALS = ("itae", "iae", "ise", "itse")
TIMES = ("rise_time_s", "peak_time_s", "settling_time_s")


@pytest.fixture(scope="module")
def oracle_cache():
    return {}


def oracle(cache, variant, bm, gname, play_deg=1.0):
    key = (variant, bm, gname, play_deg)
    if key not in cache:
        alpha = 0.0 if bm == "none" else study.alpha_rad(play_deg)
        # max_step = Td: the oracle's own tests show it agrees with max_step 2e-4 to 1e-13
        cache[key] = simulate_oracle(MODEL.plant.as_dict(), variant, GAIN_SETS[gname], bm, alpha, 5.0,
                                     max_step=MODEL.plant.Td)
    return cache[key]


@pytest.mark.slow
@pytest.mark.parametrize("variant,bm,gname", CASES)
def test_engine_matches_oracle(oracle_cache, variant, bm, gname):
    r = study.simulate(MODEL, variant, GAIN_SETS[gname], bm)
    o = oracle(oracle_cache, variant, bm, gname)
    assert not o.diverged and r.metrics["stable"]
    m, om = r.metrics, o.metrics
    for k in INTEGRALS:
        assert m[k] == pytest.approx(om[k], rel=1e-6), k
    assert m["overshoot_pct"] == pytest.approx(om["overshoot_pct"], abs=1e-4)
    for k in TIMES:
        if om[k] is None:
            assert m[k] is None, k
        else:
            assert m[k] == pytest.approx(om[k], abs=1e-5), k
    assert m["settled"] == om["settled"]
    assert m["n_switches"] == len(o.switch_times)
    if len(o.switch_times):
        assert np.max(np.abs(r.switch_times - o.switch_times)) < 1e-5
        assert list(r.switch_modes) == list(o.modes)


@pytest.mark.slow
def test_trajectory_matches_oracle_everywhere(oracle_cache):
    r = study.simulate(MODEL, "pi", PAPER, "physical")
    o = oracle(oracle_cache, "pi", "physical", "paper")
    assert np.max(np.abs(r.wl - o.wl(r.t))) < 1e-6
    assert np.max(np.abs(r.wm - o.wm(r.t))) < 1e-5
    inside = r.mode == 0
    assert np.all(r.Ts[inside] == 0.0)
    # away from the switch instants (located to ~1e-9 s by both), the oracle agrees: no torque
    far = inside & (np.min(np.abs(r.t[:, None] - o.switch_times[None, :]), axis=1) > 1e-6)
    assert far.sum() > 300 and np.max(np.abs(o.Ts(r.t[far]))) < 1e-9  # 384 grid points in the play at 1.5 ms


@pytest.mark.slow
@pytest.mark.parametrize("bm", ["deadzone", "physical"])
def test_half_play_reading_matches_oracle(bm):
    r = study.simulate(MODEL, "pi", PAPER, bm, play="half")
    o = simulate_oracle(MODEL.plant.as_dict(), "pi", PAPER, bm, math.radians(1.0), 5.0, max_step=MODEL.plant.Td)
    assert r.metrics["itae"] == pytest.approx(o.metrics["itae"], rel=1e-6)
    assert r.metrics["n_switches"] == len(o.switch_times)


# Three sampled plants of the report's Monte Carlo (Table 1 +-20 %, physical backlash 1 degree) where the
# play is entered at a grazing contact: the contact torque and the relative speed pass zero together, so
# the play's guard starts with a slope at the rounding level. Before the switch search looked a fixed
# fraction of a step past the start, two of them got switches the oracle does not have (242 for 240, 5
# for 3), and the third switched back and forth at one instant (363 for 347, chattering).
GRAZING = {
    "pi-optimum": ("pi", dict(Jm=0.41630379237211, Jl=5.1595763415004, bm=0.11989204648569668,
                              bl=0.8691073654140862, k=3904.45620518588, b=1.0088285028016826,
                              Td=0.006421925028515103, Tc=0.00449589461182301),
                   (53.86797029114629, 9.875824685690922, 10.396635979336388, 1.3185738596442282)),
    "parallel-table3": ("parallel", dict(Jm=0.4212314008971445, Jl=6.045231680441744, bm=0.09267016839990667,
                                         bl=0.9458702177451002, k=2948.0132582507863, b=0.9375273254664127,
                                         Td=0.00569122356889993, Tc=0.0034607583261124283), PAPER),
    "feedback-optimum": ("feedback", dict(Jm=0.39242995589798824, Jl=5.257680431885699, bm=0.09219425297453737,
                                          bl=1.1880353824599283, k=3246.0199778696765, b=1.096048448536339,
                                          Td=0.006316399464694526, Tc=0.0035739676169676236),
                         (84.66670114767365, 14.816151622945625, 0.015514119299513851, 0.3740573123130343)),
}


def engine_and_oracle(variant, plant, gains, trajectory=True):
    """The engine and the oracle on a sampled plant (Table 1's keys), physical backlash 1 degree, 5 s."""
    model = with_plant(MODEL, **plant)
    r = study.simulate(model, variant, gains, "physical", trajectory=trajectory)
    o = simulate_oracle(model.plant.as_dict(), variant, gains, "physical", study.alpha_rad(1.0), 5.0,
                        max_step=model.plant.Td)
    return r, o


@pytest.mark.slow
@pytest.mark.parametrize("name", GRAZING)
def test_grazing_contacts_match_oracle(name):
    r, o = engine_and_oracle(*GRAZING[name])
    assert not r.metrics["chattering"]
    assert r.metrics["n_switches"] == len(o.switch_times)
    assert list(r.switch_modes) == list(o.modes)
    assert np.max(np.abs(r.switch_times - o.switch_times)) < 1e-5
    for k in INTEGRALS:
        assert r.metrics[k] == pytest.approx(o.metrics[k], rel=1e-6), k


# Sampled plants of the report's Monte Carlo whose optimised responses end in a small limit cycle (200-500
# switches), where ITAE is small and an absolute error in the cycle weighs: the switch count was exact, but
# ITAE missed the contract. "limit-cycle" (parallel, 487 switches) was 4.2e-6 off the oracle with cubic pieces
# of wl in the metrics (an h^4 error); it needs the quintic pieces (study.accumulator). "echo" (feedback, 435
# switches) was 2.0e-6 off with them: where a switch's kink in the delayed inputs reaches the plant (Td after
# it), the curvature of a and b jumps (by C B times the jump of the inputs' slopes, through the derivative
# path); one delay later a smooth quintic across that jump left an h^2 error of the inputs. It needs the
# echoes stored as kinks of their own (study.kernel._store_echo).
LIMIT_CYCLES = {
    "limit-cycle": ("parallel", dict(Jm=0.3527197234651751, Jl=5.808805418682744, bm=0.0833981226729795,
                                     bl=1.0572726313022809, k=3823.001069800151, b=0.8365477204489637,
                                     Td=0.005435454355035351, Tc=0.003625731702111651),
                    (66.49326436405293, 15.251396611370609, 16.772538775948423, 0.3992094339383818)),
    "echo": ("feedback", dict(Jm=0.3294801792615518, Jl=4.675755253427684, bm=0.10772982287476768,
                              bl=0.8253274703229574, k=2867.688857160449, b=1.1776047158069314,
                              Td=0.005780668716494649, Tc=0.0039053767433236478),
             (84.66670114767365, 14.816151622945625, 0.015514119299513851, 0.3740573123130343)),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", LIMIT_CYCLES)
def test_limit_cycling_response_meets_the_contract(name):
    r, o = engine_and_oracle(*LIMIT_CYCLES[name], trajectory=False)
    assert r.metrics["n_switches"] == len(o.switch_times)
    for k in INTEGRALS:
        assert r.metrics[k] == pytest.approx(o.metrics[k], rel=1e-6), k
    assert r.metrics["overshoot_pct"] == pytest.approx(o.metrics["overshoot_pct"], abs=1e-4)


# A lightly damped loop without backlash, within the GA's region (Table 3's gains +-30 %): its response still
# rings at 5 s, and the delayed signals' quintic Hermite pieces carry an error of order (omega h)^6 into the
# integrals. At the model's step of 1 ms, ITAE is 5.5e-6 off the oracle and ITSE 7.4e-6 (the contract is 1e-6;
# `feedback` with these gains: ITAE 3.3e-6); halving the step divides the error by 64. A known miss of the
# default step, measured (README, Accuracy and speed): over 1000 other gain sets of the region, against the
# engine at h / 4, 3 of 759 stable `parallel` loops without backlash miss the contract (worst 1.5e-6); the
# worst of `feedback` 9.3e-7, of `pi` (h = 1.5 ms) 2.0e-7; with backlash (the play damps the ringing) 2.1e-7.
LIGHTLY_DAMPED = (42.409807712495805, 118.39181046969296, 4.190195885862029, 0.6035249478210079)


@pytest.mark.slow
def test_a_lightly_damped_loop_converges_at_the_sixth_order():
    o = simulate_oracle(MODEL.plant.as_dict(), "parallel", LIGHTLY_DAMPED, "none", 0.0, 5.0,
                        max_step=MODEL.plant.Td)
    assert not o.metrics["settled"]
    h = MODEL.numerics.step("parallel")
    err = []
    for step in (h, h / 2):
        model = dataclasses.replace(MODEL, numerics=dataclasses.replace(MODEL.numerics, h=step))
        r = study.simulate(model, "parallel", LIGHTLY_DAMPED, "none")
        err.append(abs(r.metrics["itae"] - o.metrics["itae"]) / o.metrics["itae"])
    assert 32 < err[0] / err[1] < 128  # 2^6
    assert err[1] < 1e-6

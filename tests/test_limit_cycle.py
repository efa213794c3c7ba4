"""Limit cycles: the describing function against Fourier coefficients, predictions against long exact simulations."""

import json

import control as ct
import matplotlib
import numpy as np
import pytest
from scipy.integrate import quad

import study
from study import limit_cycle as lc
from study.report import limit_cycle_figures as lf

PAPER_GAINS = study.load_model().published_gains
ALPHA = np.radians(0.5)  # 1 degree of total play


def _gains(kp_factor):
    return tuple(np.array(PAPER_GAINS) * [kp_factor, 1, 1, 1])


def _dz(x, alpha=ALPHA):
    return np.sign(x) * np.maximum(np.abs(x) - alpha, 0.0)


# ---------------------------------------------------------------- describing function

@pytest.mark.parametrize("ratio", [1.001, 1.2, 2.0, 5.0, 50.0])
def test_symmetric_deadzone_df_is_python_controls_numerical_one_and_the_textbook_form(ratio):
    A = ratio * ALPHA
    numeric = ct.describing_function(_dz, A, num_points=20000)
    d = ALPHA / A
    textbook = 1 - 2 / np.pi * (np.arcsin(d) + d * np.sqrt(1 - d * d))
    assert lc.deadzone_df(A, ALPHA) == pytest.approx(textbook, abs=1e-14)
    # python-control's trapezoid on 20000 points: error ~ 1e-8 at the kinks of the dead zone
    assert abs(numeric.imag) < 1e-8 and numeric.real == pytest.approx(textbook, abs=1e-7)


@pytest.mark.parametrize("A, B", [
    (2e-4, ALPHA + 3e-4),        # never leaves the +alpha edge: N = 1
    (6e-4, ALPHA + 1e-4),        # one-sided rattle
    (3 * ALPHA, 0.4 * ALPHA),    # both edges, biased
    (0.5 * ALPHA, 0.2 * ALPHA),  # never reaches an edge: N = 0
    (10 * ALPHA, -2 * ALPHA),    # both edges, negative bias
])
def test_biased_df_and_mean_are_the_fourier_coefficients_of_the_dead_zone(A, B):
    pts = []  # the kinks of dz(B + A sin(phi)) in (0, 2 pi), as quadrature break points
    for edge in (ALPHA, -ALPHA):
        u = (edge - B) / A
        if abs(u) < 1:
            pts += [np.arcsin(u) % (2 * np.pi), (np.pi - np.arcsin(u)) % (2 * np.pi)]

    def integral(f):
        return quad(f, 0.0, 2 * np.pi, points=sorted(pts) or None, epsabs=1e-14, limit=200)[0]

    fund = integral(lambda p: _dz(B + A * np.sin(p)) * np.sin(p)) / (np.pi * A)
    quad_cos = integral(lambda p: _dz(B + A * np.sin(p)) * np.cos(p))
    mean = integral(lambda p: _dz(B + A * np.sin(p))) / (2 * np.pi)
    assert lc.deadzone_df(A, ALPHA, B) == pytest.approx(fund, abs=1e-10)
    assert abs(quad_cos) < 1e-12  # the fundamental has no quadrature part: N is real
    assert lc.deadzone_mean(A, ALPHA, B) == pytest.approx(mean, abs=1e-14)


def test_bias_carries_the_mean_torque(model):
    k, torque = model.plant.k, lc.mean_transmitted_torque(model.plant, 1.0)
    assert torque == pytest.approx(model.plant.bl * 1.0)
    A = np.geomspace(1e-5, 1.0, 50)
    N, B = lc.biased_df(A, ALPHA, k, torque)
    assert np.allclose(k * lc.deadzone_mean(A, ALPHA, B), torque, rtol=1e-12, atol=0)
    rest = A < torque / k  # the gear never leaves the edge: the bias is the static twist, N = 1
    assert np.allclose(B[rest], ALPHA + torque / k, rtol=1e-13) and np.all(N[rest] == 1.0)
    assert N.min() < 0.1  # the dip of the one-sided rattle,
    assert N[-1] == pytest.approx(1 - 4 / np.pi * ALPHA / A[-1], abs=1e-4)  # then the symmetric dead zone of a wide swing
    assert lc.bias_for_mean_torque(A[20], ALPHA, k, torque) == pytest.approx(B[20], abs=1e-17)  # scalar path


# ---------------------------------------------------------------- predictions against simulations

@pytest.mark.parametrize("variant, kp_factor, backlash_model", [
    ("pi", 1.3, "physical"), ("pi", 1.3, "deadzone"), ("parallel", 1.5, "physical"), ("feedback", 1.6, "physical"),
])
def test_predicted_cycle_is_the_simulated_one(model, variant, kp_factor, backlash_model):
    """The contact loop is unstable with kp raised; the play bounds it to a one-sided rattle of the gear on its edge.

    Tolerances: the describing function drops the harmonics of the rattle (the
    twist is clipped at the edge for part of the period). Over the default
    (kp, ki) maps of pi and parallel the measured errors are at most 0.06 % in
    frequency and 1.6 % in amplitude; the test allows 0.5 % and 3 %.
    """
    g = _gains(kp_factor)
    pred = lc.predict_limit_cycles(model, variant, g, backlash_model, 1.0)
    stable = [c for c in pred if c.stable]
    assert len(pred) == 2 and len(stable) == 1  # a stable rattle and a larger unstable cycle
    small, large = sorted(pred, key=lambda c: c.amplitude_rad)
    assert small.stable and not large.stable and large.amplitude_rad > 10 * small.amplitude_rad
    assert small.frequency_rad_s == large.frequency_rad_s
    sim = lc.measure_limit_cycle(model, variant, g, backlash_model, 1.0, horizon=30.0, window=10.0)
    assert sim.sustained and not sim.diverged and sim.n_switches > 100
    assert sim.frequency_rad_s == pytest.approx(small.frequency_rad_s, rel=5e-3)
    assert sim.amplitude_rad == pytest.approx(small.amplitude_rad, rel=3e-2)
    # the rattle sits on the +alpha edge, not in the middle of the play
    assert small.bias_rad > ALPHA and small.bias_rad - small.amplitude_rad < ALPHA


@pytest.mark.parametrize("variant, kp_factor", [("pi", 1.3), ("parallel", 1.5)])
def test_physical_and_deadzone_cycles_nearly_coincide(model, variant, kp_factor):
    # why the dead zone's describing function serves the physical model: measured 0.05-0.17 % apart in
    # amplitude and 0.002-0.011 % in frequency
    dz, ph = (lc.measure_limit_cycle(model, variant, _gains(kp_factor), m, 1.0) for m in ("deadzone", "physical"))
    assert dz.sustained and ph.sustained
    assert ph.amplitude_rad == pytest.approx(dz.amplitude_rad, rel=2e-3)
    assert ph.frequency_rad_s == pytest.approx(dz.frequency_rad_s, rel=2e-4)


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback"])
def test_table3_gains_have_no_limit_cycle(model, variant):
    report = lc.limit_cycle_report(model, variant, PAPER_GAINS, "physical", 1.0)
    assert report["predicted"] == []
    sim = report["simulated"]
    assert sim["sustained"] is False and sim["frequency_rad_s"] is None
    assert sim["amplitude_rad"] < 1e-12  # resting on the edge, carrying bl r0


def test_rattle_amplitude_scales_with_the_load_torque_not_the_play(model):
    # one-sided: A m(u) = bl r0 / k and N = g(u) fix A in proportion to bl r0 / k, whatever alpha
    g = _gains(1.3)
    base = lc.predict_limit_cycles(model, "pi", g, "deadzone", 1.0)[0]
    wide = lc.predict_limit_cycles(model, "pi", g, "deadzone", 4.0)[0]
    fast = lc.predict_limit_cycles(model, "pi", g, "deadzone", 1.0, r0=3.0)[0]
    assert wide.amplitude_rad == pytest.approx(base.amplitude_rad, rel=1e-9)
    assert fast.amplitude_rad == pytest.approx(3 * base.amplitude_rad, rel=1e-9)
    sim = lc.measure_limit_cycle(model, "pi", g, "deadzone", 1.0, r0=3.0)
    assert sim.sustained and sim.amplitude_rad == pytest.approx(fast.amplitude_rad, rel=3e-2)


def test_a_stable_cycle_the_step_does_not_reach(model):
    """Where the describing function is local: kp 1.5x Table 3's has a stable rattle (A 2e-3 rad) inside an
    unstable cycle (A 1.4e-2 rad); the step from rest starts in the middle of the play, outside, and diverges."""
    g = _gains(1.5)
    pred = lc.predict_limit_cycles(model, "pi", g, "physical", 1.0)
    assert [c.stable for c in pred] == [True, False]
    sim = lc.measure_limit_cycle(model, "pi", g, "physical", 1.0)
    assert sim.diverged and not sim.sustained and sim.amplitude_rad is None


def test_no_play_no_cycle(model):
    report = lc.limit_cycle_report(model, "pi", _gains(1.3), "none", 1.0)
    assert report["predicted"] == [] and report["simulated"]["sustained"] is False


def test_report_has_the_spec_json_shape(model):
    report = lc.limit_cycle_report(model, "pi", _gains(1.2), "physical", 1.0, horizon=30.0, window=10.0)
    assert set(report) == {"predicted", "simulated"}
    assert all(set(c) == {"frequency_rad_s", "amplitude_rad", "stable"} for c in report["predicted"])
    assert set(report["simulated"]) == {"sustained", "frequency_rad_s", "amplitude_rad", "window_s", "diverged"}
    assert report["simulated"]["window_s"] == [20.0, 30.0]
    assert json.loads(json.dumps(report)) == report  # plain JSON types only


@pytest.mark.parametrize("kwargs, message", [
    (dict(horizon=10.0, window=10.0), "shorter than the horizon"),
    (dict(window=-1.0), "window"),
    (dict(variant="cascade"), "unknown variant"),
    (dict(gains=(1.0, 2.0, 3.0)), "4 entries"),
    (dict(gains=(-1.0, 2.0, 3.0, 4.0)), ">= 0"),
    (dict(backlash_deg=float("nan")), "finite"),
])
def test_bad_input_is_one_line_study_error(model, kwargs, message):
    kw = dict(model=model, variant="pi", gains=PAPER_GAINS, backlash_model="physical", backlash_deg=1.0) | kwargs
    with pytest.raises(study.StudyError, match=message) as exc:
        lc.limit_cycle_report(**kw)
    assert "\n" not in str(exc.value)


def test_spectral_peak_of_an_unevenly_sampled_sine():
    rng = np.random.default_rng(0)
    t = np.sort(np.concatenate([np.arange(0.0, 10.0, 1e-3), rng.uniform(0, 10, 300)]))
    x = 0.3 + 1e-3 * np.sin(166.0 * t + 0.4) + 1e-4 * np.sin(3 * 166.0 * t)
    assert lc.spectral_peak(t, x, 1e-3) == pytest.approx(166.0, rel=1e-4)


# ---------------------------------------------------------------- map and figures

def test_map_classes_and_figures(model):
    kp = np.array(PAPER_GAINS[0]) * [1.0, 1.3, 1.5]  # none, both, predicted only (see the tests above)
    ki = np.array(PAPER_GAINS[1]) * [0.8, 1.25]
    table = lc.limit_cycle_map(model, "pi", kp=kp, ki=ki, backlash_model="physical", backlash_deg=1.0)
    assert list(table.columns[:5]) == ["kp", "ki", "predicted", "simulated", "class"]
    assert len(table) == 6
    assert all(table["class"] == [lc.classify(p, s) for p, s in zip(table["predicted"], table["simulated"])])
    by_kp = table.groupby("kp")["class"].agg(set)
    assert [by_kp[x] for x in kp] == [{"none"}, {"both"}, {"predicted only"}]
    assert table["contact_stable"].tolist() == [True, True, False, False, False, False]
    both = table[table["class"] == "both"]
    assert np.allclose(both["simulated_frequency_rad_s"], both["predicted_frequency_rad_s"], rtol=5e-3)

    fig = lf.fig_limit_cycle_map(table, model, points=[("GA optimum", 60.0, 100.0)])
    assert isinstance(fig, matplotlib.figure.Figure)
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "Table 3" in labels and "GA optimum" in labels
    fig2 = lf.fig_describing_function_nyquist(model, "pi", _gains(1.3), "physical", 1.0)
    labels2 = fig2.axes[0].get_legend_handles_labels()[1]
    assert sum("stable cycle" in s for s in labels2) == 2  # "stable cycle" and "unstable cycle"
    matplotlib.pyplot.close("all")

"""Exact-delay frequency responses: against the Pade-based loop, a closed-form case and the contact loop's poles."""

import control as ct
import numpy as np
import pytest

import study
from study import frequency, linear
from study.plant import STATE_NAMES, controller_rows, mode_matrices, param_vector

PAPER_GAINS = study.load_model().published_gains
STABLE_VARIANTS = ["pi", "parallel", "feedback"]  # series is unstable with Table 3's gains (test_linear)


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
def test_exact_response_is_the_pade_loop_where_pade_is_accurate(model, variant):
    # Pade(7) of exp(-x): phase error ~ (7!)^2 x^15 / ((14)! (15)!) < 1e-12 rad for x = w Td <= 1.2 (w <= 200 rad/s)
    w = np.logspace(-1, np.log10(200.0), 60)
    exact = frequency.open_loop_response(model.plant, variant, PAPER_GAINS, w)
    pade = np.asarray(linear.open_loop(model.plant, variant, PAPER_GAINS, pade_order=7)(1j * w)).ravel()
    assert np.max(np.abs(exact - pade) / np.abs(exact)) < 1e-9
    # and it is not the approximant: at w Td = 30 the Pade phase is far off
    far = np.array([5000.0])
    e5 = frequency.open_loop_response(model.plant, variant, PAPER_GAINS, far)
    p5 = np.asarray(linear.open_loop(model.plant, variant, PAPER_GAINS)(1j * far)).ravel()
    assert abs(e5[0] - p5[0]) > 0.1 * abs(e5[0])


def test_open_loop_frd_is_python_control_data_with_its_margins(model):
    frd = frequency.open_loop_frd(model.plant, "pi", PAPER_GAINS)
    assert isinstance(frd, ct.FrequencyResponseData)
    w = np.asarray(frd.omega)
    assert w[0] == pytest.approx(frequency.OMEGA_MIN) and w[-1] == pytest.approx(frequency.OMEGA_MAX)
    _gm, pm, _sm, _wpc, wgc, _wms = ct.stability_margins(frd)  # python-control's own FRD search
    m = frequency.margins(model.plant, "pi", PAPER_GAINS)
    assert pm == pytest.approx(m["phase_margin_deg"], abs=1e-6)
    assert wgc == pytest.approx(m["gain_crossover_rad_s"], rel=1e-9)


@pytest.mark.parametrize("variant", STABLE_VARIANTS)
def test_exact_margins_agree_with_pade5(model, variant):
    exact = frequency.margins(model.plant, variant, PAPER_GAINS)
    pade = linear.margins(model.plant, variant, PAPER_GAINS)
    # Pade(5)'s phase error at the crossovers (w Td <= 1.93) is (5!)^2 x^11/(10! 11!) <= 1.3e-7 rad = 7.5e-6 deg;
    # the margins move by that much (measured: 1.7e-6 deg, 4.4e-7 dB); the tolerances are ten times it
    assert exact["phase_margin_deg"] == pytest.approx(pade["phase_margin_deg"], abs=1e-4)
    assert exact["gain_margin_db"] == pytest.approx(pade["gain_margin_db"], abs=1e-5)
    for key in ("phase_crossover_rad_s", "gain_crossover_rad_s", "delay_margin_s"):
        assert exact[key] == pytest.approx(pade[key], rel=1e-6), key
    # the ITAE optimum rings: Ms of 10 to 13 (|1 + L| of 0.075 to 0.1 at 159 and 314 rad/s)
    assert 5.0 < exact["sensitivity_peak"] < 20.0


@pytest.mark.parametrize("K, Td", [(50.0, 0.006), (10.0, 0.02), (200.0, 0.001)])
def test_integrator_with_delay_has_its_closed_form_margins(K, Td):
    """``L = K exp(-s Td)/s``: w_gc = K, PM = 90 deg - K Td, DM = pi/(2K) - Td, w_pc = pi/(2 Td), GM = w_pc/K."""

    def L(w):
        return K * np.exp(-1j * w * Td) / (1j * w)

    m = frequency.margins_from_response(L, frequency.omega_grid())
    w_pc = np.pi / (2 * Td)
    assert m["gain_crossover_rad_s"] == pytest.approx(K, rel=1e-10)
    assert m["phase_margin_deg"] == pytest.approx(90.0 - np.degrees(K * Td), abs=1e-8)
    assert m["delay_margin_s"] == pytest.approx(np.pi / (2 * K) - Td, rel=1e-9)
    assert m["phase_crossover_rad_s"] == pytest.approx(w_pc, rel=1e-10)
    assert m["gain_margin_db"] == pytest.approx(20 * np.log10(w_pc / K), abs=1e-8)
    # Ms: no closed form; against a brute-force search on a fine grid around the peak
    w = np.linspace(0.5 * m["sensitivity_peak_rad_s"], 1.5 * m["sensitivity_peak_rad_s"], 400001)
    assert m["sensitivity_peak"] == pytest.approx(np.max(1 / np.abs(1 + L(w))), rel=1e-8)


def test_no_crossing_gives_infinite_margins():
    m = frequency.margins_from_response(lambda w: 0.5 / (1 + 1j * w), frequency.omega_grid())
    assert m["gain_margin_db"] == np.inf and m["phase_margin_deg"] == np.inf and m["delay_margin_s"] == np.inf
    assert m["sensitivity_peak"] == pytest.approx(1.0, abs=1e-4)  # |S| -> 1 at the top of the grid


def _det_contact_over_play(plant, variant, gains, w):
    """det(jw - A_c - e B C) / det(jw - A_p - e B C) from the rigid (``none``) contact and the dead-zone play mode."""
    keep = [STATE_NAMES.index(n) for n in ("wm", "wl", "theta_d", "xi", "q")]
    p = param_vector(plant, 0.0)
    out = []
    for bm, mode in (("none", 1), ("deadzone", 0)):
        mm = mode_matrices(bm, variant, p)[mode]
        Ca, _, Cb, _ = controller_rows(bm, variant, p, np.asarray(gains, float)[None, :])
        A, B, C = mm.A[np.ix_(keep, keep)], mm.B[keep], np.vstack([Ca[0][keep], Cb[0][keep]])
        out.append(np.array([np.linalg.det(1j * x * np.eye(5) - A - np.exp(-1j * x * plant.Td) * B @ C) for x in w]))
    return out[0] / out[1]


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
def test_one_plus_backlash_loop_is_the_contact_loops_characteristic_function(model, variant):
    # the determinant lemma: closing the dead-zone's loop with N = 1 gives the contact loop, delay exact
    w = np.logspace(0, 3.5, 25)
    G = frequency.backlash_loop_response(model.plant, variant, PAPER_GAINS, w)
    ratio = _det_contact_over_play(model.plant, variant, PAPER_GAINS, w)
    assert np.allclose(1 + G, ratio, rtol=1e-9, atol=0)


def test_backlash_loop_crossing_passes_minus_one_where_the_contact_loop_loses_stability(model):
    # pi, kp raised: the contact loop turns unstable between 1.15 and 1.2 times Table 3's kp (poles, Pade(5));
    # G's phase crossover near 166 rad/s passes -1 there
    for factor, stable in ((1.15, True), (1.2, False)):
        g = np.array(PAPER_GAINS) * [factor, 1, 1, 1]
        assert linear.is_stable(model.plant, "pi", g) is stable

        def resp(x, g=g):
            return frequency.backlash_loop_response(model.plant, "pi", g, x)

        wc = frequency.real_axis_crossings(resp, frequency.omega_grid())
        near = wc[np.abs(wc - 166.0) < 5.0]
        assert near.size == 1
        assert bool(abs(resp(near)[0]) < 1.0) is stable


def test_twist_response_at_low_frequency_is_the_free_load(model):
    # gear out of mesh, the PI holding the motor (wm = -s Ts/ki + O(s^2)): theta_d/Ts = -1/(s (bl + Jl s)) - 1/ki
    # + O(s (bm + kp)/ki^2), i.e. 5e-6 rad/(N m) at 1e-3 rad/s against |H| = 1e3
    w = np.array([1e-4, 1e-3])
    H = frequency.twist_response(model.plant, "pi", PAPER_GAINS, w)
    P = model.plant
    free = -1.0 / (1j * w * (P.bl + 1j * w * P.Jl)) - 1.0 / PAPER_GAINS[1]
    assert np.allclose(H, free, rtol=1e-7, atol=0)

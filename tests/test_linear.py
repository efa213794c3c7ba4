"""Linearisation: python-control's view of the contact-mode loop agrees with the engine."""

import dataclasses

import control as ct
import numpy as np
import pytest

import study
from study import linear
from study.model_spec import Numerics

PAPER_GAINS = study.load_model().published_gains

STABLE_VARIANTS = ["pi", "parallel", "feedback"]


@pytest.mark.parametrize("variant", STABLE_VARIANTS)
def test_no_backlash_matches_python_control_step_response(model, variant):
    r = study.simulate(model, variant, PAPER_GAINS, "none")
    sys = linear.loop_statespace(model.plant, variant, PAPER_GAINS, pade_order=7)
    grid = r.t[: int(r.t[-1] / r.params["h_s"] + 1e-9) + 1]  # the whole steps (pi's 1.5 ms leave a short last one)
    wl = np.asarray(ct.step_response(sys, T=grid).outputs[0]).ravel()
    d = np.abs(wl - r.wl[: grid.size])
    # the Pade approximant passes part of the step at t = 0 instead of Td (its
    # feedthrough), most visibly through the derivative paths; once that has
    # decayed the exact delay and the Pade(7) loop agree to the engine's accuracy
    assert d.max() < 5e-6
    # engine at h = 0.5 ms: the Hermite pieces of the delayed signals, O(h^4)
    assert d[grid > 0.05].max() < 1e-7


def test_no_backlash_agreement_tightens_with_the_step(model):
    fine = dataclasses.replace(model, numerics=Numerics(h=1e-4))
    r = study.simulate(fine, "parallel", PAPER_GAINS, "none")
    sys = linear.loop_statespace(model.plant, "parallel", PAPER_GAINS, pade_order=7)
    wl = np.asarray(ct.step_response(sys, T=r.t).outputs[0]).ravel()
    assert np.abs(wl - r.wl)[r.t > 0.05].max() < 1e-9


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
def test_direct_loop_matrix_has_python_controls_poles(model, variant):
    gains = np.array(PAPER_GAINS) * [1.1, 0.9, 1.2, 0.8]
    p1 = np.sort_complex(linear.loop_statespace(model.plant, variant, gains).poles())
    p2 = np.sort_complex(linear.poles(model.plant, variant, gains))
    assert np.allclose(p1, p2, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("variant", STABLE_VARIANTS)
def test_slowest_simulated_decay_is_the_rightmost_pole(model, variant):
    p = linear.poles(model.plant, variant, PAPER_GAINS)
    right = p[np.argmax(p.real)]
    assert abs(right.imag) < 1e-9  # real: a clean exponential tail
    r = study.simulate(model, variant, PAPER_GAINS, "none", horizon=8)
    sel = (r.t > 4) & (r.t < 7)
    slope = np.polyfit(r.t[sel], np.log(np.abs(1 - r.wl[sel])), 1)[0]
    assert slope == pytest.approx(right.real, rel=1e-4)


def test_series_with_paper_gains_is_unstable_and_reported_quickly(model):
    assert not linear.is_stable(model.plant, "series", PAPER_GAINS)
    for bm in ("none", "deadzone", "physical"):
        r = study.simulate(model, "series", PAPER_GAINS, bm)
        assert r.metrics["stable"] is False and r.metrics["diverged"]
        assert r.metrics["t_diverged_s"] < 0.5 and r.metrics["itae"] is None


def test_margins_are_finite_for_the_paper_gains(model):
    m = linear.margins(model.plant, "pi", PAPER_GAINS)
    assert m["phase_margin_deg"] > 0 and m["gain_margin_db"] > 0
    assert 0 < m["delay_margin_s"] < 0.01


def test_batched_pole_check_matches_single(model):
    rng = np.random.default_rng(3)
    G = np.array(PAPER_GAINS) * rng.uniform(0.3, 3.0, size=(25, 4))
    for variant in ("pi", "parallel", "feedback", "series"):
        batched = linear.max_real_poles(model.plant, variant, G)
        single = [linear.poles(model.plant, variant, g).real.max() for g in G]
        assert np.allclose(batched, single, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("trajectory", [False, True])
def test_simulate_reuses_the_engines_controller_rows_which_are_the_pole_tests_own(model, trajectory):
    """simulate() hands the exact engine's controller rows to the pole test: they must be, bit for bit, the rows
    the test computes for itself (its loop without backlash, alpha = 0), for every variant and backlash model, so
    that the verdict is the test's own; gain sets on both sides of the boundary give both verdicts."""
    from study.engine import ExactEngine
    from study.plant import param_vector, stacked_controller_rows

    rng = np.random.default_rng(11)
    G = np.array(PAPER_GAINS) * rng.uniform(0.3, 3.0, size=(6, 4))
    verdicts = []
    for variant in ("pi", "parallel", "feedback", "series"):
        own = [stacked_controller_rows("none", variant, param_vector(model.plant, 0.0), g[None, :])[0] for g in G]
        for bm in ("none", "deadzone", "physical"):
            sc = study.Scenario(variant=variant, backlash_model=bm, backlash_deg=2.0, horizon=0.05)
            for g, C in zip(G, own):
                Ca, Cb = ExactEngine.run_one(model, sc, g, trajectory=trajectory).controller_rows
                assert np.array_equal(np.concatenate([Ca, Cb]), C)
                r = study.simulate(model, scenario=sc, gains=g, trajectory=trajectory)
                alone = bool(linear.stable_mask(model.plant, variant, g[None, :])[0])
                assert r.metrics["stable"] == (alone and not r.metrics["diverged"])
                verdicts.append(alone)
    assert any(verdicts) and not all(verdicts)


def test_pole_check_without_b_splits_off_the_undriven_delay(model):
    """For pi, the delay of b is undriven: its block's poles and the rest's are the whole loop's."""
    rng = np.random.default_rng(4)
    G = np.array(PAPER_GAINS) * rng.uniform(0.3, 3.0, size=(25, 4))
    Acl = linear.loop_matrices(model.plant, "pi", G)
    assert not Acl[:, -linear.PADE_ORDER:, :-linear.PADE_ORDER].any()
    whole = np.linalg.eigvals(Acl).real.max(axis=1)
    assert np.allclose(linear.max_real_poles(model.plant, "pi", G), whole, rtol=1e-10, atol=1e-10)
    assert np.array_equal(linear.max_real_poles(model.plant, "pi", G) < 0, whole < 0)
    # the other variants drive both delays: the whole matrix, as before
    assert Acl.shape[1] == linear.loop_matrices(model.plant, "parallel", G).shape[1]
    assert linear.loop_matrices(model.plant, "parallel", G)[:, -linear.PADE_ORDER:, :-linear.PADE_ORDER].any()


@pytest.mark.parametrize("order", [1, 3, 5, 7])
def test_pade_closed_form_is_python_controls(order):
    """The stability test's own Pade coefficients equal python-control's (realisation: the poles test above)."""
    num, den = ct.pade(1.0, order)
    a, b = linear.pade_coefficients(order)
    np.testing.assert_allclose(a, np.asarray(num) / den[0], rtol=1e-14, atol=0)
    np.testing.assert_allclose(b, np.asarray(den) / den[0], rtol=1e-14, atol=0)


def _boundary_gains(model, variant, rng, n_rays):
    """Gain sets within 1e-14 to 1e-2 (relative) of the stability boundary, on rays from zero (bisection)."""
    out = []
    while len(out) < n_rays:
        d = np.array(PAPER_GAINS) * rng.uniform(0.0, 3.0, 4)
        lo, hi = 0.0, 1.0
        while linear.max_real_poles(model.plant, variant, hi * d[None])[0] < 0 and hi < 1e4:
            hi *= 2
        if hi >= 1e4 or linear.max_real_poles(model.plant, variant, 1e-6 * d[None])[0] >= 0:
            continue
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if linear.max_real_poles(model.plant, variant, mid * d[None])[0] < 0 else (lo, mid)
        rel = np.logspace(-14, -2, 13)
        out.append(lo * (1.0 + np.concatenate([-rel, rel, [0.0]]))[:, None] * d[None, :])
    return np.concatenate(out)


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
def test_routh_verdicts_are_the_eigenvalues_verdicts(model, variant):
    """The GA's pole check (Routh-Hurwitz with a margin, eigenvalues within it) gives max real part < 0,
    on gain sets over the whole range and on sets straddling the boundary within 1e-14 of it."""
    rng = np.random.default_rng(11)
    G = np.array(PAPER_GAINS) * rng.uniform(0.0, 3.0, size=(3000, 4))
    if variant != "series":  # series is unstable down to zero gains: no boundary on these rays
        G = np.concatenate([G, _boundary_gains(model, variant, rng, 20)])
    expected = linear.max_real_poles(model.plant, variant, G) < 0
    assert 0.0 < expected.mean() < 1.0
    assert np.array_equal(linear.stable_mask(model.plant, variant, G), expected)


def test_routh_margin_decides_all_but_the_boundary(model):
    """Away from the boundary the Routh test decides alone; at it, it leaves the verdict to the eigenvalues."""
    from study import routh

    rng = np.random.default_rng(12)
    G = np.array(PAPER_GAINS) * rng.uniform(0.0, 3.0, size=(2000, 4))
    A = linear.loop_matrices(model.plant, "parallel", G)
    mr = np.linalg.eigvals(A).real.max(axis=1)
    v = routh.verdicts(A, np.ones(A.shape[1]), routh.SIGMA_REL)
    assert np.all(v[mr < -0.1] == routh.STABLE) and np.all(v[mr > 0.1] == routh.UNSTABLE)
    Gb = _boundary_gains(model, "parallel", rng, 3)
    Ab = linear.loop_matrices(model.plant, "parallel", Gb)
    mrb = np.linalg.eigvals(Ab).real.max(axis=1)
    vb = routh.verdicts(Ab, np.ones(Ab.shape[1]), routh.SIGMA_REL)
    assert np.all(vb[np.abs(mrb) < 1e-7] == routh.UNDECIDED) and np.any(np.abs(mrb) < 1e-7)
    bad = np.full_like(A[:1], np.nan)
    assert routh.verdicts(bad, np.ones(bad.shape[1]), routh.SIGMA_REL)[0] == routh.UNDECIDED


def test_routh_table_of_known_polynomials():
    from study import routh

    def hurwitz(roots):
        a = np.real(np.poly(roots))[::-1].copy()  # ascending, monic
        w = np.empty(len(a) // 2 + 2)
        return routh.hurwitz(a, w, w.copy())

    assert hurwitz([-1.0, -2.0, -3.0 + 4j, -3.0 - 4j, -100.0])
    assert not hurwitz([-1.0, 0.5, -2.0])
    assert not hurwitz([-1.0, 0.01 + 3j, 0.01 - 3j])
    assert not hurwitz([-1.0, 3j, -3j])  # on the axis: not in the open half-plane
    H = np.triu(np.random.default_rng(1).normal(size=(6, 6)), -1)
    P = np.empty((7, 7))
    assert np.allclose(routh.charpoly(H, 0.5, P)[::-1], np.poly(H + 0.5 * np.eye(6)), rtol=1e-10, atol=1e-10)


def test_routh_verdicts_hold_for_other_pade_orders_and_drives(model):
    """The check balances each matrix (the Pade realisation's entries reach 1 / Td^order): the eigenvalues'
    verdicts at Pade orders up to 9 (a 23 x 23 loop, whose norm is 1e13 unbalanced), and on drives whose
    parameters span decades."""
    from study.model_spec import with_plant

    rng = np.random.default_rng(13)
    g = np.array(PAPER_GAINS)
    for order in (1, 3, 7, 9):
        for variant in ("pi", "parallel", "feedback", "series"):
            G = g * rng.uniform(0.0, 3.0, size=(400, 4))
            expected = linear.max_real_poles(model.plant, variant, G, order) < 0
            assert np.array_equal(linear.stable_mask(model.plant, variant, G, order), expected), (order, variant)
    for _ in range(20):
        drive = with_plant(model, **{name: getattr(model.plant, name) * 10 ** rng.uniform(-1.0, 1.0)
                                     for name in ("Jm", "Jl", "bm", "bl", "k", "b", "Td", "Tc")})
        for variant in ("pi", "parallel", "feedback", "series"):
            G = g * 10 ** rng.uniform(-2.0, 1.0, size=(100, 4))
            expected = linear.max_real_poles(drive.plant, variant, G) < 0
            assert np.array_equal(linear.stable_mask(drive.plant, variant, G), expected), variant

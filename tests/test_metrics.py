"""SPEC section 7 metrics on responses with closed forms."""

import math

import numpy as np
import pytest

from study.metrics import step_metrics

T = 5.0


def first_order(tau, n=4001):
    t = np.linspace(0.0, T, n)
    return t, 1 - np.exp(-t / tau), np.exp(-t / tau) / tau


@pytest.mark.parametrize("tau", [0.2, 0.5, 1.0])
def test_first_order_lag_integrals_and_times(tau):
    m = step_metrics(*first_order(tau), r0=1.0)
    x = T / tau
    assert m["itae"] == pytest.approx(tau**2 * (1 - math.exp(-x) * (1 + x)), rel=1e-9)
    assert m["iae"] == pytest.approx(tau * (1 - math.exp(-x)), rel=1e-9)
    assert m["ise"] == pytest.approx(tau / 2 * (1 - math.exp(-2 * x)), rel=1e-9)
    assert m["itse"] == pytest.approx(tau**2 / 4 * (1 - math.exp(-2 * x) * (1 + 2 * x)), rel=1e-9)
    assert m["rise_time_s"] == pytest.approx(tau * math.log(9), abs=1e-9)
    assert m["overshoot_pct"] == 0.0
    assert m["steady_state_error"] == pytest.approx(math.exp(-x), rel=1e-12)
    if math.exp(-x) <= 0.02:
        assert m["settled"] and m["settling_time_s"] == pytest.approx(tau * math.log(50), abs=1e-9)
    else:
        assert not m["settled"] and m["settling_time_s"] is None


def second_order(zeta, wn, n=20001):
    t = np.linspace(0.0, T, n)
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + phi)
    dy = wn / math.sqrt(1 - zeta**2) * np.exp(-zeta * wn * t) * np.sin(wd * t)
    return t, y, dy


@pytest.mark.parametrize("zeta,wn", [(0.3, 8.0), (0.6, 5.0), (0.1, 20.0)])
def test_second_order_overshoot_and_peak(zeta, wn):
    m = step_metrics(*second_order(zeta, wn), r0=1.0)
    os_pct = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert m["overshoot_pct"] == pytest.approx(os_pct, abs=1e-6)
    assert m["peak_time_s"] == pytest.approx(math.pi / (wn * math.sqrt(1 - zeta**2)), abs=1e-6)


def test_second_order_rise_time_by_root_finding():
    zeta, wn = 0.6, 5.0
    t, y, dy = second_order(zeta, wn)
    m = step_metrics(t, y, dy)
    from scipy.optimize import brentq

    def f(tt, lvl):
        wd = wn * math.sqrt(1 - zeta**2)
        return 1 - math.exp(-zeta * wn * tt) / math.sqrt(1 - zeta**2) * math.sin(wd * tt + math.acos(zeta)) - lvl

    tp = math.pi / (wn * math.sqrt(1 - zeta**2))
    tr = brentq(f, 1e-9, tp, args=(0.9,), xtol=1e-14) - brentq(f, 1e-9, tp, args=(0.1,), xtol=1e-14)
    assert m["rise_time_s"] == pytest.approx(tr, abs=1e-8)


def test_amplitude_scales_integrals_not_times():
    t, y, dy = first_order(0.5)
    m1, m2 = step_metrics(t, y, dy, 1.0), step_metrics(t, 2 * y, 2 * dy, 2.0)
    assert m2["itae"] == pytest.approx(2 * m1["itae"], rel=1e-12)
    assert m2["ise"] == pytest.approx(4 * m1["ise"], rel=1e-12)
    assert m2["rise_time_s"] == pytest.approx(m1["rise_time_s"], abs=1e-12)


def test_never_rising_response_has_null_rise_and_settling():
    t = np.linspace(0, T, 101)
    m = step_metrics(t, 0.05 * np.ones_like(t), np.zeros_like(t))
    assert m["rise_time_s"] is None and m["settling_time_s"] is None and not m["settled"]
    assert m["itae"] == pytest.approx(0.95 * T**2 / 2, rel=1e-12)

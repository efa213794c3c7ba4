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


def _pieces(t, y, dy, ddy, quintic):
    """The accumulator over a sampled curve, with quintic pieces (curvatures given) or cubic ones."""
    from study import accumulator as ac
    from study.metrics import from_accumulator
    acc = np.zeros(ac.N_ACC)
    ac.acc_init(acc)
    acc[ac.I_WMAX] = y[0]
    acc[ac.I_TPEAK] = t[0]
    for i in range(len(t) - 1):
        if quintic:
            ac.accumulate(acc, t[i], t[i + 1], y[i], y[i + 1], dy[i], dy[i + 1], ddy[i], ddy[i + 1], 1.0)
        else:
            ac.accumulate_cubic(acc, t[i], t[i + 1], y[i], y[i + 1], dy[i], dy[i + 1], 1.0)
    acc[ac.I_EEND] = 1.0 - y[-1]
    return from_accumulator(acc, 1.0)


def test_quintic_pieces_converge_as_h6_where_cubic_ones_converge_as_h4():
    """The exact engine's pieces of wl (values, slopes, curvatures): the integrals' interpolation error falls
    from h^4 to h^6, and the overshoot, rise and peak time come from the quintic as well."""
    zeta, wn = 0.3, 8.0
    wd = wn * math.sqrt(1 - zeta**2)
    tp = math.pi / wd
    os_pct = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    from scipy.integrate import quad
    fine = step_metrics(*second_order(zeta, wn, n=200001), r0=1.0)  # the cubic at h = 2.5e-5: error ~1e-16
    zeros = [(k * math.pi - math.acos(zeta)) / wd for k in range(1, 40)]  # of the error, where |e| kinks
    ref = quad(lambda tt: tt * abs(1 - second_order_value(zeta, wn, tt)), 0, T, limit=400, epsabs=1e-15,
               points=[z for z in zeros if z < T])[0]
    assert fine["itae"] == pytest.approx(ref, rel=1e-10)
    errs = {}
    for n in (101, 201):  # h = 0.05 and 0.025 s: 20 and 40 pieces a period of the oscillation
        t = np.linspace(0.0, T, n)
        _, y, dy = second_order(zeta, wn, n)
        ddy = wn / math.sqrt(1 - zeta**2) * np.exp(-zeta * wn * t) * (wd * np.cos(wd * t) - zeta * wn * np.sin(wd * t))
        q, c = _pieces(t, y, dy, ddy, True), _pieces(t, y, dy, ddy, False)
        errs[n] = abs(q["itae"] - ref) / ref, abs(c["itae"] - ref) / ref
        assert q["overshoot_pct"] == pytest.approx(os_pct, abs=1e-6)
        assert q["peak_time_s"] == pytest.approx(tp, abs=1e-6)
    assert errs[101][0] < errs[101][1] / 30
    assert errs[101][1] / errs[201][1] == pytest.approx(16, rel=0.3)  # cubic: h^4
    assert errs[101][0] / errs[201][0] > 40  # quintic: h^6 (64)


def second_order_value(zeta, wn, tt):
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - math.exp(-zeta * wn * tt) / math.sqrt(1 - zeta**2) * math.sin(wd * tt + math.acos(zeta))




W_RIPPLE = 2 * math.pi * 40  # rad/s


@pytest.mark.parametrize("A,v,phase", [(0.01, 0.0, 0.0), (-0.01, 0.0, 0.0), (0.01, 2.0, math.asin(0.8))])
def test_a_piece_that_turns_and_crosses_no_level(A, v, phase):
    """One quintic piece of wl through the values, slopes and curvatures of a ripple ``0.5 + v t + A cos(w (t -
    tc))`` that turns in the piece's middle (a peak, a dip, the peak of a rising ripple), every level of SPEC
    section 7 outside its values (accumulator._add_turns): its extremes at its turn and its end (its start
    belongs to the piece before), its integrals those of the curve itself."""
    from scipy.integrate import quad
    from scipy.optimize import minimize_scalar

    from study import accumulator as ac

    r0, t0, H, w = 1.0, 0.3, 0.0015, W_RIPPLE
    t1 = t0 + H
    tc = t0 + 0.5 * H - phase / w  # where v = A w sin(w (t - tc)): the turn

    def f(t, d=0):
        return (0.5 + v * t if d == 0 else v if d == 1 else 0.0) + A * w**d * math.cos(w * (t - tc) + d * math.pi / 2)

    acc = np.zeros(ac.N_ACC)
    ac.acc_init(acc)
    acc[ac.I_WMIN] = np.inf  # the minimum is tracked from a load step on (mark_load_step)
    ac.accumulate(acc, t0, t1, f(t0), f(t1), f(t0, 1), f(t1, 1), f(t0, 2), f(t1, 2), r0)
    y0, y1, m0, m1 = f(t0), f(t1), H * f(t0, 1), H * f(t1, 1)
    p0, p1 = ac.bump(y0, y1, m0, m1, H * H * f(t0, 2), H * H * f(t1, 2))

    def y(s):
        return ac.herm5(s, y0, y1, m0, m1, p0, p1)

    s = np.linspace(0.0, 1.0, 2001)
    ys = np.array([y(v) for v in s])
    turns = np.nonzero(np.diff(np.sign(np.diff(ys))))[0] + 1
    assert len(turns) == 1 and 0.3 < s[turns[0]] < 0.7
    values = [y(1.0)]
    for i in turns:
        sign = -1.0 if ys[i] > ys[i - 1] else 1.0  # a maximum, or a minimum
        best = minimize_scalar(lambda v, sign=sign: sign * y(v), bounds=(s[i - 1], s[i + 1]), method="bounded",
                               options={"xatol": 1e-12})
        values.append(y(best.x))
    assert acc[ac.I_WMAX] == pytest.approx(max(values), abs=1e-14)
    assert acc[ac.I_WMIN] == pytest.approx(min(values), abs=1e-14)
    for slot, g in ((ac.I_ITAE, lambda v: (t0 + v * H) * abs(r0 - y(v))), (ac.I_IAE, lambda v: abs(r0 - y(v))),
                    (ac.I_ISE, lambda v: (r0 - y(v)) ** 2), (ac.I_ITSE, lambda v: (t0 + v * H) * (r0 - y(v)) ** 2)):
        assert acc[slot] == pytest.approx(H * quad(g, 0.0, 1.0, epsabs=0, epsrel=1e-13)[0], rel=1e-12)


def _ripple_piece(A, v, phase):
    """The piece of the test above: start, end, and the ripple ``f(t, d)`` (its d-th derivative)."""
    t0, H, w = 0.3, 0.0015, W_RIPPLE
    tc = t0 + 0.5 * H - phase / w

    def f(t, d=0):
        return (0.5 + v * t if d == 0 else v if d == 1 else 0.0) + A * w**d * math.cos(w * (t - tc) + d * math.pi / 2)

    return t0, t0 + H, f


@pytest.mark.parametrize("A,v,phase", [(0.01, 0.0, 0.0), (-0.01, 0.0, 0.0), (0.01, 2.0, math.asin(0.8))])
def test_a_calm_piece_is_integrated_whole_and_its_turn_is_no_extreme(A, v, phase):
    """The ripple's piece of the test above, below a peak already seen and with no minimum tracked, is calm
    (accumulator.is_calm): the peak and its time stay, and its integrals are those of the split path, which
    locates its turn first (accumulator._add_turns), to rounding."""
    from study import accumulator as ac

    r0 = 1.0
    t0, t1, f = _ripple_piece(A, v, phase)
    args = (t0, t1, f(t0), f(t1), f(t0, 1), f(t1, 1), f(t0, 2), f(t1, 2), r0)
    H = t1 - t0
    y0, y1, m0, m1 = f(t0), f(t1), H * f(t0, 1), H * f(t1, 1)
    p0, p1 = ac.bump(y0, y1, m0, m1, H * H * f(t0, 2), H * H * f(t1, 2))
    assert not ac.is_quiet(y0, y1, m0, m1, r0)  # it turns
    lo, hi = ac.piece_range(y0, y1, m0, m1, p0, p1)
    assert ac.is_calm(lo, hi, r0, 1.5, np.nan)
    assert not ac.is_calm(lo, hi, r0, 1.5, 0.3 * hi + 0.7 * lo)  # a tracked minimum within its range
    assert not ac.is_calm(lo, hi, r0, 0.3 * lo + 0.7 * hi, np.nan)  # a peak below its top
    calm, split = np.zeros(ac.N_ACC), np.zeros(ac.N_ACC)
    for acc in (calm, split):
        ac.acc_init(acc)
    calm[ac.I_WMAX], calm[ac.I_TPEAK] = 1.5, 0.1
    ac.accumulate(calm, *args)
    ac.accumulate(split, *args)  # its peak so far (0 at t = 0) is below the piece: the split path
    assert (calm[ac.I_WMAX], calm[ac.I_TPEAK]) == (1.5, 0.1)
    assert split[ac.I_WMAX] > 0.4
    for slot in (ac.I_ITAE, ac.I_IAE, ac.I_ISE, ac.I_ITSE):
        assert calm[slot] == pytest.approx(split[slot], rel=1e-15, abs=0)


def test_a_pieces_range_bounds_its_values_and_a_level_inside_it_is_never_calm():
    """accumulator.piece_range bounds every value of random quintic pieces (sampled finely), and a piece whose
    range holds a level of SPEC section 7 (r0, the band's edges, 10 % and 90 %) is not calm."""
    from study import accumulator as ac

    rng = np.random.default_rng(7)
    s = np.linspace(0.0, 1.0, 4001)
    r0 = 1.0
    levels = [r0, (1 - ac.BAND) * r0, (1 + ac.BAND) * r0, ac.RISE_LO * r0, ac.RISE_HI * r0]
    for _ in range(300):
        y0, y1 = rng.uniform(-0.5, 1.5, 2)
        m0, m1, p0, p1 = rng.normal(size=4) * 10.0 ** rng.uniform(-4, 0, 4)
        u = 1.0 - s
        ys = ((2 * s**3 - 3 * s**2 + 1) * y0 + (s**3 - 2 * s**2 + s) * m0 + (-2 * s**3 + 3 * s**2) * y1
              + (s**3 - s**2) * m1 + s * s * u * u * (u * p0 + s * p1))
        lo, hi = ac.piece_range(y0, y1, m0, m1, p0, p1)
        assert lo <= ys.min() and ys.max() <= hi
        if any(lo <= level <= hi for level in levels):
            assert not ac.is_calm(lo, hi, r0, np.inf, np.nan)


def test_metric_columns_are_from_accumulator_row_by_row():
    """metrics.metric_columns (evaluate()'s path) gives, row by row, from_accumulator's values (a response's),
    NaN where that says None: on accumulators with every crossing missing or present, diverged or not."""
    from study import accumulator as ac
    from study.metrics import from_accumulator, metric_columns

    rng = np.random.default_rng(3)
    n, r0 = 64, 1.3
    acc = rng.uniform(0.0, 2.0, size=(n, ac.N_ACC))
    acc[:, ac.I_EEND] = rng.normal(size=n) * 0.05  # settled (within 2 % of r0) or not
    for slot in (ac.I_T10, ac.I_T90, ac.I_TLAST):
        acc[rng.random(n) < 0.3, slot] = np.nan
    diverged, stable = rng.random(n) < 0.2, rng.random(n) < 0.8
    cols = metric_columns(acc, r0, diverged, stable)
    for i in range(n):
        row = from_accumulator(acc[i], r0, diverged=bool(diverged[i]), stable=bool(stable[i]))
        assert list(row) == list(cols)
        for k, v in row.items():
            if v is None:
                assert np.isnan(cols[k][i])
            else:
                assert cols[k][i] == v and type(v) is (bool if k in ("stable", "settled") else float)


def test_a_levels_crossing_in_a_piece_is_its_root_to_the_rounding():
    """accumulator._herm_root on quintic pieces around a crossing (sines over one 1.5 ms step): the root of the
    piece, as scipy's brentq finds it to 1e-15, within the tolerance; a crossing at the bracket's end is that end."""
    from scipy.optimize import brentq

    from study import accumulator as ac

    rng = np.random.default_rng(5)
    H, worst, n = 0.0015, 0.0, 0
    while n < 300:
        A, w, ph = rng.uniform(0.01, 0.3), rng.uniform(2.0, 60.0), rng.uniform(0.0, 2 * np.pi)
        t0 = (np.pi * rng.integers(1, 5) - ph) / w - rng.uniform(0.01, 0.99) * H
        y = [1.0 + A * np.sin(w * t + ph) for t in (t0, t0 + H)]
        m = [H * A * w * np.cos(w * t + ph) for t in (t0, t0 + H)]
        c = [-H * H * A * w * w * np.sin(w * t + ph) for t in (t0, t0 + H)]
        p0, p1 = ac.bump(y[0], y[1], m[0], m[1], c[0], c[1])
        coef = (y[0], y[1], m[0], m[1], p0, p1)
        if (1.0 - y[0]) * (1.0 - y[1]) >= 0.0:
            continue
        n += 1
        got = ac._herm_root(0.0, 1.0, ac.herm5(0.0, *coef) - 1.0, ac.herm5(1.0, *coef) - 1.0, 1.0, *coef)
        ref = brentq(lambda s, k=coef: ac.herm5(s, *k) - 1.0, 0.0, 1.0, xtol=1e-15, rtol=8.9e-16)
        # near the root the quintic is known to its rounding, about 2e-16 over a slope of 1e-3 at least here
        noise = 4e-16 / abs(ac._herm5_d(ref, *coef))
        worst = max(worst, abs(got - ref) / (ac.ROOT_TOL + noise))
    assert worst <= 1.0
    coef = (0.2, 1.0, 0.9, 0.1, 0.0, 0.0)  # y(1) is the level: the root is the bracket's end
    assert ac._herm_root(0.0, 1.0, 0.2 - 1.0, 0.0, 1.0, *coef) == 1.0

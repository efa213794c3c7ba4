"""The CasADi model's numeric outputs against SPEC section 5, written out by hand."""

import numpy as np
import pytest

from study.plant import controller_rows, param_vector

WM, XI = 0, 4  # state indices: wm, wl, theta_d, theta_b, xi, q


def _expected(variant, G, Tc):
    """Rows of a = y - (kd/Tc) w and b = (kd/Tc) w in (x, r), with u = y + kd dw/dt and e = r - wm."""
    n = G.shape[0]
    kp, ki, kp1, kd1 = G.T
    # y = ye * e + yi * xi + ym * wm; w = we * e + wmw * wm; kd
    zero = np.zeros(n)
    ye, yi, ym, we, wmw, kd = {
        "pi": (kp, ki, zero, zero, zero, zero),
        "parallel": (kp + kp1, ki, zero, np.ones(n), zero, kd1),
        "feedback": (kp, ki, -kp1, zero, np.ones(n), -kd1),
        "series": (kp1 * kp + kd1 * ki, kp1 * ki, zero, kp, zero, kd1),
    }[variant]
    g = kd / Tc
    Ca, Cb = np.zeros((n, 6)), np.zeros((n, 6))
    Ca[:, WM] = -ye + ym - g * (-we + wmw)
    Ca[:, XI] = yi
    Cb[:, WM] = g * (-we + wmw)
    return Ca, ye - g * we, Cb, g * we


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
@pytest.mark.parametrize("backlash_model", ["none", "physical"])
def test_controller_rows_are_specs_controller(model, variant, backlash_model):
    G = np.random.default_rng(5).uniform(0.1, 100.0, (7, 4))
    p = param_vector(model.plant, 0.01)
    got = controller_rows(backlash_model, variant, p, G)
    for name, g, e in zip(("Ca", "Da", "Cb", "Db"), got, _expected(variant, G, model.plant.Tc)):
        assert g.shape == e.shape, name
        np.testing.assert_allclose(g, e, rtol=1e-14, atol=1e-12, err_msg=name)


def test_controller_rows_of_one_gain_set_are_its_row_of_many(model):
    G = np.random.default_rng(6).uniform(0.1, 100.0, (5, 4))
    p = param_vector(model.plant, 0.01)
    many = controller_rows("physical", "series", p, G)
    for i in range(G.shape[0]):
        one = controller_rows("physical", "series", p, G[i])
        for a, b in zip(one, many):
            assert np.array_equal(a[0], b[i])

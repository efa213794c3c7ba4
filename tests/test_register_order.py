"""bench/register_order.py measures how long a step a higher-order register allows: its quintic must be the
exact engine's register, or its septic figures (README, "Measured and not built: a septic register") would
say nothing about the engine."""

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench"))

from register_order import INTEGRALS, Loop  # noqa: E402

import study  # noqa: E402
from study.discretise import hermite_matrix  # noqa: E402


def test_the_hermite_matrix_interpolates_the_derivatives_at_both_ends():
    # discretise.hermite_matrix serves the engine's quintic (n = 2) and the script's septic (n = 3)
    rng = np.random.default_rng(3)
    for n in (2, 3):  # (the septic's matrix is an 8 x 8 inverse: its rounding is some 1e-12)
        d = rng.normal(size=2 * n + 2)
        p = np.polynomial.Polynomial(hermite_matrix(n) @ d)
        for i in range(n + 1):
            dp = p.deriv(i) if i else p
            assert dp(0.0) == pytest.approx(d[i], rel=1e-10, abs=1e-10)
            assert dp(1.0) == pytest.approx(d[n + 1 + i], rel=1e-10, abs=1e-10)


@pytest.mark.parametrize("damped", [False, True])
def test_its_quintic_register_is_the_engines(damped):
    # Table 3's gains, and a lightly damped gain set within +-30 % of them, whose register error is 8.1e-7
    # against the oracle at the engine's step (the script's default draw, seed 7)
    model = study.load_model()
    Td = model.plant.Td
    horizon = math.floor(5.0 / Td + 1e-9) * Td
    scale = np.random.default_rng(7).uniform(0.7, 1.3, (3, 4))[2] if damped else 1.0
    gains = np.array(model.published_gains) * scale
    engine = study.simulate(model, variant="pi", gains=gains, backlash_model="none", horizon=horizon,
                            trajectory=False).metrics
    quintic = Loop(model, "pi", gains, Td / 4, 2).run(horizon)
    septic = Loop(model, "pi", gains, Td / 4, 3).run(horizon)
    for k in INTEGRALS:  # apart by the engine's own curve of wl (2.4e-9 for the damped set), not its register
        assert abs(quintic[k] / engine[k] - 1.0) < 1e-8, k
    if damped:  # there the register's error is far above the agreement: the orders are told apart
        assert max(abs(septic[k] / engine[k] - 1.0) for k in INTEGRALS) > 1e-7

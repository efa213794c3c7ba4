"""The slow step's Taylor series (``kernel.series``) against the exact step map ``expm(M h)``.

The series stops at the state's own degree (two negligible terms in a row),
never past the slot's: these tests check that what it sums over a whole step
is the exact map, for states that excite the play's stiff mode and for states
where it has died out, and that stopping early happens where it should.
"""

import numpy as np
import pytest
import scipy.linalg

from study import kernel
from study.discretise import NC, TAYLOR_TOL
from study.engine import kernel_inputs
from study.scenario import Scenario

N = kernel.NX
IA, IB, IC = N, N + NC, N + 2 * NC
PLAY = 1  # mode slot of the play (mode 0)


@pytest.fixture(scope="module")
def maps(model):
    M, S, _ = kernel_inputs(model, Scenario(variant="pi", backlash_model="physical"), np.array([model.published_gains]))
    return M, S.h


def _augmented(M, s, h):
    """The augmented matrix of slot s, as study.discretise builds it: state, two moving quintics, 1."""
    A = np.zeros((kernel.NZ, kernel.NZ))
    A[:N, :N] = M.A[s]
    A[:N, IA] = M.B[s, :, 0]
    A[:N, IB] = M.B[s, :, 1]
    A[:N, IC] = M.c[s]
    shift = np.diag(np.arange(1.0, NC), 1) / h
    A[IA:IB, IA:IB] = shift
    A[IB:IC, IB:IC] = shift
    return A


def _state(rng, stiff: bool):
    """A state near a switch: speeds ~1 rad/s, angles ~1e-3 rad, inputs ~1 N m; theta_b = theta_d unless stiff."""
    z = np.zeros(kernel.NZ)
    z[:N] = rng.normal(size=N) * np.array([1.0, 1.0, 1e-3, 1e-3, 1e-2, 1.0])
    if not stiff:
        z[3] = z[2]  # theta_d - theta_b = 0: the play's stiff mode not excited
    z[IA:IB] = rng.normal(size=NC) * np.array([1.0, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5])
    z[IB:IC] = rng.normal(size=NC) * np.array([1.0, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5])
    z[IC] = 1.0
    return z


@pytest.mark.parametrize("slot", [0, 1, 2])
@pytest.mark.parametrize("stiff", [True, False])
def test_the_series_over_a_step_is_the_exact_map(maps, slot, stiff):
    M, h = maps
    E = scipy.linalg.expm(_augmented(M, slot, h) * h)
    rng = np.random.default_rng(7 + slot)
    X = np.zeros((int(M.K.max()) + 1, N))
    for _ in range(20):
        z = _state(rng, stiff)
        K = kernel.series(M.A, M.B, M.c, M.K, slot, z, h, X)
        assert 1 <= K <= M.K[slot]
        x1 = X[:K + 1].sum(axis=0)
        exact = (E @ z)[:N]
        # absolute, in the scale of z (>= 1: it holds the constant), as the series' tolerance is
        assert np.max(np.abs(x1 - exact)) <= 10 * TAYLOR_TOL * np.max(np.abs(z)), (K, x1 - exact)


def test_the_series_stops_early_once_the_plays_stiff_mode_has_died_out(maps):
    M, h = maps
    rng = np.random.default_rng(3)
    X = np.zeros((int(M.K.max()) + 1, N))
    quiet = [kernel.series(M.A, M.B, M.c, M.K, PLAY, _state(rng, stiff=False), h, X) for _ in range(20)]
    stiff = [kernel.series(M.A, M.B, M.c, M.K, PLAY, _state(rng, stiff=True), h, X) for _ in range(20)]
    assert max(quiet) < M.K[PLAY] - 5  # the slot's degree (27) is set by the stiff mode alone
    assert min(stiff) > max(quiet)


@pytest.mark.parametrize("K", [0, 1, 2, 5, 13, 16, 30, 33])
def test_the_sampled_search_takes_each_point_as_newton_does(K):
    """``kernel._poly_at`` runs the search's nine points as SIMD vectors; each point's value and slope must be the
    bits that ``kernel._poly_fd`` (the root polish) gives it alone, so that a bracket holds for both."""
    rng = np.random.default_rng(K)
    coef = np.zeros(40)
    coef[:K + 1] = rng.normal(size=K + 1) * 3.0 ** -np.arange(K + 1)
    pts = np.full(3 * kernel.PTS, np.nan)
    pts[:kernel.N_SAMPLES + 1] = np.sort(rng.uniform(-0.2, 1.2, kernel.N_SAMPLES + 1))
    kernel._poly_at(coef, K, pts)
    for q in range(kernel.N_SAMPLES + 1):
        v, d = kernel._poly_fd(coef, K, pts[q])
        assert (pts[kernel.PTS + q], pts[2 * kernel.PTS + q]) == (v, d), q

"""Linearisation of the contact-mode loop for python-control: poles, margins, Bode.

In contact the backlash adds only a constant offset, so the loop's dynamics
are those of the ``none`` model (SPEC section 3). Its matrices come from the
CasADi model (:func:`study.plant.mode_matrices`); the transport delay, exact
in time simulation, is replaced here by a Pade approximant of stated order.
The gear-play position ``theta_b`` is constant in contact and is left out.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy.linalg import lapack, matrix_balance

from . import routh
from .jitcache import njit
from .memo import last_result
from .plant import controller_rows, mode_matrices, param_vector, stacked_controller_rows

if TYPE_CHECKING:  # python-control takes 1.5 s to import: only the functions that build its systems load it
    import control as ct

PADE_ORDER = 5
KEEP = np.array([0, 1, 2, 4, 5])  # wm, wl, theta_d, xi, q (theta_b is constant in contact)
KEEP.setflags(write=False)


def _contact(plant, variant, gains):
    p = param_vector(plant, 0.0)
    mm = mode_matrices("none", variant, p)[1]
    Ca, Da, Cb, Db = controller_rows("none", variant, p, np.asarray(gains, float)[None, :])
    A = mm.A[np.ix_(KEEP, KEEP)]
    B = mm.B[KEEP]
    e = mm.e[KEEP]
    return A, B, e, Ca[0][KEEP], Da[0], Cb[0][KEEP], Db[0], mm


def pade_coefficients(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of the (order, order) Pade approximant of ``exp(-s)``, highest power first.

    The closed form ``den_k = (2n - k)! n! / ((2n)! k! (n - k)!)`` for the
    coefficient of ``s^k``, and ``num_k = (-1)^k den_k`` (what
    ``control.pade(1, n)`` returns, normalised to a monic denominator; a test
    checks it). Written out so that the stability test, which every
    simulation runs, does not import python-control.
    """
    n = int(order)
    den = np.array([math.factorial(2 * n - k) * math.factorial(n)
                    / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k)) for k in range(n + 1)])
    num = den * (-1.0) ** np.arange(n + 1)
    return num[::-1] / den[-1], den[::-1] / den[-1]


@lru_cache(maxsize=16)
def _pade_unit(order: int):
    """Controllable canonical realisation of the unit delay's approximant."""
    num, den = pade_coefficients(order)
    n = order
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    D = np.array([[num[0]]])
    C = (num[1:] - num[0] * den[1:])[None, :]
    return A, B, C, D


def _pade_ss(Td: float, order: int):
    # realise the approximant of a unit delay, then scale time: the coefficients of
    # exp(-Td s) itself span many decades and their realisation is ill-conditioned
    A, B, C, D = _pade_unit(order)
    return A / Td, B / Td, C, D


def loop_statespace(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> ct.StateSpace:
    """The closed loop from ``r`` to ``(wl, wm, Tm)`` with the delay by Pade(``pade_order``).

    Returns
    -------
    control.StateSpace
        Inputs ``r``; outputs ``wl``, ``wm``, ``Tm``; states named.
    """
    import control as ct

    A, B, e, Ca, Da, Cb, Db, _ = _contact(plant, variant, gains)
    n = A.shape[0]
    names = ["wm", "wl", "theta_d", "xi", "q"]
    plant_sys = ct.ss(
        A, np.column_stack([B, e]),
        np.vstack([Ca, Cb, np.eye(n)[1], np.eye(n)[0], np.eye(n)[4]]),
        np.array([[0, 0, Da], [0, 0, Db], [0, 0, 0], [0, 0, 0], [0, 1, 0]]),
        inputs=["Ua", "Ub", "r"], outputs=["a", "b", "wl", "wm", "Tm"], states=names, name="loop",
    )
    Ap, Bp, Cp, Dp = _pade_ss(plant.Td, pade_order)
    da = ct.ss(Ap, Bp, Cp, Dp, inputs="a", outputs="Ua", name="delay_a")
    db = ct.ss(Ap, Bp, Cp, Dp, inputs="b", outputs="Ub", name="delay_b")
    return ct.interconnect([plant_sys, da, db], inputs="r", outputs=["wl", "wm", "Tm"])


def loop_matrices(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> np.ndarray:
    """Closed-loop state matrices of :func:`loop_statespace` for gain sets ``gains`` (n, 4), stacked.

    Assembled directly, so that one batched ``eigvals`` call serves a GA
    population; a test checks their eigenvalues against python-control's poles.
    """
    parts = _loop_parts(plant, variant, pade_order)
    Ca, Cb = _gain_rows(parts, variant, gains)
    return _assemble(parts, Ca, Cb)


def _gain_rows(parts: _LoopParts, variant: str, gains, rows=None):
    """The rows of ``a`` and ``b`` of gain sets ``gains`` on every state (:func:`study.plant.controller_rows`), for
    the plant of the loop's ``parts``: ``rows`` if given (see :func:`stable_mask`)."""
    if rows is not None:
        return rows
    C, _D = stacked_controller_rows("none", variant, parts.p, gains)
    n = C.shape[0] // 2
    return C[:n], C[n:]


def _assemble(parts: _LoopParts, Ca: np.ndarray, Cb: np.ndarray | None) -> np.ndarray:
    """The loop matrices of rows ``Ca``, ``Cb`` (m, 6): the plant (``KEEP``), then the delays of ``a`` and of
    ``b`` (without ``b``'s when ``Cb`` is None: the loop without that undriven block)."""
    return _stack(parts.fixed, parts.B, parts.Bp, parts.Dp, KEEP, Ca, Ca if Cb is None else Cb, Cb is not None)


@njit(nogil=True)
def _b_undriven(Cb, keep):
    """Does no gain set's row of ``b`` (m, 6) touch the loop's states ``keep``? Then b's delay is undriven."""
    for q in range(Cb.shape[0]):
        for j in keep:
            if Cb[q, j] != 0.0:  # NaN too: driven
                return False
    return True


@njit(nogil=True)
def _stack(fixed, B, Bp, Dp, keep, Ca, Cb, with_b):
    """:func:`_assemble`'s matrices, allocated here (``Cb`` unused unless ``with_b``)."""
    n, npd = B.shape[0], Bp.shape[0]
    size = n + 2 * npd if with_b else n + npd
    out = np.empty((Ca.shape[0], size, size))
    _assemble_into(fixed, B, Bp, Dp, keep, Ca, Cb, with_b, out)
    return out


@njit(nogil=True)
def _assemble_into(fixed, B, Bp, Dp, keep, Ca, Cb, with_b, out):
    """``out[q]``: the gain-free entries ``fixed``, then the drive of the plant's states through the delays'
    direct terms ``Dp B (a, b)`` and the delays' inputs ``Bp a``, ``Bp b`` (rows ``Ca[q]``, ``Cb[q]`` on ``keep``)."""
    n, npd, size = B.shape[0], Bp.shape[0], out.shape[1]
    for q in range(out.shape[0]):
        A = out[q]
        A[:, :] = fixed[:size, :size]
        for j in range(n):
            ca, cb = Ca[q, keep[j]], Cb[q, keep[j]]
            for i in range(n):
                drive = B[i, 0] * ca + B[i, 1] * cb if with_b else B[i, 0] * ca
                A[i, j] += Dp * drive
            for i in range(npd):
                A[n + i, j] = Bp[i] * ca
                if with_b:
                    A[n + npd + i, j] = Bp[i] * cb


class _LoopParts(NamedTuple):
    """What the loop matrices take from the plant alone: the parameters, the contact mode's ``A`` and ``B``
    (``KEEP``), the delay's realisation (``Ap``, ``Bp`` column, ``Dp``), the gain-free entries (``fixed``) and
    the balancing of the gain-free entries, with and without ``b``'s delay (``scale``, ``scale_a``: powers of 2,
    ``scipy.linalg.matrix_balance``), from which the pole check's own balancing of each matrix starts."""

    p: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Ap: np.ndarray
    Bp: np.ndarray
    Dp: float
    fixed: np.ndarray
    scale: np.ndarray
    scale_a: np.ndarray


@last_result  # the same plant object as the last call's: without the cache's hashing of it (most of its 1 us)
@lru_cache(maxsize=64)
def _loop_parts(plant, variant: str, pade_order: int) -> _LoopParts:
    p = param_vector(plant, 0.0)
    mm = mode_matrices("none", variant, p)[1]
    A, B = mm.A[np.ix_(KEEP, KEEP)], mm.B[KEEP]
    Ap, Bp, Cp, Dp = _pade_ss(plant.Td, pade_order)
    n, npd = A.shape[0], Ap.shape[0]
    fixed = np.zeros((n + 2 * npd, n + 2 * npd))
    fixed[:n, :n] = A
    fixed[:n, n:n + npd] = B[:, :1] @ Cp
    fixed[:n, n + npd:] = B[:, 1:2] @ Cp
    fixed[n:n + npd, n:n + npd] = Ap
    fixed[n + npd:, n + npd:] = Ap
    scale = matrix_balance(fixed, permute=False, separate=True)[1][0]
    scale_a = matrix_balance(fixed[:n + npd, :n + npd], permute=False, separate=True)[1][0]
    parts = _LoopParts(p, A, B, Ap, np.ascontiguousarray(Bp[:, 0]), float(Dp[0, 0]), fixed, scale, scale_a)
    for a in (p, A, B, Ap, parts.Bp, fixed, scale, scale_a):
        a.setflags(write=False)  # cached: shared by every call
    return parts


def loop_matrix(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> np.ndarray:
    """The closed-loop state matrix of one gain set (see :func:`loop_matrices`)."""
    return loop_matrices(plant, variant, gains, pade_order)[0]


def _loop_stack(plant, variant: str, gains, pade_order: int):
    """The loop matrices of gain sets ``gains``, their plant's parts, and whether no gain set drives the delay
    of ``b`` (then the matrices leave that block out: its poles are the Pade approximant's alone)."""
    parts = _loop_parts(plant, variant, pade_order)
    Ca, Cb = _gain_rows(parts, variant, gains)
    undriven = _b_undriven(Cb, KEEP)
    return _assemble(parts, Ca, None if undriven else Cb), parts, undriven


def max_real_poles(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> np.ndarray:
    """Largest real part of the contact-loop poles of many gain sets (shape (n, 4)) at once.

    Where no gain set drives the delay of ``b`` (variant ``pi`` has no ``b``
    output), its states form a block of their own, with the Pade
    approximant's poles: the eigenvalues are those of the rest and of that
    block (10 x 10 and a cached 5 x 5 instead of 15 x 15: two thirds of the time).
    """
    A, _parts, undriven = _loop_stack(plant, variant, gains, pade_order)
    rest = _max_real_eigenvalue(A)
    return np.maximum(rest, _pade_max_real(plant.Td, pade_order)) if undriven else rest


def stable_mask(plant, variant: str, gains, pade_order: int = PADE_ORDER, rows=None) -> np.ndarray:
    """SPEC's linear test for many gain sets (n, 4) at once: are all contact-loop poles in the open left
    half-plane? The same verdicts as ``max_real_poles(...) < 0``, from the Routh-Hurwitz test with a margin
    (:mod:`study.routh`); the eigenvalues settle the gain sets within that margin of the boundary.
    As in :func:`max_real_poles`, ``pi``'s undriven delay block is tested apart: its poles are Pade's.

    ``rows``, optional: the gain sets' rows ``(Ca, Cb)`` of :func:`study.plant.controller_rows`, when the caller
    has them already (an engine's :class:`study.engine.Trace`). The controller's rows do not depend on the
    backlash model or its size (the controller is built before the plant, :func:`study.plant.symbolic_loop`),
    so an engine's rows for any model are the test's own; reusing them saves a simulation one CasADi call.
    """
    parts = _loop_parts(plant, variant, pade_order)
    Ca, Cb = _gain_rows(parts, variant, gains, rows)
    args = (parts.fixed, parts.B, parts.Bp, parts.Dp, KEEP, Ca, Cb, parts.scale, parts.scale_a, routh.SIGMA_REL)
    stable, decided, undriven = _stable_verdicts(*args)
    if not decided:  # a verdict UNDECIDED: within the margin of the boundary (rare: assembled again, kept)
        A, verdict, stable, _, _ = _assemble_verdicts(*args)
        near = np.flatnonzero(verdict == routh.UNDECIDED)
        stable[near] = _max_real_eigenvalue(A[near]) < 0.0
    if undriven and not _pade_max_real(plant.Td, pade_order) < 0.0:
        stable[:] = False
    return stable


@njit(nogil=True)
def _stable_verdicts(fixed, B, Bp, Dp, keep, Ca, Cb, scale, scale_a, sigma_rel):
    """:func:`_assemble_verdicts` without the matrices and the verdicts, which a call returns only when one is
    UNDECIDED: taking two arrays out to Python cost 1.3 of its 7 us for one gain set."""
    _A, _verdict, stable, decided, undriven = _assemble_verdicts(fixed, B, Bp, Dp, keep, Ca, Cb, scale, scale_a,
                                                                  sigma_rel)
    return stable, decided, undriven


@njit(nogil=True)
def _assemble_verdicts(fixed, B, Bp, Dp, keep, Ca, Cb, scale, scale_a, sigma_rel):
    """:func:`_loop_stack`'s loop matrices and their Routh verdicts (:func:`study.routh.verdicts`) in one call:
    returns the matrices, the verdicts, which are STABLE, whether none is UNDECIDED, and whether no gain set
    drives the delay of ``b``."""
    undriven = _b_undriven(Cb, keep)
    A = _stack(fixed, B, Bp, Dp, keep, Ca, Cb, not undriven)
    verdict = routh.verdicts(A, scale_a if undriven else scale, sigma_rel)
    return A, verdict, verdict == routh.STABLE, not np.any(verdict == routh.UNDECIDED), undriven


def _max_real_eigenvalue(A: np.ndarray) -> np.ndarray:
    """The largest real part of the eigenvalues of each matrix of the stack ``A`` (m, n, n).

    One matrix goes to LAPACK's ``dgeev`` directly: numpy's ``eigvals`` sets up
    its stacked call for 8 of its 20 us (10 x 10); the same routine, the same bits.
    """
    if A.shape[0] == 1:
        wr, _wi, _vl, _vr, info = lapack.dgeev(np.asfortranarray(A[0]), compute_vl=0, compute_vr=0, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError("Eigenvalues did not converge")
        return wr.max(keepdims=True)
    return np.linalg.eigvals(A).real.max(axis=1)


@lru_cache(maxsize=16)
def _pade_max_real(Td: float, order: int) -> float:
    """Largest real part of the poles of the delay's Pade approximant, 1/s."""
    return float(np.linalg.eigvals(_pade_ss(Td, order)[0]).real.max())


def poles(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> np.ndarray:
    """Closed-loop poles of the contact-mode loop (delay by Pade), rad/s."""
    return np.linalg.eigvals(loop_matrix(plant, variant, gains, pade_order))


def is_stable(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> bool:
    """All poles of the linearised contact loop in the open left half-plane."""
    return bool(np.max(poles(plant, variant, gains, pade_order).real) < 0.0)


def open_loop(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> ct.StateSpace:
    """The loop broken at the motor-speed measurement, for margins and Nyquist.

    Input: the measured motor speed fed to the controller (``wm_meas``);
    output: the motor speed ``wm``. The loop gain is ``L = -wm/wm_meas``, so
    that the closed loop is ``feedback(L)`` with negative feedback.
    """
    import control as ct

    A, B, e, Ca, Da, Cb, Db, _ = _contact(plant, variant, gains)
    # the controller sees e = r - wm_meas: move the wm column of (Ca, Cb) onto an input
    ca_m, cb_m = Ca[0], Cb[0]
    Ca2, Cb2 = Ca.copy(), Cb.copy()
    Ca2[0] = 0.0
    Cb2[0] = 0.0
    n = A.shape[0]
    plant_sys = ct.ss(
        A, np.column_stack([B, np.zeros(n)]), np.vstack([Ca2, Cb2, np.eye(n)[0]]),
        np.array([[0, 0, ca_m], [0, 0, cb_m], [0, 0, 0]]),
        inputs=["Ua", "Ub", "wm_meas"], outputs=["a", "b", "wm"], name="open",
    )
    Ap, Bp, Cp, Dp = _pade_ss(plant.Td, pade_order)
    da = ct.ss(Ap, Bp, Cp, Dp, inputs="a", outputs="Ua", name="delay_a")
    db = ct.ss(Ap, Bp, Cp, Dp, inputs="b", outputs="Ub", name="delay_b")
    sys = ct.interconnect([plant_sys, da, db], inputs="wm_meas", outputs="wm")
    return -sys


def margins(plant, variant: str, gains, pade_order: int = PADE_ORDER) -> dict:
    """Gain margin (dB), phase margin (deg), crossover frequencies, delay margin (s), sensitivity peak ``Ms``.

    One ``control.stability_margins(..., returnall=True)`` serves them all: the
    gain and phase margins are the crossings python-control itself reports
    without ``returnall`` (gain margin closest to 0 dB, phase margin smallest in
    size), the delay margin needs every gain crossover (:func:`_delay_margin`).
    """
    import control as ct

    GM, PM, SM, w180, wc, _ws = (np.atleast_1d(np.asarray(v, dtype=float))
                                 for v in ct.stability_margins(open_loop(plant, variant, gains, pade_order),
                                                               returnall=True))
    gm, wpc = float("inf"), float("nan")
    if GM.size and not np.isinf(GM).all():
        with np.errstate(divide="ignore"):
            i = int(np.argmin(np.abs(np.log(GM))))
        gm, wpc = GM[i], w180[i]
    pm, wgc = float("inf"), float("nan")
    if PM.size:
        j = int(np.argmin(np.abs(PM)))
        pm, wgc = PM[j], wc[j]
    sm = float(SM.min()) if SM.size else float("inf")
    gm_db = float(20 * np.log10(gm)) if np.isfinite(gm) and gm > 0 else float("inf")
    return {
        "gain_margin_db": gm_db, "phase_margin_deg": float(pm),
        "phase_crossover_rad_s": float(wpc), "gain_crossover_rad_s": float(wgc),
        "delay_margin_s": _delay_margin(PM, wc), "sensitivity_peak": float(1.0 / sm) if sm > 0 else float("inf"),
    }


def _delay_margin(pm: np.ndarray, wgc: np.ndarray) -> float:
    """The smallest extra delay that destabilises: min over the gain crossovers of ``(PM mod 360) / w``, s.

    Each crossover's phase margin taken in [0, 360) deg: a crossover with a
    negative margin of a stable loop (phase lead) still needs a positive delay.
    """
    ok = np.isfinite(pm) & (wgc > 0)
    return float(np.min(np.deg2rad(np.mod(pm[ok], 360.0)) / wgc[ok])) if ok.any() else float("inf")

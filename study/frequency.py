"""Frequency responses of the contact-mode loop with the transport delay exact (``exp(-j w Td)``, no Pade).

Two cuts of the loop (SPEC sections 2-5):

- at the motor-speed measurement, the cut of :func:`study.linear.open_loop`
  (which replaces the delay by a Pade approximant): :func:`open_loop_frd`
  returns python-control's ``FrequencyResponseData`` and :func:`margins` the
  gain and phase margins, crossovers, delay margin and sensitivity peak ``Ms``
  from it;
- as the backlash nonlinearity sees it: :func:`twist_response` is ``H(jw)``,
  the twist ``theta_d`` across the play produced by a transmitted torque
  ``Ts`` injected into the loop with the gear disengaged (controller,
  actuator lag and exact delay included), and :func:`backlash_loop_response`
  is ``G(jw) = -H(jw) (k + j w c)``, the loop from the dead-zone output (rad)
  back to its input ``theta_d``. With the dead-zone gain ``N = 1`` (gear in
  contact) ``1 + G = 0`` is the contact loop's characteristic equation.

Each mode of :func:`study.plant.mode_matrices` is ``dx/dt = A x + B U + e r +
f0`` with ``U = (a(t - Td), b(t - Td))`` and ``(a, b) = C x + D r`` the
controller rows (:func:`study.plant.controller_rows`); in the frequency domain
the delay multiplies ``B`` by ``exp(-j w Td)``, so a response at ``w`` is one
complex linear solve of ``(j w I - A - exp(-j w Td) B C)``. Frequencies in
rad/s throughout.
"""

from __future__ import annotations

import control as ct
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from .plant import STATE_NAMES, controller_rows, mode_matrices, param_vector

# the states of the contact loop: theta_b is constant in contact and left out
LOOP_STATES = ("wm", "wl", "theta_d", "xi", "q")
KEEP = [STATE_NAMES.index(n) for n in LOOP_STATES]
I_WM, I_THETA_D = LOOP_STATES.index("wm"), LOOP_STATES.index("theta_d")
OMEGA_MIN, OMEGA_MAX, N_OMEGA = 1e-1, 1e4, 20001  # rad/s: the default log grid
MARGIN_KEYS = ("gain_margin_db", "phase_margin_deg", "phase_crossover_rad_s", "gain_crossover_rad_s",
               "delay_margin_s", "sensitivity_peak", "sensitivity_peak_rad_s")


def omega_grid(omega_min: float = OMEGA_MIN, omega_max: float = OMEGA_MAX, n: int = N_OMEGA) -> np.ndarray:
    """A log-spaced frequency grid, rad/s."""
    return np.logspace(np.log10(omega_min), np.log10(omega_max), int(n))


def _rows(backlash_model: str, mode: int, plant, variant: str, gains):
    """``A, B, C`` of one mode on :data:`KEEP`, with ``C`` (2, n) the rows of the delayed signals ``(a, b)``."""
    p = param_vector(plant, 0.0)
    mm = mode_matrices(backlash_model, variant, p)[mode]
    Ca, _Da, Cb, _Db = controller_rows(backlash_model, variant, p, np.asarray(gains, float)[None, :])
    return mm.A[np.ix_(KEEP, KEEP)], mm.B[KEEP], np.vstack([Ca[0][KEEP], Cb[0][KEEP]])


def _solve(A, B, C, Td, omega, rhs):
    """``X(jw) = (j w I - A - exp(-j w Td) B C)^-1 rhs(w)`` for every ``w``; rhs of shape (nw, n)."""
    w = np.atleast_1d(np.asarray(omega, float))
    delay = np.exp(-1j * w * Td)
    n = A.shape[0]
    M = 1j * w[:, None, None] * np.eye(n) - A[None] - delay[:, None, None] * (B @ C)[None]
    return np.linalg.solve(M, rhs[..., None])[..., 0]


def open_loop_response(plant, variant: str, gains, omega) -> np.ndarray:
    """``L(jw)`` of the loop broken at the motor-speed measurement, delay exact (complex, one per ``omega``).

    The same cut and sign as :func:`study.linear.open_loop`: input the measured
    motor speed fed to the controller, output the motor speed, ``L = -wm/wm_meas``,
    so that the closed loop is ``feedback(L)``.
    """
    A, B, C = _rows("none", 1, plant, variant, gains)
    c_meas = C[:, I_WM].copy()  # the controller's wm column becomes the cut's input
    C_rest = C.copy()
    C_rest[:, I_WM] = 0.0
    w = np.atleast_1d(np.asarray(omega, float))
    rhs = np.exp(-1j * w * plant.Td)[:, None] * (B @ c_meas)[None, :]
    return -_solve(A, B, C_rest, plant.Td, w, rhs)[:, I_WM]


def open_loop_frd(plant, variant: str, gains, omega=None) -> ct.FrequencyResponseData:
    """:func:`open_loop_response` as python-control frequency-response data (default grid :func:`omega_grid`)."""
    w = omega_grid() if omega is None else np.asarray(omega, float)
    return ct.frd(open_loop_response(plant, variant, gains, w), w, name="L_exact_delay")


def _transmission_column(plant, variant: str) -> np.ndarray:
    """How ``Ts`` enters ``dx/dt`` (on :data:`KEEP`): the contact and play modes differ by ``b_T Ts_row``."""
    p = param_vector(plant, 0.0)
    mm = mode_matrices("deadzone", variant, p)
    dA = mm[1].A - mm[0].A
    j = STATE_NAMES.index("theta_d")
    return (dA[:, j] / mm[1].Ts_row[j])[KEEP]


def twist_response(plant, variant: str, gains, omega) -> np.ndarray:
    """``H(jw) = theta_d / Ts`` (rad per N m): the twist made by a torque ``Ts`` injected with the gear out of mesh.

    The loop of the play mode (``Ts = 0``) with the controller, actuator lag and
    exact delay, driven by ``Ts`` where the shaft acts (``-Ts`` on the motor,
    ``+Ts`` on the load).
    """
    A, B, C = _rows("deadzone", 0, plant, variant, gains)
    bT = _transmission_column(plant, variant)
    w = np.atleast_1d(np.asarray(omega, float))
    return _solve(A, B, C, plant.Td, w, np.broadcast_to(bT, (w.size, bT.size)))[:, I_THETA_D]


def backlash_loop_response(plant, variant: str, gains, omega) -> np.ndarray:
    """``G(jw) = -H(jw) (k + j w c)``: from the dead-zone output (rad of twist) back to its input ``theta_d``.

    With the dead-zone model ``Ts = (k + c d/dt) dz(theta_d)`` outside the play,
    so a describing function ``N`` closes the loop as ``1 + N G = 0``; ``N = 1``
    is the contact loop.
    """
    w = np.atleast_1d(np.asarray(omega, float))
    return -twist_response(plant, variant, gains, w) * (plant.k + 1j * w * plant.b)


def backlash_loop_frd(plant, variant: str, gains, omega=None) -> ct.FrequencyResponseData:
    """:func:`backlash_loop_response` as frequency-response data (default grid :func:`omega_grid`)."""
    w = omega_grid() if omega is None else np.asarray(omega, float)
    return ct.frd(backlash_loop_response(plant, variant, gains, w), w, name="G_backlash")


def real_axis_crossings(response, omega: np.ndarray) -> np.ndarray:
    """Frequencies (rad/s) where ``response(w)`` crosses the negative real axis, located by ``brentq`` on ``Im``.

    ``response`` maps an array of frequencies to complex values; ``omega`` is the
    grid on which sign changes of the imaginary part are looked for.
    """
    val = response(omega)
    idx = np.nonzero((np.sign(val.imag[:-1]) != np.sign(val.imag[1:])) & (val.real[:-1] < 0) & (val.real[1:] < 0))[0]
    return np.array([brentq(lambda x: response(np.array([x]))[0].imag, omega[i], omega[i + 1], xtol=1e-12, rtol=1e-14)
                     for i in idx])


def margins_from_response(response, omega) -> dict:
    """Margins of a loop gain ``L(jw)`` given as a function, crossings searched on the grid ``omega`` (rad/s).

    The crossings are found on the grid and each is then located on ``response``
    by ``brentq`` (the sensitivity peak by a bounded minimisation of ``|1 + L|``).
    The choice among several crossings is python-control's
    (:func:`control.stability_margins`): the gain margin closest to 0 dB, the
    phase margin smallest in size.

    Parameters
    ----------
    response : callable
        Maps an array of frequencies (rad/s) to the complex ``L(jw)``.
    omega : array_like
        Increasing grid, rad/s; only crossings inside it are found.

    Returns
    -------
    dict
        ``gain_margin_db`` (dB), ``phase_margin_deg`` (deg), ``phase_crossover_rad_s``,
        ``gain_crossover_rad_s`` (rad/s), ``delay_margin_s`` (s: the smallest
        ``PM_i / w_gc,i`` over the gain crossovers, phase margins taken in
        [0, 360) deg), ``sensitivity_peak`` (``Ms = max |1/(1 + L)|``) and
        ``sensitivity_peak_rad_s``; ``inf`` where there is no crossing.
    """
    w = np.asarray(omega, float)
    L = response(w)

    def at(x):
        return response(np.array([x]))[0]

    wpc = real_axis_crossings(response, w)
    with np.errstate(divide="ignore"):  # |L| = 0 (zero gains): log -inf, no crossing there
        mag = np.log(np.abs(L))
    idx = np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]
    wgc = np.array([brentq(lambda x: np.log(np.abs(at(x))), w[i], w[i + 1], xtol=1e-12, rtol=1e-14) for i in idx])
    out = dict.fromkeys(MARGIN_KEYS, float("inf"))
    if wpc.size:
        gm = 1.0 / np.abs(response(wpc))
        i = int(np.argmin(np.abs(np.log(gm))))
        out["gain_margin_db"], out["phase_crossover_rad_s"] = float(20 * np.log10(gm[i])), float(wpc[i])
    if wgc.size:
        pm = np.remainder(np.angle(response(wgc), deg=True), 360.0) - 180.0
        i = int(np.argmin(np.abs(pm)))
        out["phase_margin_deg"], out["gain_crossover_rad_s"] = float(pm[i]), float(wgc[i])
        out["delay_margin_s"] = float(np.min(np.deg2rad(np.remainder(pm, 360.0)) / wgc))
    j = int(np.argmin(np.abs(1.0 + L)))
    lo, hi = w[max(j - 1, 0)], w[min(j + 1, w.size - 1)]
    best = minimize_scalar(lambda x: np.abs(1.0 + at(x)), bounds=(lo, hi), method="bounded", options={"xatol": 1e-10 * hi})
    out["sensitivity_peak"], out["sensitivity_peak_rad_s"] = float(1.0 / best.fun), float(best.x)
    return out


def margins(plant, variant: str, gains, omega=None) -> dict:
    """Margins of the exact-delay loop at the motor-speed cut (:func:`open_loop_frd`), by :func:`margins_from_response`.

    The keys are those of :func:`study.linear.margins` (which uses a Pade
    delay) plus the sensitivity peak ``sensitivity_peak`` (``Ms``) and its
    frequency ``sensitivity_peak_rad_s``; see :func:`margins_from_response`.
    """
    frd = open_loop_frd(plant, variant, gains, omega)
    return margins_from_response(lambda x: open_loop_response(plant, variant, gains, x), np.asarray(frd.omega, float))

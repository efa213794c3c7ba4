"""Limit cycles of the loop around the backlash: describing-function predictions and long exact simulations.

Describing function (SPEC sections 3 and 9)
--------------------------------------------
The ``deadzone`` model transmits ``Ts = k dz(theta_d) + c (wm - wl) [|theta_d| > alpha]``
with ``dz`` the dead zone of half-width ``alpha``. For ``theta_d = B + A sin(phi)``
the fundamental of both terms has the same gain: by parts,
``(1/pi) int dz(B + A sin) sin = A (1/pi) int [|B + A sin| > alpha] cos^2``, which is
the fundamental of the damping term. So, exactly within the describing-function
approximation, ``Ts ~ N(A, B) (k + c d/dt) theta_d`` with the real, frequency
independent dual-input (biased) describing function

    N(A, B) = g((alpha - B)/A) + g((alpha + B)/A),
    g(u) = 1/2 - (asin u + u sqrt(1 - u^2))/pi   (|u| <= 1; 0 above, 1 below),

:func:`deadzone_df`; ``B = 0`` gives the textbook dead zone
``1 - (2/pi)(asin d + d sqrt(1 - d^2))``, ``d = alpha/A``. The loop as the nonlinearity
sees it is :func:`study.frequency.backlash_loop_response`, ``G(jw)``, and a limit
cycle is a solution of ``1 + N G(jw) = 0``.

The bias. At a steady speed ``r0`` the shaft carries the load's damping torque
``bl r0``, so the gear rests on one edge of the play (``theta_d = alpha + bl r0/k``),
not in its middle. In a periodic solution the PI integrator holds the mean of
``wm`` (and so of ``wl``) at ``r0``, and the load's equation then fixes the mean
transmitted torque at ``bl r0``: that mean, not ``B``, is known, and ``B(A)`` solves
``k mean(dz(B + A sin)) = bl r0`` (:func:`bias_for_mean_torque`). Along ``B(A)`` the
gain ``N`` is 1 while the gear never leaves the edge (``A <= bl r0/k``), falls as the
gear rattles on one edge, and rises back towards 1 when the swing crosses the
whole play. Every phase crossover of ``G`` with ``|G| > 1`` therefore gives up to
two solutions: a small one-sided rattle and a larger two-sided cycle.

The ``physical`` model (play in series with the damped shaft) is analysed with
the same describing function. It differs from the dead zone only in when the
gear leaves the edge (when the contact torque reaches zero, a phase lead of about
``atan(c w / k)``, 3 deg at 166 rad/s) and in the shaft's relaxation in the play
(time constant ``c/k``, 0.3 ms); both are small at the frequencies found here, and
the two models' simulated cycles agree within 0.2 % in amplitude and 0.02 % in
frequency (tests/test_limit_cycle.py).

Where it fails. (1) The describing function assumes ``theta_d`` close to a
sinusoid about a slowly varying bias; the one-sided rattle is clipped at the
edge for part of its period, and its amplitude comes out 0.5-1.6 % low, its
frequency within 0.06 % (the (kp, ki) maps of pi and parallel). (2) Loeb's
criterion on ``1 + N(A, B(A)) G(jw)``, with the bias following the amplitude, is
local: it says nothing of the basin, and a stable rattle exists (kp at 1.5 times
Table 3's, pi) where the step from rest, which starts in the middle of the play,
lies outside the unstable cycle around it and diverges. (3) When the loop with
the gear out of mesh is itself unstable (``G`` has poles in the right
half-plane, e.g. pi with twice Table 3's kp) the crossing near the resonance is
gone and nothing is predicted; the simulation diverges.

Simulation
----------
:func:`measure_limit_cycle` runs the exact engine for a long horizon (the step
from rest excites the loop; the engine has no load pulse yet) and measures the
last ``window`` seconds: ``sustained`` when the backlash mode keeps switching in
each fifth of the window without diverging (SPEC section 9), the frequency from
the spectrum of ``theta_d``, the amplitude as half its peak-to-peak excursion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from . import frequency
from .engine import step_s
from .errors import StudyError
from .linear import is_stable
from .model_spec import Model, load_model
from .scenario import LIMIT_CYCLE_HORIZON_S, LIMIT_CYCLE_WINDOW_S, Scenario, check_number
from .simulation import check_gains, simulate

HORIZON_S = LIMIT_CYCLE_HORIZON_S  # the long simulation, s
WINDOW_S = LIMIT_CYCLE_WINDOW_S  # the measuring window at its end, s
WINDOW_PARTS = 5  # sustained: at least MIN_SWITCHES_PER_PART switches in each part of the window
MIN_SWITCHES_PER_PART = 2
AMPLITUDE_SPAN = 1e4  # the amplitudes scanned for harmonic balance reach this times alpha
N_AMPLITUDES = 4000
BISECTIONS = 64  # halvings of the bias bracket: below a bit of the bias
MAP_SIZE = 12
MAP_SPAN = (0.5, 2.0)  # default (kp, ki) map: Table 3's values times this range, log-spaced
MAP_CLASSES = ("none", "predicted only", "simulated only", "both")


# ---------------------------------------------------------------- describing function of the dead zone

def edge_fraction(u):
    """``g(u) = (1/pi) int cos^2(phi) [sin(phi) > u] dphi``: the describing-function share of one edge.

    ``1/2 - (asin u + u sqrt(1 - u^2))/pi`` for ``|u| <= 1``, 0 above, 1 below.
    """
    u = np.asarray(u, float)
    uc = np.clip(u, -1.0, 1.0)
    return 0.5 - (np.arcsin(uc) + uc * np.sqrt(1.0 - uc * uc)) / np.pi


def edge_mean(u):
    """``m(u) = (1/2 pi) int (sin(phi) - u) [sin(phi) > u] dphi``: the mean output of one edge, per unit amplitude.

    ``(sqrt(1 - u^2) - u (pi/2 - asin u))/pi`` for ``|u| <= 1``, 0 above, ``-u`` below.
    """
    u = np.asarray(u, float)
    uc = np.clip(u, -1.0, 1.0)
    inside = (np.sqrt(1.0 - uc * uc) - uc * (np.pi / 2 - np.arcsin(uc))) / np.pi
    return np.where(u < -1.0, -u, inside)


def deadzone_df(amplitude, alpha: float, bias=0.0):
    """Dual-input describing function (fundamental gain) of a dead zone of half-width ``alpha`` (rad).

    For the input ``bias + amplitude sin(phi)`` (rad), the first Fourier sine
    coefficient of ``dz`` divided by ``amplitude``; real and dimensionless, in [0, 1].
    """
    A = np.asarray(amplitude, float)
    return edge_fraction((alpha - bias) / A) + edge_fraction((alpha + bias) / A)


def deadzone_mean(amplitude, alpha: float, bias=0.0):
    """Mean of ``dz(bias + amplitude sin(phi))`` over a period, rad (the DC part of the dual-input describing function)."""
    A = np.asarray(amplitude, float)
    return A * (edge_mean((alpha - bias) / A) - edge_mean((alpha + bias) / A))


def bias_for_mean_torque(amplitude, alpha: float, k: float, torque: float):
    """The bias ``B`` (rad) with ``k mean(dz(B + A sin)) = torque`` (N m): where the twist oscillates.

    The mean is increasing in ``B``: ``brentq`` for one amplitude, bisection to
    the last bit for an array of them, on a bracket where the gear is always in
    contact on one side or the other.
    """
    A = np.asarray(amplitude, float)
    top = alpha + A + abs(torque) / k
    if A.ndim == 0:
        return brentq(lambda B: k * float(deadzone_mean(A, alpha, B)) - torque, -float(top), float(top), xtol=1e-18, rtol=1e-15)
    lo, hi = -top, top.copy()
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        above = k * deadzone_mean(A, alpha, mid) > torque
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    return 0.5 * (lo + hi)


def biased_df(amplitude, alpha: float, k: float, torque: float):
    """``(N, B)``: the dead zone's describing function at the bias ``B`` that carries the mean ``torque`` (N m)."""
    B = bias_for_mean_torque(amplitude, alpha, k, torque)
    return deadzone_df(amplitude, alpha, B), B


def mean_transmitted_torque(plant, r0: float) -> float:
    """The mean of ``Ts`` in any periodic solution at the speed ``r0`` (rad/s): the load's damping torque ``bl r0``, N m."""
    return plant.bl * r0


def amplitude_range(plant, alpha: float, r0: float) -> tuple[float, float]:
    """Amplitudes (rad) scanned for harmonic balance: from where the gear first leaves the edge to :data:`AMPLITUDE_SPAN` alpha."""
    return max(abs(mean_transmitted_torque(plant, r0)) / plant.k, 1e-6 * alpha), AMPLITUDE_SPAN * alpha


# ---------------------------------------------------------------- harmonic balance

@dataclass(frozen=True)
class LimitCycle:
    """One describing-function solution of ``1 + N(A) G(jw) = 0``.

    Attributes
    ----------
    frequency_rad_s : float
        Frequency of the cycle, rad/s (a phase crossover of ``G``).
    amplitude_rad : float
        Amplitude of the twist ``theta_d`` (half its peak-to-peak excursion), rad.
    stable : bool
        Loeb's criterion: a slightly larger amplitude decays, a smaller one grows.
    bias_rad : float
        Mean of ``theta_d`` in the cycle, rad.
    gain : float
        The describing function there, ``N = -1/G(jw)``.
    """

    frequency_rad_s: float
    amplitude_rad: float
    stable: bool
    bias_rad: float
    gain: float

    def as_dict(self) -> dict:
        """The SPEC section 9 entry: ``frequency_rad_s``, ``amplitude_rad``, ``stable``."""
        return {"frequency_rad_s": self.frequency_rad_s, "amplitude_rad": self.amplitude_rad, "stable": self.stable}


def _setting(model, variant, gains, backlash_model, backlash_deg, play, r0, horizon=None):
    model = model if isinstance(model, Model) else load_model(model)
    sc = Scenario.from_model(model, variant=variant, backlash_model=backlash_model, backlash_deg=backlash_deg,
                             play=play, r0=r0, horizon=horizon)
    G = check_gains(model.published_gains if gains is None else gains)
    if G.shape[0] != 1:
        raise StudyError("the limit-cycle analysis takes one gain set (kp, ki, kp1, kd1)")
    return model, sc, G[0]


def _amplitude_roots(f, a_lo: float, a_hi: float, n: int) -> list[float]:
    """Every root of ``f`` (vectorised over amplitudes) on a log grid in ``[a_lo, a_hi]``, refined by ``brentq``."""
    A = np.geomspace(a_lo, a_hi, n)
    v = f(A)
    idx = np.nonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)[0]
    return [brentq(lambda x: float(f(x)), A[i], A[i + 1], xtol=1e-15, rtol=1e-12) for i in idx]


def predict_limit_cycles(model=None, variant=None, gains=None, backlash_model=None, backlash_deg=None,
                         play=None, r0=None) -> list[LimitCycle]:
    """Harmonic balance of the loop around the backlash, delay exact, with the biased dead-zone describing function.

    Each phase crossover ``w`` of :func:`study.frequency.backlash_loop_response`
    with ``|G(jw)| > 1`` asks for ``N(A, B(A)) = 1/|G(jw)|``; every amplitude that
    meets it is a cycle, judged by Loeb's criterion. Arguments as
    :func:`study.simulate` (defaults: the model file's, Table 3's gains).

    Returns
    -------
    list of LimitCycle
        Sorted by frequency, then amplitude; empty for the ``none`` model or a zero play.
    """
    model, sc, g = _setting(model, variant, gains, backlash_model, backlash_deg, play, r0)
    if sc.dynamics == "none":
        return []
    plant, alpha = model.plant, sc.alpha
    torque = mean_transmitted_torque(plant, sc.r0)

    def G(w):
        return frequency.backlash_loop_response(plant, sc.variant, g, w)

    def N(a):
        return biased_df(a, alpha, plant.k, torque)[0]

    a_lo, a_hi = amplitude_range(plant, alpha, sc.r0)  # below a_lo the gear never leaves the edge: N = 1
    out = []
    for w in frequency.real_axis_crossings(G, frequency.omega_grid()):
        gw = G(np.array([w]))[0]
        target = 1.0 / abs(gw)
        if target >= 1.0:
            continue
        dw = 1e-6 * w
        dG = (G(np.array([w + dw]))[0] - G(np.array([w - dw]))[0]) / (2 * dw)
        for a in _amplitude_roots(lambda x, t=target: N(x) - t, a_lo, a_hi, N_AMPLITUDES):
            da = 1e-5 * a
            dN = (N(a + da) - N(a - da)) / (2 * da)
            # Loeb: U_A V_w - U_w V_A > 0 with U + jV = 1 + N G; at G = -1/N it is -N'(A) Im G'(w)
            stable = bool(-dN * dG.imag > 0)
            N_a, B = biased_df(a, alpha, plant.k, torque)
            out.append(LimitCycle(float(w), float(a), stable, float(B), float(N_a)))
    return sorted(out, key=lambda c: (c.frequency_rad_s, c.amplitude_rad))


# ---------------------------------------------------------------- simulation

@dataclass(frozen=True)
class SimulatedCycle:
    """What a long exact simulation shows in its measuring window (SPEC section 9).

    Attributes
    ----------
    sustained : bool
        The backlash mode switched at least :data:`MIN_SWITCHES_PER_PART` times in
        each of :data:`WINDOW_PARTS` parts of the window, and the response did not diverge.
    frequency_rad_s : float or None
        Peak of the spectrum of ``theta_d`` in the window, rad/s (None unless sustained).
    amplitude_rad : float or None
        Half the peak-to-peak excursion of ``theta_d`` in the window, rad (None if diverged).
    window_s : tuple of float
        Start and end of the window, s.
    n_switches : int
        Mode switches in the window.
    diverged : bool
        The response left the divergence bound (SPEC section 7).
    """

    sustained: bool
    frequency_rad_s: float | None
    amplitude_rad: float | None
    window_s: tuple[float, float]
    n_switches: int
    diverged: bool

    def as_dict(self) -> dict:
        """The SPEC section 9 object: ``sustained``, ``frequency_rad_s``, ``amplitude_rad``, ``window_s``; and
        ``diverged``, so that a response that left the divergence bound is not read as one that settled."""
        return {"sustained": self.sustained, "frequency_rad_s": self.frequency_rad_s,
                "amplitude_rad": self.amplitude_rad, "window_s": list(self.window_s), "diverged": self.diverged}


def spectral_peak(t: np.ndarray, x: np.ndarray, h: float) -> float:
    """Frequency (rad/s) of the largest peak of the spectrum of ``x(t)``, mean removed.

    ``x`` is resampled at the step ``h`` (s), Hann-windowed and zero-padded eight
    times; the peak is refined by a parabola through the log magnitudes.
    """
    tu = np.arange(t[0], t[-1], h)
    xu = np.interp(tu, t, x)
    xu = (xu - xu.mean()) * np.hanning(xu.size)
    n = 8 * xu.size
    mag = np.abs(np.fft.rfft(xu, n))
    i = int(np.argmax(mag[1:])) + 1
    shift = 0.0
    if 1 <= i < mag.size - 1 and np.all(mag[i - 1:i + 2] > 0):
        lm, l0, lp = np.log(mag[i - 1:i + 2])
        den = lm - 2 * l0 + lp
        shift = 0.5 * (lm - lp) / den if den != 0 else 0.0
    return float(2 * np.pi * (i + shift) / (n * h))


def _check_window(horizon: float, window: float) -> tuple[float, float]:
    window = check_number("window", window, positive=True)
    horizon = check_number("horizon", horizon, positive=True)
    if window >= horizon:
        raise StudyError(f"the measuring window ({window:g} s) must be shorter than the horizon ({horizon:g} s)")
    return horizon, window


def measure_limit_cycle(model=None, variant=None, gains=None, backlash_model=None, backlash_deg=None, play=None,
                        r0=None, horizon: float = HORIZON_S, window: float = WINDOW_S) -> SimulatedCycle:
    """Simulate ``horizon`` s with the exact engine and measure the oscillation in the last ``window`` s.

    Arguments as :func:`study.simulate`; see :class:`SimulatedCycle`.
    """
    horizon, window = _check_window(horizon, window)
    model, sc, g = _setting(model, variant, gains, backlash_model, backlash_deg, play, r0, horizon)
    r = simulate(model, gains=g, scenario=sc)
    t0, t1 = horizon - window, horizon
    if r.metrics["diverged"]:
        return SimulatedCycle(False, None, None, (t0, t1), 0, True)
    sw = r.switch_times[r.switch_times >= t0]
    counts = np.histogram(sw, bins=np.linspace(t0, t1, WINDOW_PARTS + 1))[0]
    sustained = bool(np.all(counts >= MIN_SWITCHES_PER_PART))
    sel = r.t >= t0
    td = r.theta_d[sel]
    amplitude = float(np.ptp(td) / 2)
    freq = spectral_peak(r.t[sel], td, step_s(model, sc)) if sustained else None
    return SimulatedCycle(sustained, freq, amplitude, (t0, t1), int(sw.size), False)


def limit_cycle_report(model=None, variant=None, gains=None, backlash_model=None, backlash_deg=None, play=None,
                       r0=None, horizon: float = HORIZON_S, window: float = WINDOW_S) -> dict:
    """The SPEC section 9 JSON object of ``backlash-study limit-cycle``: ``predicted`` and ``simulated``.

    ``predicted``: list (possibly empty) of ``{frequency_rad_s, amplitude_rad,
    stable}`` from :func:`predict_limit_cycles`; ``simulated``: ``{sustained,
    frequency_rad_s, amplitude_rad, window_s}`` from :func:`measure_limit_cycle`.
    """
    kw = dict(model=model, variant=variant, gains=gains, backlash_model=backlash_model, backlash_deg=backlash_deg,
              play=play, r0=r0)
    return {"predicted": [c.as_dict() for c in predict_limit_cycles(**kw)],
            "simulated": measure_limit_cycle(**kw, horizon=horizon, window=window).as_dict()}


# ---------------------------------------------------------------- map over (kp, ki)

def classify(predicted: bool, simulated: bool) -> str:
    """One of :data:`MAP_CLASSES`."""
    return MAP_CLASSES[int(predicted) + 2 * int(simulated)]


def limit_cycle_map(model=None, variant=None, kp=None, ki=None, kp1=None, kd1=None, backlash_model=None,
                    backlash_deg=None, play=None, r0=None, horizon: float = HORIZON_S,
                    window: float = WINDOW_S) -> pd.DataFrame:
    """Limit cycles over a (kp, ki) grid, kp1 and kd1 fixed (default: Table 3's).

    Parameters
    ----------
    kp, ki : array_like, optional
        The grid's values (N m s/rad, N m/rad); default :data:`MAP_SIZE` values
        log-spaced over :data:`MAP_SPAN` times Table 3's.
    (others as :func:`limit_cycle_report`)

    Returns
    -------
    pandas.DataFrame
        One row per grid point: ``kp``, ``ki``, ``predicted`` (the describing
        function predicts a stable cycle), ``simulated`` (the simulation's cycle is
        sustained), ``class`` (:data:`MAP_CLASSES`), ``contact_stable`` (the linear
        contact loop is stable, SPEC's ``stable``), ``diverged``,
        ``predicted_frequency_rad_s``, ``predicted_amplitude_rad`` (of the smallest
        stable cycle; NaN if none), ``simulated_frequency_rad_s``,
        ``simulated_amplitude_rad`` (NaN unless sustained).
    """
    model = model if isinstance(model, Model) else load_model(model)
    sc = Scenario.from_model(model, variant=variant, backlash_model=backlash_model, backlash_deg=backlash_deg,
                             play=play, r0=r0)
    pub = model.published_gains
    kp = pub[0] * np.geomspace(*MAP_SPAN, MAP_SIZE) if kp is None else np.atleast_1d(np.asarray(kp, float))
    ki = pub[1] * np.geomspace(*MAP_SPAN, MAP_SIZE) if ki is None else np.atleast_1d(np.asarray(ki, float))
    kp1 = pub[2] if kp1 is None else kp1
    kd1 = pub[3] if kd1 is None else kd1
    rows = []
    for a in kp:
        for b in ki:
            g = (float(a), float(b), float(kp1), float(kd1))
            kw = dict(model=model, variant=sc.variant, gains=g, backlash_model=sc.backlash_model,
                      backlash_deg=sc.backlash_deg, play=sc.play, r0=sc.r0)
            cycles = [c for c in predict_limit_cycles(**kw) if c.stable]
            sim = measure_limit_cycle(**kw, horizon=horizon, window=window)
            first = min(cycles, key=lambda c: c.amplitude_rad) if cycles else None
            rows.append({
                "kp": g[0], "ki": g[1], "predicted": bool(cycles), "simulated": sim.sustained,
                "class": classify(bool(cycles), sim.sustained),
                "contact_stable": is_stable(model.plant, sc.variant, g), "diverged": sim.diverged,
                "predicted_frequency_rad_s": first.frequency_rad_s if first else math.nan,
                "predicted_amplitude_rad": first.amplitude_rad if first else math.nan,
                "simulated_frequency_rad_s": sim.frequency_rad_s if sim.sustained else math.nan,
                "simulated_amplitude_rad": sim.amplitude_rad if sim.sustained else math.nan,
            })
    return pd.DataFrame(rows)

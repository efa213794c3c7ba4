"""Simulation of the closed loop: one gain set (:func:`simulate`) or many (:func:`evaluate`).

The public API of SPEC section 8::

    import study
    model = study.load_model()
    resp = study.simulate(model, variant="pi", gains=(48.1875, 96.7149, 5.9591, 0.5060),
                          backlash_model="physical", backlash_deg=1.0, horizon=5.0, r0=1.0)
    resp.metrics          # SPEC section 7
    resp.to_pandas()      # t, wm, wl, Ts, Tm, u, mode
    study.evaluate(model, variant="pi", gains=G, backlash_model="physical")   # DataFrame
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import engine
from .discretise import discretise
from .errors import StudyError
from .linear import max_real_poles
from .metrics import METRIC_KEYS, from_accumulator
from .model_spec import Model, load_model
from .plant import (
    GAIN_NAMES,
    STATE_NAMES,
    check_backlash_model,
    check_variant,
    controller_rows,
    param_vector,
)

PLAY_READINGS = ("total", "half")


def alpha_rad(backlash_deg: float, play: str = "total") -> float:
    """Half the play ``alpha`` in rad: ``total`` reads ``backlash_deg`` as the total play."""
    if play not in PLAY_READINGS:
        raise StudyError(f"unknown play reading {play!r}; use 'total' (alpha = deg/2) or 'half' (alpha = deg)")
    deg = backlash_deg / 2 if play == "total" else backlash_deg
    return math.radians(deg)


def _check_number(name, value, positive=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise StudyError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise StudyError(f"{name} must be finite, got {value}")
    if positive and v <= 0:
        raise StudyError(f"{name} must be > 0, got {value}")
    if v < 0:
        raise StudyError(f"{name} must be >= 0, got {value}")
    return v


def check_gains(gains) -> np.ndarray:
    """Validate gain sets: finite, non-negative; returns shape (n, 4)."""
    try:
        G = np.array(gains, dtype=float)
    except (TypeError, ValueError):
        raise StudyError(f"gains must be numbers (kp, ki, kp1, kd1), got {gains!r}") from None
    G = np.atleast_2d(G)
    if G.ndim != 2 or G.shape[1] != 4:
        raise StudyError(f"gains must have 4 entries (kp, ki, kp1, kd1) per set, got shape {G.shape}")
    if not np.all(np.isfinite(G)):
        raise StudyError("gains must be finite (no NaN or inf)")
    if np.any(G < 0):
        raise StudyError("gains must be >= 0 (SPEC: positivity of controller gains)")
    return G


@dataclass(frozen=True)
class Scenario:
    """One simulation setting (everything but the gains)."""

    variant: str
    backlash_model: str
    backlash_deg: float
    play: str
    alpha: float
    horizon: float
    r0: float


def _scenario(model, variant, backlash_model, backlash_deg, horizon, r0, play) -> Scenario:
    check_variant(variant)
    backlash_model = model.backlash_model if backlash_model is None else backlash_model
    check_backlash_model(backlash_model)
    deg = model.backlash_deg if backlash_deg is None else _check_number("backlash_deg", backlash_deg)
    T = model.horizon if horizon is None else _check_number("horizon", horizon, positive=True)
    r = model.r0 if r0 is None else _check_number("r0", r0, positive=True)
    a = alpha_rad(deg, play)
    if backlash_model == "none":
        a = 0.0
    return Scenario(variant, backlash_model, float(deg), play, a, float(T), float(r))


def _run(model: Model, sc: Scenario, G: np.ndarray, record: bool):
    p = param_vector(model.plant, sc.alpha)
    h = model.numerics.h
    # a play of zero is the rigid gear: simulate it as such, not as endless chattering on the edge
    dynamics = sc.backlash_model if sc.alpha > 0 else "none"
    D = discretise(p, dynamics, h, sc.r0)
    n_steps = max(1, math.ceil(sc.horizon / h - 1e-9))
    slot0 = 2 if dynamics == "none" else 1
    Ca, Da, Cb, Db, _kd = controller_rows(dynamics, sc.variant, p, G)
    bound = model.numerics.divergence_bound * sc.r0
    args = (
        D.Phi, D.GamH, D.aff, D.A, D.B, D.c, D.PX, D.K, D.ng, D.G, D.g0, D.target, D.reset, D.GT,
        D.Ts_row, D.Ts0, D.H5, h, D.m, sc.r0, n_steps, sc.horizon, slot0, bound,
        model.numerics.max_switches_per_step,
    )
    return args, (Ca, Da, Cb, Db), n_steps


def _finalise(acc, flags, nsw, sc: Scenario, stable_lin: bool) -> dict:
    """SPEC section 7 metrics plus the engine's diagnostics."""
    diverged = bool(flags & engine.DIVERGED)
    out = from_accumulator(acc, sc.r0, diverged=diverged, stable=stable_lin)
    out.update({
        "n_switches": int(nsw),
        "diverged": diverged,
        "t_diverged_s": float(acc[engine.I_TDIV]) if diverged else None,
        "chattering": bool(flags & engine.CHATTER),
    })
    return out


@dataclass(frozen=True)
class Response:
    """A simulated step response with named signals, in the manner of python-control.

    Attributes
    ----------
    t : ndarray
        Output times, s: the grid of the engine and every switch time.
    wm, wl : ndarray
        Motor and load speed, rad/s.
    theta_d, theta_b : ndarray
        Relative displacement and gear-play position, rad.
    xi, q : ndarray
        Integral of the error (rad) and actuator lag state (N m).
    Ts, Tm, u : ndarray
        Transmitted torque, motor torque and controller command, N m.
    mode : ndarray of int
        Backlash mode: -1, +1 in contact at -alpha, +alpha; 0 in the play.
    switch_times : ndarray
        Every mode switch, s; ``switch_modes`` the mode entered.
    metrics : dict
        SPEC section 7 plus ``n_switches``, ``diverged``, ``chattering``.
    params : dict
        Everything used: model, variant, backlash reading, horizon, r0, gains.
    """

    t: np.ndarray
    wm: np.ndarray
    wl: np.ndarray
    theta_d: np.ndarray
    theta_b: np.ndarray
    xi: np.ndarray
    q: np.ndarray
    Ts: np.ndarray
    Tm: np.ndarray
    u: np.ndarray
    mode: np.ndarray
    switch_times: np.ndarray
    switch_modes: np.ndarray
    metrics: dict
    params: dict = field(default_factory=dict)

    def to_pandas(self) -> pd.DataFrame:
        """One row per output time: ``t, wm, wl, Ts, Tm, u, mode`` (+ the other states)."""
        return pd.DataFrame({
            "t": self.t, "wm": self.wm, "wl": self.wl, "Ts": self.Ts, "Tm": self.Tm, "u": self.u,
            "mode": self.mode, "theta_d": self.theta_d, "theta_b": self.theta_b, "xi": self.xi, "q": self.q,
        })

    def to_json_dict(self) -> dict:
        """The SPEC section 8 JSON object."""
        P = self.params
        d = {
            "variant": P["variant"], "backlash_model": P["backlash_model"], "backlash_deg": P["backlash_deg"],
            "play": P["play"], "alpha_rad": P["alpha_rad"], "horizon_s": P["horizon_s"], "r0": P["r0"],
            "gains": dict(P["gains"]), "model": P["model"],
        }
        d.update(self.metrics)
        return d


def simulate(model: Model | str | None = None, variant: str = "pi", gains=None, backlash_model: str | None = None,
             backlash_deg: float | None = None, horizon: float | None = None, r0: float | None = None,
             play: str = "total") -> Response:
    """Simulate the step response of one gain set with the exact engine.

    Parameters
    ----------
    model : Model or path, optional
        Default: the paper's plant (``models/paper.toml``).
    variant : {'pi', 'parallel', 'feedback', 'series'}
    gains : sequence of 4 floats, optional
        ``(kp, ki, kp1, kd1)``; default: Table 3.
    backlash_model : {'none', 'deadzone', 'physical'}, optional
    backlash_deg : float, optional
        The backlash size in degrees (default the model's, 1).
    horizon, r0 : float, optional
        Horizon (s) and step amplitude (rad/s).
    play : {'total', 'half'}
        Reading of ``backlash_deg``: total play (``alpha = deg/2``) or half-play.

    Returns
    -------
    Response
    """
    model = model if isinstance(model, Model) else load_model(model)
    gains = model.published_gains if gains is None else gains
    G = check_gains(gains)
    if G.shape[0] != 1:
        raise StudyError("simulate takes one gain set; use evaluate for many")
    sc = _scenario(model, variant, backlash_model, backlash_deg, horizon, r0, play)
    args, (Ca, Da, Cb, Db), n_steps = _run(model, sc, G, record=True)
    extra = 2 * n_steps + 64  # room for the switches; grown and rerun in the rare case it is short
    while True:
        cap = n_steps + 1 + extra
        rec_t, rec_x, rec_mode = np.zeros(cap), np.zeros((cap, 6)), np.zeros(cap, np.int64)
        rec_Ts, rec_Tm, rec_u = np.zeros(cap), np.zeros(cap), np.zeros(cap)
        sw_t, sw_m = np.zeros(extra), np.zeros(extra, np.int64)
        acc = np.zeros(engine.N_ACC)
        flags, nsw, nrec = engine.run_lane(
            *args, Ca[0], Da[0], Cb[0], Db[0], model.plant.Tc, acc, sw_t, sw_m,
            True, rec_t, rec_x, rec_mode, rec_Ts, rec_Tm, rec_u,
        )
        if not (flags & engine.TRUNCATED or nsw > extra) or extra > 10**8:
            break
        extra *= 8
    stable_lin = bool(max_real_poles(model.plant, variant, G)[0] < 0.0)
    metrics = _finalise(acc, flags, nsw, sc, stable_lin)
    X = rec_x[:nrec]
    ns = min(nsw, sw_t.shape[0])
    params = {
        "model": model.name, "model_path": model.path, "variant": variant,
        "backlash_model": sc.backlash_model, "backlash_deg": sc.backlash_deg, "play": play,
        "alpha_rad": sc.alpha, "horizon_s": sc.horizon, "r0": sc.r0,
        "gains": dict(zip(GAIN_NAMES, map(float, G[0]))), "engine": "exact", "h_s": model.numerics.h,
        "plant": model.plant.as_dict(),
    }
    sig = {name: X[:, i].copy() for i, name in enumerate(STATE_NAMES)}
    return Response(
        t=rec_t[:nrec].copy(), Ts=rec_Ts[:nrec].copy(), Tm=rec_Tm[:nrec].copy(), u=rec_u[:nrec].copy(),
        mode=rec_mode[:nrec].copy(), switch_times=sw_t[:ns].copy(), switch_modes=sw_m[:ns].copy(),
        metrics=metrics, params=params, **sig,
    )


def evaluate(model: Model | str | None = None, variant: str = "pi", gains=None, backlash_model: str | None = None,
             backlash_deg: float | None = None, horizon: float | None = None, r0: float | None = None,
             play: str = "total") -> pd.DataFrame:
    """Metrics of many gain sets in one call: the batched path of the optimisers.

    Parameters
    ----------
    gains : array_like, shape (n, 4)
        One row ``(kp, ki, kp1, kd1)`` per gain set.
    (others as :func:`simulate`)

    Returns
    -------
    pandas.DataFrame
        One row per gain set, in order: ``kp, ki, kp1, kd1``, the SPEC section 7
        metrics (NaN where SPEC says null), ``n_switches``, ``diverged``,
        ``t_diverged_s``, ``chattering``.
    """
    model = model if isinstance(model, Model) else load_model(model)
    G = check_gains(model.published_gains if gains is None else gains)
    sc = _scenario(model, variant, backlash_model, backlash_deg, horizon, r0, play)
    args, (Ca, Da, Cb, Db), _ = _run(model, sc, G, record=False)
    n = G.shape[0]
    acc = np.zeros((n, engine.N_ACC))
    flags = np.zeros(n, np.int64)
    nsw = np.zeros(n, np.int64)
    engine.run_population(*args, Ca, Da, Cb, Db, model.plant.Tc, acc, flags, nsw)
    stable_lin = max_real_poles(model.plant, variant, G) < 0.0
    rows = [_finalise(acc[i], flags[i], nsw[i], sc, bool(stable_lin[i])) for i in range(n)]
    # one column at a time: a DataFrame of row dicts plus casts costs more than the kernel for small batches
    cols = {g: G[:, j].copy() for j, g in enumerate(GAIN_NAMES)}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        cols[k] = np.array(vals, dtype=float) if k in METRIC_KEYS and k not in ("stable", "settled") else vals
    return pd.DataFrame(cols)

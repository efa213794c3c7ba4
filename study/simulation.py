"""Simulation of the closed loop: one gain set (:func:`simulate`) or many (:func:`evaluate`), by any engine.

The public API of SPEC section 8::

    import study
    model = study.load_model()
    resp = study.simulate(model, variant="pi", gains=(48.1875, 96.7149, 5.9591, 0.5060),
                          backlash_model="physical", backlash_deg=1.0, horizon=5.0, r0=1.0)
    resp.metrics          # SPEC section 7
    resp.to_pandas()      # t, wm, wl, Ts, Tm, u, mode
    study.evaluate(model, variant="pi", gains=G, backlash_model="physical")   # DataFrame

The setting may also be given as one :class:`study.Scenario` (``scenario=``).
This module is the one place, for every engine (:mod:`study.engine`), where
the gains are checked, the linearised loop is tested for stability and the
metrics and the response's parameters are assembled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .accumulator import CHATTER, DIVERGED, I_TDIV
from .engine import get_engine
from .errors import StudyError
from .linear import stable_mask
from .metrics import LOAD_METRIC_KEYS, from_accumulator, load_metrics, metric_columns
from .model_spec import Model, load_model
from .plant import GAIN_NAMES, STATE_NAMES
from .scenario import Scenario

if TYPE_CHECKING:  # pandas takes 0.4 s to import: simulate --json does without it
    import pandas as pd

DIAGNOSTIC_KEYS = ("n_switches", "diverged", "t_diverged_s", "chattering")
# largest gain accepted: ten decades above any drive's (Table 3's are below 100); near 1e300 the loop
# matrix's products overflow and its poles cannot be computed
MAX_GAIN = 1e12


def check_gains(gains) -> np.ndarray:
    """Validate gain sets: finite, in ``[0, MAX_GAIN]``, four per set; returns shape (n, 4) with n >= 1."""
    try:
        G = np.array(gains, dtype=float)
    except (TypeError, ValueError):
        raise StudyError(f"gains must be numbers (kp, ki, kp1, kd1), got {gains!r}") from None
    G = G[None, :] if G.ndim == 1 else G
    if G.ndim != 2 or G.shape[1] != 4:
        raise StudyError(f"gains must have 4 entries (kp, ki, kp1, kd1) per set, got shape {G.shape}")
    if G.shape[0] == 0:
        raise StudyError("gains: the population is empty; give at least one gain set (kp, ki, kp1, kd1)")
    if not _in_range(G):
        _reject_gains(G)
    return G


def _in_range(G: np.ndarray) -> bool:
    """Every gain in ``[0, MAX_GAIN]`` (a NaN is not). A few gains are compared in Python: numpy's two
    reductions took 7 of check_gains' 10 us for one gain set."""
    if G.size <= 64:
        return all(0.0 <= g <= MAX_GAIN for g in G.ravel().tolist())
    return bool(G.min() >= 0.0 and G.max() <= MAX_GAIN)  # a NaN is the minimum and fails


def _reject_gains(G: np.ndarray):
    """Raise the error that says what is wrong with gain sets G that failed :func:`check_gains`'s test."""
    if not np.all(np.isfinite(G)):
        raise StudyError("gains must be finite (no NaN or inf)")
    if np.any(G < 0):
        raise StudyError("gains must be >= 0 (SPEC: positivity of controller gains)")
    raise StudyError(f"gains must be at most {MAX_GAIN:g} (study.simulation.MAX_GAIN), got {G.max():g}")


def _resolve(model, scenario, **settings) -> tuple[Model, Scenario]:
    """The model (loaded if a path or None) and the scenario (built from the model's defaults and settings)."""
    model = model if isinstance(model, Model) else load_model(model)
    if scenario is None:
        scenario = Scenario.from_model(model, **settings)
    elif not isinstance(scenario, Scenario):
        raise StudyError(f"scenario must be a study.Scenario, got {type(scenario).__name__}")
    return model, scenario


def linear_stable(model: Model, variant: str, G: np.ndarray, rows=None) -> np.ndarray:
    """SPEC's linear test: the contact loop's poles (delay by Pade) in the open left half-plane, per gain set
    (``rows``: G's controller rows, if an engine computed them: :func:`study.linear.stable_mask`)."""
    return stable_mask(model.plant, variant, G, rows=rows)


def finalise(acc, flags: int, n_switches: int, scenario: Scenario, stable_lin: bool) -> dict:
    """SPEC section 7 metrics plus the engine's diagnostics (:data:`DIAGNOSTIC_KEYS`).

    A value SPEC calls null is ``None`` here (and ``null`` in the JSON), ``t_diverged_s``
    included (``None`` unless the response diverged); :func:`evaluate`'s DataFrame holds
    NaN in the same places.
    """
    diverged = bool(flags & DIVERGED)
    out = from_accumulator(acc, scenario.r0, diverged=diverged, stable=stable_lin)
    out.update({
        "n_switches": int(n_switches),
        "diverged": diverged,
        "t_diverged_s": float(acc[I_TDIV]) if diverged else None,
        "chattering": bool(flags & CHATTER),
    })
    if scenario.has_load_step:
        out.update(load_metrics(acc, scenario.r0, scenario.load_step_time_s, diverged))
    return out


def run_params(model: Model, scenario: Scenario, gains, engine: str, extra: dict) -> dict:
    """Everything a response was computed from: model, scenario, gains, engine (and its own settings)."""
    head, plant = _params_of(model, scenario)
    return {**head, "gains": dict(zip(GAIN_NAMES, np.asarray(gains, dtype=float).tolist())), "engine": engine,
            "plant": dict(plant), **extra}


_params_cache: dict = {}  # (id(model), id(scenario)) -> (model, scenario, head, plant): both objects are frozen


def _params_of(model: Model, scenario: Scenario) -> tuple[dict, dict]:
    """:func:`run_params`' entries of the model and the scenario, kept for the last few pairs of objects (they took
    4 of its 8 us a call); the objects are held, so that their ids stay theirs."""
    hit = _params_cache.get((id(model), id(scenario)))
    if hit is None or hit[0] is not model or hit[1] is not scenario:
        if len(_params_cache) > 32:
            _params_cache.clear()
        head = {"model": model.name, "model_path": model.path, **scenario.as_dict()}
        hit = _params_cache[(id(model), id(scenario))] = (model, scenario, head, model.plant.as_dict())
    return hit[2], hit[3]


@dataclass(frozen=True)
class Response:
    """A simulated step response with named signals, in the manner of python-control.

    Attributes
    ----------
    t : ndarray
        Output times, s: the grid of the engine and every switch time (empty
        when the trajectory was not kept).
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
        SPEC section 7 plus ``n_switches``, ``diverged``, ``t_diverged_s``, ``chattering``;
        ``None`` where SPEC says null (``t_diverged_s`` unless diverged), NaN in :func:`evaluate`.
    params : dict
        Everything used: model, variant, backlash reading, horizon, r0, gains, engine.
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
        import pandas as pd

        return pd.DataFrame({
            "t": self.t, "wm": self.wm, "wl": self.wl, "Ts": self.Ts, "Tm": self.Tm, "u": self.u,
            "mode": self.mode, "theta_d": self.theta_d, "theta_b": self.theta_b, "xi": self.xi, "q": self.q,
        })

    def to_json_dict(self) -> dict:
        """The SPEC section 8 JSON object."""
        P = self.params
        d = {k: P[k] for k in ("variant", "backlash_model", "backlash_deg", "play", "alpha_rad", "horizon_s", "r0")}
        d.update({k: P[k] for k in ("load_step_nm", "load_step_time_s") if k in P})
        d.update({"gains": dict(P["gains"]), "model": P["model"], "engine": P["engine"]})
        d.update(self.metrics)
        return d


def _response(trace, metrics: dict, params: dict) -> Response:
    sig = trace.signals
    if not sig:  # no trajectory kept: every signal empty (new arrays: a response's arrays are its own)
        empty, none = np.zeros(0), np.zeros(0, np.int64)
        return Response(empty, empty, empty, empty, empty, empty, empty, empty, empty, empty, none,
                        empty if trace.switch_times is None else trace.switch_times,
                        none if trace.switch_modes is None else trace.switch_modes, metrics, params)
    states = {name: sig["x"][:, i] for i, name in enumerate(STATE_NAMES)}
    return Response(t=sig["t"], Ts=sig["Ts"], Tm=sig["Tm"], u=sig["u"], mode=sig["mode"], switch_times=trace.switch_times,
                    switch_modes=trace.switch_modes, metrics=metrics, params=params, **states)


def simulate(model: Model | str | None = None, variant: str | None = None, gains=None,
             backlash_model: str | None = None, backlash_deg: float | None = None, horizon: float | None = None,
             r0: float | None = None, play: str | None = None, *, scenario: Scenario | None = None,
             engine: str = "exact", trajectory: bool = True, **engine_options) -> Response:
    """Simulate the step response of one gain set.

    Parameters
    ----------
    model : Model or path, optional
        Default: the paper's plant (``models/paper.toml``).
    variant : {'pi', 'parallel', 'feedback', 'series'}, optional
        Default ``pi``.
    gains : sequence of 4 floats, optional
        ``(kp, ki, kp1, kd1)``; default: Table 3.
    backlash_model : {'none', 'deadzone', 'physical'}, optional
    backlash_deg : float, optional
        The backlash size in degrees (default the model's, 1).
    horizon, r0 : float, optional
        Horizon (s) and step amplitude (rad/s).
    play : {'total', 'half'}, optional
        Reading of ``backlash_deg``: total play (``alpha = deg/2``, default) or half-play.
    scenario : Scenario, optional
        All of the above at once (then leave them unset).
    engine : {'exact', 'casadi'}
        See :mod:`study.engine`; ``engine_options`` go to it (casadi: ``pade_order``, ...).
    trajectory : bool
        Keep the trajectory (default). Without it only the metrics are computed,
        in memory that does not grow with the horizon.

    Returns
    -------
    Response
    """
    model, sc = _resolve(model, scenario, variant=variant, backlash_model=backlash_model,
                         backlash_deg=backlash_deg, horizon=horizon, r0=r0, play=play)
    G = check_gains(model.published_gains if gains is None else gains)
    if G.shape[0] != 1:
        raise StudyError("simulate takes one gain set; use evaluate for many")
    eng = get_engine(engine)
    trace = eng.run_one(model, sc, G[0], trajectory=trajectory, **engine_options)
    stable_lin = bool(linear_stable(model, sc.variant, G, trace.controller_rows)[0])
    metrics = finalise(trace.acc, trace.flags, trace.n_switches, sc, stable_lin)
    return _response(trace, metrics, run_params(model, sc, G[0], eng.name, trace.extra))


def evaluate(model: Model | str | None = None, variant: str | None = None, gains=None,
             backlash_model: str | None = None, backlash_deg: float | None = None, horizon: float | None = None,
             r0: float | None = None, play: str | None = None, *, scenario: Scenario | None = None,
             engine="exact", stable_lin=None) -> pd.DataFrame:
    """Metrics of many gain sets in one call: the batched path of the optimisers.

    Parameters
    ----------
    gains : array_like, shape (n, 4)
        One row ``(kp, ki, kp1, kd1)`` per gain set.
    stable_lin : array_like of bool, shape (n,), optional
        The linear stability verdicts of these gain sets when the caller already
        has them (the GA's objective checks the poles before it simulates);
        computed here otherwise.
    (others as :func:`simulate`)

    Returns
    -------
    pandas.DataFrame
        One row per gain set, in order: ``kp, ki, kp1, kd1``, the SPEC section 7
        metrics (NaN where SPEC says null), ``n_switches``, ``diverged``,
        ``t_diverged_s`` (NaN unless diverged), ``chattering``.
    """
    model, sc = _resolve(model, scenario, variant=variant, backlash_model=backlash_model,
                         backlash_deg=backlash_deg, horizon=horizon, r0=r0, play=play)
    G = check_gains(model.published_gains if gains is None else gains)
    import pandas as pd

    # the columns are this call's own arrays: pandas need not copy them (0.41 -> 0.24 ms for 40 gain sets)
    return pd.DataFrame(evaluate_columns(model, sc, G, engine=engine, stable_lin=stable_lin), copy=False)


def evaluate_columns(model: Model, scenario: Scenario, G: np.ndarray, engine="exact", stable_lin=None) -> dict:
    """The columns of :func:`evaluate`'s table as a dict of numpy arrays, for
    a checked model, scenario and gain sets G (n, 4): the optimisers' path, without pandas (building
    and reading a DataFrame cost a GA a fifth of its time)."""
    acc, flags, nsw = get_engine(engine).run_many(model, scenario, G)
    stable_lin = linear_stable(model, scenario.variant, G) if stable_lin is None else np.asarray(stable_lin, bool)
    if stable_lin.shape != (G.shape[0],):
        raise StudyError(f"stable_lin must have one verdict per gain set ({G.shape[0]}), got shape {stable_lin.shape}")
    diverged = (flags & DIVERGED) != 0
    cols = {g: G[:, j].copy() for j, g in enumerate(GAIN_NAMES)}
    cols.update(metric_columns(acc, scenario.r0, diverged, stable_lin))
    cols.update(zip(DIAGNOSTIC_KEYS, (np.asarray(nsw, dtype=np.int64), diverged,  # finalise's, as columns
                                      np.where(diverged, acc[:, I_TDIV], np.nan), (flags & CHATTER) != 0)))
    if scenario.has_load_step:
        rows = [load_metrics(acc[i], scenario.r0, scenario.load_step_time_s, bool(diverged[i]))
                for i in range(G.shape[0])]
        for k in LOAD_METRIC_KEYS:
            cols[k] = np.array([np.nan if r[k] is None else r[k] for r in rows], dtype=float)
    return cols

"""The step-response metrics of SPEC section 7, as pure functions.

Every engine keeps ``wl`` as a piecewise Hermite curve (values, one-sided
slopes and, in the exact engine, curvatures at each node) and accumulates the
metrics on it, exactly for that curve, with :mod:`study.accumulator` (where
the 2 %, 10 % and 90 % thresholds are written). :func:`from_accumulator` turns an accumulator into
the SPEC metrics; :func:`step_metrics` applies the same accumulator to any
sampled response with known slopes, so the definitions are tested on
responses with closed forms.

Example
-------
>>> import numpy as np
>>> t = np.linspace(0, 5, 2001); tau = 0.5
>>> m = step_metrics(t, 1 - np.exp(-t / tau), np.exp(-t / tau) / tau, r0=1.0)
>>> float(round(m["rise_time_s"] / (tau * np.log(9)), 6))
1.0
"""

from __future__ import annotations

import math

import numpy as np

from . import accumulator as ac

METRIC_KEYS = (
    "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s",
    "steady_state_error", "peak_time_s", "stable", "settled",
)

# SPEC section 9, with a load step: the recovery of wl from the load torque applied at t_L
LOAD_METRIC_KEYS = ("load_dip_pct", "load_dip_time_s", "recovery_time_s", "iae_load")


def load_metrics(acc: np.ndarray, r0: float, t_load: float, diverged: bool = False) -> dict:
    """The recovery from a load step at ``t_load`` (s); ``None`` where the response gives no value.

    ``load_dip_pct``: how far ``wl`` falls below ``r0`` after the step, ``max(0, r0 - min wl) / r0 * 100``;
    ``load_dip_time_s``: when that lowest ``wl`` is reached; ``recovery_time_s``: from the step to the last
    exit from the 2 % band after it (0 if ``wl`` stays inside; ``None`` if it is outside at the horizon);
    ``iae_load``: the integral of ``abs(e_l)`` from the step to the horizon, rad.
    """
    if diverged:
        return {k: None for k in LOAD_METRIC_KEYS}
    settled = abs(acc[ac.I_EEND]) <= ac.BAND * r0
    tlast = acc[ac.I_TLAST]
    recovery = (float(tlast - t_load) if tlast > t_load else 0.0) if settled else None
    return {
        "load_dip_pct": float(max(0.0, r0 - acc[ac.I_WMIN]) / r0 * 100.0),
        "load_dip_time_s": float(acc[ac.I_TMIN]),
        "recovery_time_s": recovery,
        "iae_load": float(acc[ac.I_IAE] - acc[ac.I_IAE_LOAD]),
    }


# the metrics' order in a response's dict and in evaluate()'s table: the verdict first, SPEC's values, then settled
_ORDER = ("stable", *(k for k in METRIC_KEYS if k not in ("stable", "settled")), "settled")


def metric_columns(acc: np.ndarray, r0: float, diverged, stable) -> dict:
    """SPEC section 7 metrics of many engine accumulators at once, as numpy columns.

    Parameters
    ----------
    acc : ndarray, shape (n, N_ACC)
        One accumulator per row (:mod:`study.accumulator`; or a 1-D one).
    r0 : float
        Step amplitude, rad/s.
    diverged, stable : array_like of bool, shape (n,)
        The responses stopped at a divergence (every metric NaN), and the linearised loops' verdicts
        (``stable`` is it and not ``diverged``).

    Returns
    -------
    dict
        The metric keys (:data:`METRIC_KEYS`), in :func:`from_accumulator`'s order: float columns,
        NaN where that gives ``None``; ``stable`` and ``settled`` boolean. Row by row, its values are
        :func:`from_accumulator`'s (``tests/test_metrics.py``), which a single response keeps: numpy on one
        row costs 40 us, Python floats 2 us.
    """
    acc = np.atleast_2d(np.asarray(acc, dtype=float))
    div = np.broadcast_to(np.asarray(diverged, dtype=bool), acc.shape[:1])
    e_end = np.abs(acc[:, ac.I_EEND])
    settled = (e_end <= ac.BAND * r0) & ~div
    tlast = acc[:, ac.I_TLAST]
    values = {
        "itae": acc[:, ac.I_ITAE],
        "iae": acc[:, ac.I_IAE],
        "ise": acc[:, ac.I_ISE],
        "itse": acc[:, ac.I_ITSE],
        "overshoot_pct": np.fmax(0.0, acc[:, ac.I_WMAX] - r0) / r0 * 100.0,
        "rise_time_s": acc[:, ac.I_T90] - acc[:, ac.I_T10],  # NaN until both are crossed
        # last time outside the band; a response that never left it settled at 0
        "settling_time_s": np.where(settled, np.where(np.isnan(tlast), 0.0, tlast), np.nan),
        "steady_state_error": e_end,
        "peak_time_s": acc[:, ac.I_TPEAK],
    }
    cols = {k: np.where(div, np.nan, v) for k, v in values.items()}
    cols["stable"] = np.asarray(stable, dtype=bool) & ~div
    cols["settled"] = settled
    return {k: cols[k] for k in _ORDER}


def from_accumulator(acc: np.ndarray, r0: float, diverged: bool = False, stable: bool = True) -> dict:
    """SPEC section 7 metrics from an engine accumulator; ``None`` where SPEC says null (a population's at once:
    :func:`metric_columns`).

    Parameters
    ----------
    acc : ndarray
        The accumulator filled by :func:`study.accumulator.accumulate`.
    r0 : float
        Step amplitude, rad/s.
    diverged : bool
        The response was stopped at a divergence: every metric is ``None``.
    stable : bool
        The linearised loop's verdict; ``stable`` is it and not ``diverged``.
    """
    if diverged:
        out = {"stable": False, **{k: None for k in METRIC_KEYS if k != "stable"}}
        out["settled"] = False
        return out
    a = np.asarray(acc, dtype=float).tolist()  # Python floats: numpy's scalars cost a response 3 us here
    t10, t90 = a[ac.I_T10], a[ac.I_T90]
    e_end = abs(a[ac.I_EEND])
    settled = bool(e_end <= ac.BAND * r0)
    tlast = a[ac.I_TLAST]
    return {
        "stable": bool(stable),
        "itae": a[ac.I_ITAE],
        "iae": a[ac.I_IAE],
        "ise": a[ac.I_ISE],
        "itse": a[ac.I_ITSE],
        "overshoot_pct": max(0.0, a[ac.I_WMAX] - r0) / r0 * 100.0,
        "rise_time_s": None if (math.isnan(t10) or math.isnan(t90)) else t90 - t10,
        # last time outside the band; a response that never left it settled at 0
        "settling_time_s": (0.0 if math.isnan(tlast) else tlast) if settled else None,
        "steady_state_error": e_end,
        "peak_time_s": a[ac.I_TPEAK],
        "settled": settled,
    }


def step_metrics(t, wl, dwl, r0: float = 1.0) -> dict:
    """Metrics of a sampled step response with known slopes.

    Parameters
    ----------
    t : array_like
        Increasing times, s; the horizon is ``t[-1]``. Repeat a time to mark a
        kink (left slope on the first, right slope on the second sample).
    wl, dwl : array_like
        The output (rad/s) and its slope (rad/s^2) at ``t``.
    r0 : float
        Step amplitude.

    Returns
    -------
    dict
        The SPEC section 7 keys (``stable`` is True: no loop to judge).
    """
    t, wl, dwl = (np.asarray(a, dtype=float) for a in (t, wl, dwl))
    acc = np.zeros(ac.N_ACC)
    ac.acc_init(acc)
    acc[ac.I_WMAX] = wl[0]
    acc[ac.I_TPEAK] = t[0]
    for i in range(len(t) - 1):
        ac.accumulate_cubic(acc, t[i], t[i + 1], wl[i], wl[i + 1], dwl[i], dwl[i + 1], r0)
    acc[ac.I_EEND] = r0 - wl[-1]
    return from_accumulator(acc, r0)

"""Robustness of a tuning to the real plant: parameter sweeps, a seeded Monte Carlo of Table 1, the backlash limit.

The paper judges its gains on one nominal plant. This module varies the plant
(:func:`study.model_spec.with_plant`) and the backlash and collects the SPEC
section 7 metrics of each variation, through the batched :func:`study.evaluate`
(all gain sets of one plant and one scenario in one call).

What can be swept (:data:`SWEEP_NAMES`, in the spelling of the ``--sweep``
flag; the value's column is that name with ``-`` written ``_``):

=================  ==================================================================
``backlash-deg``   the backlash size, deg (read as the scenario's ``play`` says)
``Jm`` ... ``Tc``  a Table 1 parameter, SI units (:data:`PLANT_PARAMS`)
``inertia-ratio``  ``Jl/Jm`` (also accepted as ``Jl/Jm``) with the total inertia
                   ``Jm + Jl`` kept at the model's: the rigid-body response (the
                   drive's mechanical time constant) stays the same and only the
                   distribution of the inertia, hence the shaft resonance, moves.
                   The rows also carry the resulting ``Jm`` and ``Jl``.
=================  ==================================================================

Every table here has, per row, the SPEC section 7 metrics (NaN where SPEC says
null), the engine's diagnostics (``n_switches``, ``diverged``, ``t_diverged_s``,
``chattering``), the gains (``kp, ki, kp1, kd1``) and their name (``gains``), and
``meets_overshoot_limit``: the overshoot is finite and below the model's limit
(``[ga] overshoot_limit_pct``, 20 % for the paper, read through
:class:`study.objective.Objective`; strictly below, as the GA's objective reads
it). It says nothing about stability: ``stable`` is its own column.

Example
-------
>>> import study
>>> name, values = parse_sweep("backlash-deg=0:2:1")
>>> df = sweep(study.load_model(), "pi", None, name, values)
>>> list(df["backlash_deg"]), bool(df["meets_overshoot_limit"].all())
([0.0, 1.0, 2.0], True)
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from concurrent.futures import as_completed

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from .errors import StudyError
from .metrics import LOAD_METRIC_KEYS, METRIC_KEYS
from .model_spec import PLANT_KEYS, Model, with_plant
from .objective import Objective
from .plant import GAIN_NAMES
from .scenario import Scenario, check_number
from .simulation import check_gains, evaluate
from .workers import check_workers, worker_pool

PLANT_PARAMS = tuple(PLANT_KEYS)  # Jm, Jl, bm, bl, k, b, Td, Tc
BACKLASH = "backlash-deg"
INERTIA_RATIO = "inertia-ratio"
SWEEP_NAMES = (BACKLASH, *PLANT_PARAMS, INERTIA_RATIO)
SWEEP_ALIASES = {"Jl/Jm": INERTIA_RATIO, "backlash_deg": BACKLASH, "inertia_ratio": INERTIA_RATIO}
MAX_SWEEP_POINTS = 1000  # a plant parameter costs one discretisation (about 40 ms) per point: 40 s at the limit
DEFAULT_SPREAD = 0.2  # relative half-width of the Monte Carlo draws (issue 9: +-20 %)
MAX_MONTE_CARLO_SAMPLES = 10**6  # about 10 h on one core; beyond, a typo is likelier
MEETS = "meets_overshoot_limit"
DEFAULT_GAINS_NAME = "table3"  # the name of Table 3's gains when no gains are given
GIVEN_GAINS_NAME = "given"  # the name of one unnamed gain set
LIMIT_GRID = (0.0, 8.0, 0.5)  # deg: the default bracketing grid of :func:`overshoot_limit_backlash` (issue 9: 0 to 8 deg)
LIMIT_XTOL_DEG = 1e-3


# ----------------------------------------------------------------------------------------------------------- inputs

def column_name(name: str) -> str:
    """The column (and JSON key) of a swept value: the flag's spelling with ``-`` written ``_``."""
    return canonical_name(name).replace("-", "_")


def canonical_name(name: str) -> str:
    """A sweep name in the flag's spelling (:data:`SWEEP_NAMES`); aliases resolved, a StudyError otherwise."""
    name = SWEEP_ALIASES.get(name, name)
    if name not in SWEEP_NAMES:
        raise StudyError(f"unknown sweep parameter {name!r}; use one of {', '.join(SWEEP_NAMES)} (or Jl/Jm)")
    return name


def overshoot_limit_pct(model: Model) -> float:
    """The overshoot limit (%) of the model's ``[ga]`` (the GA's :class:`study.objective.Objective`)."""
    return float(Objective.from_model(model).overshoot_limit_pct)


def parse_sweep(text: str) -> tuple[str, np.ndarray]:
    """``NAME=START:STOP:STEP`` -> ``(NAME, values)``: ``START, START + STEP, ...`` up to ``STOP`` inclusive.

    ``STOP`` is included when it lies on the grid (to 1e-9 of a step). At most
    :data:`MAX_SWEEP_POINTS` values; each is rounded to 12 significant digits
    (``0:1:0.1`` gives ``0.3``, not ``0.30000000000000004``).

    Raises
    ------
    StudyError
        One line: unknown name, not three numbers, non-finite numbers, step <= 0,
        stop < start, too many points, or a value the parameter cannot take.

    Examples
    --------
    >>> parse_sweep("backlash-deg=0:2:0.5")
    ('backlash-deg', array([0. , 0.5, 1. , 1.5, 2. ]))
    """
    form = "--sweep NAME=START:STOP:STEP, e.g. backlash-deg=0:8:0.5"
    if not isinstance(text, str) or "=" not in text:
        raise StudyError(f"--sweep must be {form}; got {text!r}")
    name, _, spec = text.partition("=")
    name = canonical_name(name.strip())
    parts = spec.split(":")
    if len(parts) != 3:
        raise StudyError(f"--sweep {name}: give START:STOP:STEP (three numbers), got {spec!r}")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise StudyError(f"--sweep {name}: START:STOP:STEP must be numbers, got {spec!r}") from None
    if not all(map(math.isfinite, (start, stop, step))):
        raise StudyError(f"--sweep {name}: START:STOP:STEP must be finite, got {spec!r}")
    if step <= 0:
        raise StudyError(f"--sweep {name}: STEP must be > 0, got {parts[2]!r}")
    if stop < start:
        raise StudyError(f"--sweep {name}: STOP ({parts[1]}) is below START ({parts[0]}); give START <= STOP")
    count = math.floor((stop - start) / step + 1e-9) + 1
    if count > MAX_SWEEP_POINTS:
        raise StudyError(f"--sweep {name}: {count} points, above the limit of {MAX_SWEEP_POINTS}; take a larger STEP")
    values = np.array([float(f"{start + i * step:.12g}") for i in range(count)])
    check_values(name, values)
    return name, values


def check_values(name: str, values) -> np.ndarray:
    """Swept values as a float array: 1 to :data:`MAX_SWEEP_POINTS` of them, finite, in the parameter's range."""
    name = canonical_name(name)
    try:
        v = np.atleast_1d(np.asarray(values, dtype=float))
    except (TypeError, ValueError):
        raise StudyError(f"sweep {name}: values must be numbers, got {values!r}") from None
    if v.ndim != 1 or v.size == 0:
        raise StudyError(f"sweep {name}: give a list of at least one value")
    if v.size > MAX_SWEEP_POINTS:
        raise StudyError(f"sweep {name}: {v.size} values, above the limit of {MAX_SWEEP_POINTS}")
    positive = name == INERTIA_RATIO or (name in PLANT_KEYS and PLANT_KEYS[name][1])
    for x in v:
        check_number(f"sweep {name} value", x, positive=positive)
    return v


def one_set(model: Model, gains, what: str) -> np.ndarray:
    """The single gain set of ``gains`` (see :func:`named_gains`); a StudyError if there are several."""
    sets = named_gains(model, gains)
    if len(sets) != 1:
        raise StudyError(f"{what} takes one gain set, got {len(sets)}")
    return next(iter(sets.values()))


def named_gains(model: Model, gains) -> dict[str, np.ndarray]:
    """Gain sets by name: a mapping name -> (kp, ki, kp1, kd1), one set, (n, 4) sets, or None (Table 3).

    One unnamed set is called :data:`GIVEN_GAINS_NAME`, Table 3's
    :data:`DEFAULT_GAINS_NAME`, the rows of an (n, 4) array ``set0``, ``set1``, ...
    """
    if gains is None:
        return {DEFAULT_GAINS_NAME: check_gains(model.published_gains)[0]}
    if isinstance(gains, Mapping):
        if not gains:
            raise StudyError("gains: the mapping of named gain sets is empty")
        out = {}
        for name, g in gains.items():
            G = check_gains(g)
            if G.shape[0] != 1:
                raise StudyError(f"gains {name!r}: give one set (kp, ki, kp1, kd1) per name, got {G.shape[0]}")
            out[str(name)] = G[0]
        return out
    G = check_gains(gains)
    if G.shape[0] == 1 and np.ndim(gains) == 1:
        return {GIVEN_GAINS_NAME: G[0]}
    return {f"set{i}": g for i, g in enumerate(G)}


def scenario_of(model: Model, variant: str | None = None, scenario: Scenario | None = None, **settings) -> Scenario:
    """The scenario: ``scenario`` itself, or the model's defaults with ``variant`` and the settings (None: default).

    With ``scenario`` given, ``variant`` may only repeat its variant and the
    other settings must be None.
    """
    if scenario is None:
        return Scenario.from_model(model, variant=variant, **settings)
    if not isinstance(scenario, Scenario):
        raise StudyError(f"scenario must be a study.Scenario, got {type(scenario).__name__}")
    given = sorted(k for k, v in settings.items() if v is not None)
    if given or variant not in (None, scenario.variant):
        raise StudyError(f"give either scenario or the settings {given + (['variant'] if variant else [])}, not both")
    return scenario


# ----------------------------------------------------------------------------------------------------------- sweeps

def apply_change(model: Model, scenario: Scenario, name: str, value: float) -> tuple[Model, Scenario, dict]:
    """The model and scenario with one swept parameter set to ``value``, and the row's extra columns."""
    name = canonical_name(name)
    if name == BACKLASH:
        return model, scenario.replace(backlash_deg=float(value)), {}
    if name == INERTIA_RATIO:
        total = model.plant.Jm + model.plant.Jl
        Jm = total / (1.0 + float(value))
        return with_plant(model, Jm=Jm, Jl=total - Jm), scenario, {"Jm": Jm, "Jl": total - Jm}
    return with_plant(model, **{name: float(value)}), scenario, {}


def evaluate_sets(model: Model, scenario: Scenario, gains: dict[str, np.ndarray], engine="exact") -> pd.DataFrame:
    """One batched :func:`study.evaluate` of named gain sets (the names are not in the table)."""
    return evaluate(model, gains=np.array(list(gains.values())), scenario=scenario, engine=engine)


def assemble(frames: list[pd.DataFrame], leading: list[dict], names, limit_pct: float) -> pd.DataFrame:
    """Tables of :func:`evaluate_sets` stacked, each led by its ``leading`` values, ``gains`` and ``meets_overshoot_limit``.

    Built column-wise once (inserting columns into each small table costs more than its simulation).
    """
    body = pd.concat(frames, ignore_index=True)
    names = list(names)
    head = {k: np.repeat([d[k] for d in leading], len(names)) for k in leading[0]}
    head["gains"] = np.tile(np.array(names, dtype=object), len(frames))
    os_ = body["overshoot_pct"].to_numpy(float)
    body[MEETS] = np.isfinite(os_) & (os_ < limit_pct)
    return pd.concat([pd.DataFrame(head), body], axis=1)


def metrics_table(model: Model, scenario: Scenario, gains: dict[str, np.ndarray], engine="exact") -> pd.DataFrame:
    """:func:`evaluate_sets` with the columns ``gains`` (first) and ``meets_overshoot_limit`` (last)."""
    return assemble([evaluate_sets(model, scenario, gains, engine)], [{}], gains, overshoot_limit_pct(model))


def sweep(model: Model, variant: str | None, gains, name: str, values, *, scenario: Scenario | None = None,
          backlash_model: str | None = None, backlash_deg: float | None = None, horizon: float | None = None,
          r0: float | None = None, play: str | None = None, engine="exact") -> pd.DataFrame:
    """The metrics of each gain set at each value of one parameter.

    Parameters
    ----------
    model : Model
        The nominal plant.
    variant : str or None
        Controller structure (SPEC section 5); None: ``pi``.
    gains : mapping, array_like or None
        See :func:`named_gains` (None: Table 3's).
    name : str
        One of :data:`SWEEP_NAMES` (or an alias, :data:`SWEEP_ALIASES`).
    values : array_like
        The values, in the parameter's unit (deg for ``backlash-deg``, SI for Table 1, - for the ratio).
    scenario : Scenario, optional
        The whole setting at once (a load step, say); then leave ``variant`` and the settings below unset.
    backlash_model, backlash_deg, horizon, r0, play, engine
        The scenario, as :func:`study.simulate` (``backlash_deg`` is replaced by the swept value in a backlash sweep).

    Returns
    -------
    pandas.DataFrame
        One row per (value, gain set), values in the given order and gain sets
        in theirs: the value's column (:func:`column_name`), ``Jm`` and ``Jl``
        for an inertia-ratio sweep, ``gains``, then :func:`study.evaluate`'s
        columns and ``meets_overshoot_limit``. All gain sets of a value are
        simulated in one batched call; a plant change builds one model per value.
    """
    name = canonical_name(name)
    values = check_values(name, values)
    sets = named_gains(model, gains)
    base = scenario_of(model, variant, scenario, backlash_model=backlash_model, backlash_deg=backlash_deg,
                       horizon=horizon, r0=r0, play=play)
    col = column_name(name)
    frames, leading = [], []
    for v in values:
        m, sc, extra = apply_change(model, base, name, v)
        frames.append(evaluate_sets(m, sc, sets, engine))
        leading.append({col: float(v), **extra})
    return assemble(frames, leading, sets, overshoot_limit_pct(model))


def grid(model: Model, variant: str | None, gains, x: tuple[str, object], y: tuple[str, object], *,
         scenario: Scenario | None = None, backlash_model: str | None = None, backlash_deg: float | None = None,
         horizon: float | None = None, r0: float | None = None, play: str | None = None, engine="exact") -> pd.DataFrame:
    """Two parameters at once: :func:`sweep` of ``x = (name, values)`` at each value of ``y = (name, values)``.

    Returns the tidy table of the sweeps with the ``y`` value's column first
    (settings as :func:`sweep`). For a heat map (see
    :func:`study.report.robustness_figures.fig_heatmap`).
    """
    (xn, xv), (yn, yv) = x, y
    xn, yn = canonical_name(xn), canonical_name(yn)
    if xn == yn:
        raise StudyError(f"grid: the two parameters must differ, got {xn} twice")
    if INERTIA_RATIO in (xn, yn) and {xn, yn} & {"Jm", "Jl"}:
        raise StudyError("grid: the inertia ratio sets Jm and Jl; sweep it with another parameter")
    yv = check_values(yn, yv)
    base = scenario_of(model, variant, scenario, backlash_model=backlash_model, backlash_deg=backlash_deg,
                       horizon=horizon, r0=r0, play=play)
    frames = []
    for v in yv:
        m, sc, extra = apply_change(model, base, yn, v)
        df = sweep(m, None, gains, xn, xv, scenario=sc, engine=engine)
        lead = pd.DataFrame({k: np.full(len(df), val) for k, val in {column_name(yn): float(v), **extra}.items()})
        frames.append(pd.concat([lead, df], axis=1))
    return pd.concat(frames, ignore_index=True)


def backlash_gain_map(model: Model, variant: str | None, gains, backlash_degs, gain_scales, **settings) -> pd.DataFrame:
    """The metrics over backlash size x a common scale of all four gains (``gain_scale``, -), for a heat map.

    ``gains`` is one set (None: Table 3's); every scale of one backlash size is
    simulated in one batched call. Columns: ``backlash_deg``, ``gain_scale``,
    then those of :func:`sweep` (``gains`` is ``x<scale>``).
    """
    g0 = one_set(model, gains, "backlash_gain_map")
    scales = np.atleast_1d(np.asarray(gain_scales, dtype=float))
    if scales.ndim != 1 or not 1 <= scales.size <= MAX_SWEEP_POINTS:
        raise StudyError(f"backlash_gain_map: give 1 to {MAX_SWEEP_POINTS} gain scales")
    for x in scales:
        check_number("gain scale", x, positive=True)
    sets = {f"x{s:g}": g0 * s for s in scales}
    if len(sets) != len(scales):
        raise StudyError("backlash_gain_map: the gain scales must differ")
    df = sweep(model, variant, sets, BACKLASH, backlash_degs, **settings)
    df.insert(1, "gain_scale", df["gains"].map(dict(zip(sets, scales))).astype(float))
    return df


# ------------------------------------------------------------------------------------------------------ Monte Carlo

def sample_plants(model: Model, n: int, spread: float = DEFAULT_SPREAD, seed: int = 0) -> list[Model]:
    """``n`` models whose Table 1 parameters are each drawn uniformly within +-``spread`` of ``model``'s.

    Seeded (``numpy.random.default_rng(seed)``), one row of draws per sample in
    :data:`PLANT_PARAMS` order, so sample ``i`` does not depend on ``n``.

    Examples
    --------
    >>> from study import load_model
    >>> ms = sample_plants(load_model(), 3, spread=0.2, seed=1)
    >>> all(0.8 * 3300 <= m.plant.k <= 1.2 * 3300 for m in ms)
    True
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise StudyError(f"the number of samples must be a whole number >= 1, got {n!r}")
    if n > MAX_MONTE_CARLO_SAMPLES:
        raise StudyError(f"{n} samples is above the limit of {MAX_MONTE_CARLO_SAMPLES:.0e}; take fewer")
    if not (0.0 <= float(spread) < 1.0):
        raise StudyError(f"spread must be in [0, 1) (relative, e.g. 0.2 for +-20 %), got {spread!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise StudyError(f"seed must be a whole number >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    nominal = model.plant.as_dict()
    factors = rng.uniform(1.0 - spread, 1.0 + spread, size=(int(n), len(PLANT_PARAMS)))
    return [with_plant(model, **{p: nominal[p] * f for p, f in zip(PLANT_PARAMS, row)}) for row in factors]


LIMIT_CYCLE_COLUMNS = ("limit_cycle", "limit_cycle_frequency_rad_s", "limit_cycle_amplitude_rad")


def limit_cycle_columns(model: Model, scenario: Scenario, sets: dict) -> dict:
    """Whether each gain set oscillates forever on this plant: :func:`study.limit_cycle.measure_limit_cycle`.

    ``limit_cycle`` (the long exact simulation keeps switching the backlash mode
    over its measuring window without diverging, SPEC section 9), its frequency
    (rad/s) and amplitude (rad, half the peak-to-peak twist; NaN without a cycle).
    """
    from .limit_cycle import measure_limit_cycle  # its frequency responses import python-control

    cycles = [measure_limit_cycle(model, scenario.variant, g, scenario.backlash_model, scenario.backlash_deg,
                                  scenario.play, scenario.r0) for g in sets.values()]
    return {"limit_cycle": [c.sustained for c in cycles],
            "limit_cycle_frequency_rad_s": [c.frequency_rad_s if c.sustained else np.nan for c in cycles],
            "limit_cycle_amplitude_rad": [c.amplitude_rad if c.sustained else np.nan for c in cycles]}


def _sample_rows(models: list[Model], first: int, scenario: Scenario, sets: dict, engine,
                 limit_cycles: bool = False) -> pd.DataFrame:
    """The Monte Carlo rows of consecutive samples ``first, first + 1, ...`` (also a worker's task)."""
    frames = [evaluate_sets(m, scenario, sets, engine) for m in models]
    if limit_cycles:
        for m, f in zip(models, frames):
            for k, v in limit_cycle_columns(m, scenario, sets).items():
                f[k] = np.asarray(v, dtype=bool if k == "limit_cycle" else float)
    leading = [{"sample": first + i, **m.plant.as_dict()} for i, m in enumerate(models)]
    return assemble(frames, leading, sets, overshoot_limit_pct(models[0]))


def monte_carlo(model: Model, variant: str | None, gains_by_name, n: int, spread: float = DEFAULT_SPREAD, seed: int = 0, *,
                scenario: Scenario | None = None, backlash_model: str | None = None, backlash_deg: float | None = None,
                horizon: float | None = None, r0: float | None = None, play: str | None = None, engine="exact",
                workers: int = 1, limit_cycles: bool = False, progress: bool = False) -> pd.DataFrame:
    """Every gain set on ``n`` plants drawn by :func:`sample_plants` (each Table 1 parameter within +-``spread``).

    Parameters
    ----------
    gains_by_name : mapping or array_like or None
        The gain sets (see :func:`named_gains`); all of them meet the same plants.
    n, spread, seed
        As :func:`sample_plants`: the result is a function of the seed, and
        sample ``i`` is the same plant whatever ``n`` (and whatever ``workers``).
    workers : int
        Processes (1: this one). Samples are drawn here and split in
        contiguous chunks; each sample is simulated alone, so the table is
        bit-identical for any number of workers.
    limit_cycles : bool
        Also ask, for every row, whether the gain set oscillates forever on that
        plant (:func:`limit_cycle_columns`: one 30 s exact simulation more per
        row, about 10 ms).
    progress : bool
        A bar of the plants done on standard error, when that is a terminal.
    (others as :func:`sweep`)

    Returns
    -------
    pandas.DataFrame
        One row per (sample, gain set), sample-major: ``sample``, the sampled
        parameters (:data:`PLANT_PARAMS`, SI), ``gains`` (the name), then the
        columns of :func:`study.evaluate` and ``meets_overshoot_limit`` (and
        :data:`LIMIT_CYCLE_COLUMNS` with ``limit_cycles``).
    """
    workers = check_workers(workers)
    sets = named_gains(model, gains_by_name)
    scenario = scenario_of(model, variant, scenario, backlash_model=backlash_model, backlash_deg=backlash_deg,
                           horizon=horizon, r0=r0, play=play)
    models = sample_plants(model, n, spread, seed)
    # a few chunks per worker: balanced when some plants simulate longer; alone, twenty, for the progress bar
    size = math.ceil(n / (4 * workers)) if workers > 1 else math.ceil(n / 20)
    chunks = [(s, models[s:s + size]) for s in range(0, n, size)]
    with _progress_bar(n, progress) as bar:
        if workers == 1 or len(chunks) == 1:
            parts = []
            for s, part in chunks:
                parts.append(_sample_rows(part, s, scenario, sets, engine, limit_cycles))
                bar.update(len(part))
            return pd.concat(parts, ignore_index=True)
        with worker_pool(min(workers, len(chunks))) as ex:
            futures = {ex.submit(_sample_rows, part, s, scenario, sets, engine, limit_cycles): len(part)
                       for s, part in chunks}
            for f in as_completed(futures):
                bar.update(futures[f])
            return pd.concat([f.result() for f in futures], ignore_index=True)  # in the samples' order


def _progress_bar(n: int, progress: bool):
    """A bar of ``n`` plants on standard error when ``progress`` and that is a terminal; else one that does nothing."""
    from tqdm import tqdm

    return tqdm(total=n, unit="plant", file=sys.stderr, desc="Monte Carlo", dynamic_ncols=True,
                disable=None if progress else True)


def summarise_monte_carlo(df: pd.DataFrame) -> pd.DataFrame:
    """Per gain set: how many samples meet the limit, are stable, both; the ITAE and overshoot spread.

    Returns
    -------
    pandas.DataFrame
        One row per ``gains`` name (in order of appearance): ``n``,
        ``share_meets_limit``, ``share_stable``, ``share_meets_and_stable``,
        ``share_diverged``, ``itae_mean``, ``itae_median``, ``itae_p95``,
        ``itae_worst`` (rad s, over the samples that did not diverge),
        ``itae_worst_ok`` (over those that meet the limit and are stable),
        ``overshoot_max_pct``, ``settling_time_max_s`` (NaN if a sample did not settle), and
        ``share_limit_cycle`` when the table has the ``limit_cycle`` column.
    """
    rows = []
    for name, d in df.groupby("gains", sort=False):
        itae = d["itae"].to_numpy(float)
        fin = itae[np.isfinite(itae)]
        settle = d["settling_time_s"].to_numpy(float)
        meets, stable = d[MEETS].to_numpy(bool), d["stable"].to_numpy(bool)
        rows.append({
            "gains": name, "n": len(d), "share_meets_limit": meets.mean(), "share_stable": stable.mean(),
            "share_meets_and_stable": (meets & stable).mean(), "share_diverged": d["diverged"].to_numpy(bool).mean(),
            "itae_mean": fin.mean() if fin.size else np.nan, "itae_median": np.median(fin) if fin.size else np.nan,
            "itae_p95": np.percentile(fin, 95) if fin.size else np.nan, "itae_worst": fin.max() if fin.size else np.nan,
            "itae_worst_ok": itae[meets & stable].max() if (meets & stable).any() else np.nan,
            "overshoot_max_pct": np.nanmax(d["overshoot_pct"].to_numpy(float)) if fin.size else np.nan,
            "settling_time_max_s": settle.max() if np.all(np.isfinite(settle)) else np.nan,
            **({"share_limit_cycle": d["limit_cycle"].to_numpy(bool).mean()} if "limit_cycle" in d else {}),
        })
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------- the backlash limit

def first_loss(values: np.ndarray, meets: np.ndarray) -> int | None:
    """Index of the first value that breaks the limit after one that met it; None if it never breaks.

    0 when the very first value breaks it (the limit is not met at the start of the range).
    """
    bad = np.flatnonzero(~np.asarray(meets, bool))
    return None if bad.size == 0 else int(bad[0])


def refine_loss(model: Model, scenario: Scenario, gains: np.ndarray, lo: float, hi: float,
                xtol: float = LIMIT_XTOL_DEG, engine="exact") -> float:
    """The backlash (deg) in ``[lo, hi]`` where the overshoot crosses the limit, by :func:`scipy.optimize.brentq`.

    The limit must be met at ``lo`` and broken at ``hi``. Brent's method runs on
    the continuous ``overshoot_pct - limit``; a diverged response (overshoot
    null) counts as ``+limit`` (broken), so a jump to divergence is located as
    the sign change it is. Accurate to ``xtol`` deg.
    """
    limit = overshoot_limit_pct(model)
    G = np.asarray(gains, float)[None, :]

    def excess(deg: float) -> float:
        os_ = evaluate(model, gains=G, scenario=scenario.replace(backlash_deg=deg), engine=engine)["overshoot_pct"][0]
        return float(os_ - limit) if math.isfinite(os_) else limit

    f_hi = excess(hi)
    if f_hi == 0.0:  # exactly at the limit: it breaks there (the limit is strict)
        return float(hi)
    return float(brentq(excess, lo, hi, xtol=xtol))


def overshoot_limit_backlash(model: Model, variant: str | None, gains=None, *, lo: float = LIMIT_GRID[0],
                             hi: float = LIMIT_GRID[1], step: float = LIMIT_GRID[2], xtol: float = LIMIT_XTOL_DEG,
                             scenario: Scenario | None = None, backlash_model: str | None = None,
                             horizon: float | None = None, r0: float | None = None, play: str | None = None,
                             engine="exact") -> float:
    """The backlash size (deg) at which a gain set stops meeting the overshoot limit.

    A sweep over ``lo, lo + step, ..., hi`` brackets the first loss; Brent's
    method (:func:`refine_loss`) refines it to ``xtol``.

    Returns
    -------
    float
        The backlash (deg) where the limit is first lost; ``lo`` if it is not
        met even at ``lo``; ``math.inf`` if it holds on the whole grid.

    Notes
    -----
    The overshoot need not be monotone in the backlash (Table 3's gains under
    ``pi`` lose overshoot as the play grows; under ``feedback`` they gain it).
    The answer is the *first* loss seen on the grid: a gain set that fails and
    then recovers at larger backlash is reported at its first failure (the
    sweep itself shows the recovery), and an excursion above the limit that
    starts and ends between two grid points is not seen: take a finer ``step``.
    """
    g = one_set(model, gains, "overshoot_limit_backlash")
    xtol = check_number("xtol (deg)", xtol, positive=True)
    _, values = parse_sweep(f"{BACKLASH}={lo!r}:{hi!r}:{step!r}")
    sc = scenario_of(model, variant, scenario, backlash_model=backlash_model, horizon=horizon, r0=r0, play=play)
    df = sweep(model, None, {"g": g}, BACKLASH, values, scenario=sc, engine=engine)
    return limit_on_sweep(model, sc, g, df, xtol, engine)


def limit_on_sweep(model: Model, scenario: Scenario, g: np.ndarray, rows: pd.DataFrame, xtol: float = LIMIT_XTOL_DEG,
                   engine="exact") -> float:
    """The backlash (deg) of the first loss of the limit on one gain set's backlash-sweep rows, refined.

    The rows (of :func:`sweep`, sorted here by ``backlash_deg``) bracket the
    first loss (:func:`first_loss`) and :func:`refine_loss` refines it; returns
    as :func:`overshoot_limit_backlash`.
    """
    rows = rows.sort_values("backlash_deg")
    values, meets = rows["backlash_deg"].to_numpy(float), rows[MEETS].to_numpy(bool)
    j = first_loss(values, meets)
    if j is None:
        return math.inf
    if j == 0:
        return float(values[0])
    return refine_loss(model, scenario, g, float(values[j - 1]), float(values[j]), xtol, engine)


# ------------------------------------------------------------------------------------------------------------ JSON

def json_value(v):
    """A JSON-safe scalar: Python numbers and bools, None for NaN (SPEC: null) and for inf."""
    if v is None or isinstance(v, (bool, np.bool_)):
        return None if v is None else bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def json_rows(df: pd.DataFrame) -> list[dict]:
    """The rows of a table as JSON-safe objects (``json.dumps(..., allow_nan=False)`` accepts them)."""
    cols = list(df.columns)
    return [{c: json_value(v) for c, v in zip(cols, row)} for row in df.itertuples(index=False, name=None)]


ROW_KEYS = ("gains", *METRIC_KEYS, MEETS, "n_switches", "diverged", "t_diverged_s")


def row_keys(scenario: Scenario) -> list[str]:
    """The keys of a JSON row: :data:`ROW_KEYS`, and the recovery metrics when the scenario has a load step."""
    return list(ROW_KEYS) + (list(LOAD_METRIC_KEYS) if scenario.has_load_step else [])


def robustness_report(model: Model, variant: str | None = None, gains=None, *, sweep_spec=None,
                      monte_carlo_n: int | None = None, spread: float = DEFAULT_SPREAD, seed: int = 0, workers: int = 1,
                      scenario: Scenario | None = None, backlash_model: str | None = None, backlash_deg: float | None = None,
                      horizon: float | None = None, r0: float | None = None, play: str | None = None,
                      engine="exact", limit_cycles: bool = False, progress: bool = False) -> dict:
    """The JSON object of ``backlash-study robustness --json`` (SPEC section 9): a sweep or a Monte Carlo
    (``progress``: its bar on standard error, when that is a terminal).

    Parameters
    ----------
    sweep_spec : str or (name, values), optional
        ``NAME=START:STOP:STEP`` (:func:`parse_sweep`) or its parsed form.
    monte_carlo_n : int, optional
        The number of Monte Carlo samples (``--monte-carlo N``), with ``spread``
        (``--spread``), ``seed`` (``--seed``) and ``workers``. Exactly one of
        ``sweep_spec`` and ``monte_carlo_n``.
    limit_cycles : bool
        A Monte Carlo also says whether each row oscillates forever (``--limit-cycles``,
        :data:`LIMIT_CYCLE_COLUMNS`; the summary then has ``share_limit_cycle``).
    (others as :func:`sweep`)

    Returns
    -------
    dict
        Common keys: the scenario (``variant``, ``backlash_model``,
        ``backlash_deg``, ``play``, ``alpha_rad``, ``horizon_s``, ``r0``),
        ``model``, ``overshoot_limit_pct``, ``gains`` (name -> ``{kp, ki, kp1,
        kd1}``) and ``rows``. Each row holds ``gains`` (the name), the section 7
        metrics, ``meets_overshoot_limit``, ``n_switches``, ``diverged``,
        ``t_diverged_s`` (and the recovery metrics of a load step, when there is one), and:

        - a sweep: ``sweep`` (NAME in the flag's spelling) and, per row, the value
          under NAME with ``-`` written ``_`` (plus ``Jm``, ``Jl`` for the inertia
          ratio); a backlash sweep adds ``overshoot_limit_backlash_deg`` (name ->
          deg, refined as :func:`overshoot_limit_backlash` does on the sweep's own
          grid; null when the limit holds on the whole sweep);
        - a Monte Carlo: ``monte_carlo`` (``{n, spread, seed}``), ``parameters``
          (the sampled names), ``summary`` (:func:`summarise_monte_carlo`, one
          object per gain set) and, per row, ``sample`` and the sampled parameters.

        Every value is JSON-safe: null where SPEC says null (and never NaN).
    """
    if (sweep_spec is None) == (monte_carlo_n is None):
        raise StudyError("robustness: give exactly one of --sweep NAME=START:STOP:STEP and --monte-carlo N")
    sets = named_gains(model, gains)
    sc = scenario_of(model, variant, scenario, backlash_model=backlash_model, backlash_deg=backlash_deg,
                     horizon=horizon, r0=r0, play=play)
    out = {**sc.as_dict(), "model": model.name, "overshoot_limit_pct": overshoot_limit_pct(model),
           "gains": {k: dict(zip(GAIN_NAMES, map(float, g))) for k, g in sets.items()}}
    if sweep_spec is not None:
        name, values = parse_sweep(sweep_spec) if isinstance(sweep_spec, str) else sweep_spec
        name = canonical_name(name)
        if name == BACKLASH and sc.backlash_model == "none":
            raise StudyError("--sweep backlash-deg with the backlash model none (the rigid gear, no play) gives one "
                             "result for every size; choose --backlash-model deadzone or physical")
        df = sweep(model, None, sets, name, values, scenario=sc, engine=engine)
        extra = [column_name(name)] + (["Jm", "Jl"] if name == INERTIA_RATIO else [])
        out.update({"sweep": name, "rows": json_rows(df[extra + row_keys(sc)])})
        if name == BACKLASH:
            out["overshoot_limit_backlash_deg"] = {
                k: json_value(limit_on_sweep(model, sc, sets[k], d, engine=engine)) for k, d in df.groupby("gains", sort=False)}
        return out
    df = monte_carlo(model, None, sets, monte_carlo_n, spread, seed, scenario=sc, workers=workers, engine=engine,
                     limit_cycles=limit_cycles, progress=progress)
    cycle_keys = list(LIMIT_CYCLE_COLUMNS) if limit_cycles else []
    out.update({"monte_carlo": {"n": int(monte_carlo_n), "spread": float(spread), "seed": int(seed)},
                "parameters": list(PLANT_PARAMS), "summary": json_rows(summarise_monte_carlo(df)),
                "rows": json_rows(df[["sample", *PLANT_PARAMS, *row_keys(sc), *cycle_keys]])})
    return out



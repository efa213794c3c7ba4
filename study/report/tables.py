"""Campaign results -> the report's tables (tidy DataFrames, written as CSV).

Every number of the report comes from one of these tables. Inputs are the
campaign folders under ``results/report/`` (see :data:`CAMPAIGNS`) and the
paper-gains tables of :mod:`study.report.paper_gains`.

Tables (columns documented in each builder):

=================  ==================================================================
ledger             the claim ledger: each claim of SPEC section 1, the reproduced value,
                   the reading, the verdict and the evidence
closest_reading    per variant, the reading of Table 3's gains closest to the paper
ga_distribution    per variant and GA reading: the best-ITAE distribution of the seeds
ga_runs            every GA run, with its gains' distance to Table 3's
convergence        per variant, GA reading and generation: median and IQR of the best J
gain_distance      per variant and GA reading: how far the GA's gains are from Table 3's
bounds             the GA's result under other search bounds
readings           the GA's result under other backlash models and play readings
baselines          other optimisers at the same budget, one row per run
baselines_summary  per optimiser and variant: the seeds' ITAE, feasible and stall shares,
                   with the Haupt GA on the same seeds as a reference
best_known         per variant: the lowest ITAE found by any run of any campaign
margins            the contact loop's gain, phase and delay margins, Table 3 and best-known
=================  ==================================================================
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from .. import linear
from ..model_spec import Model
from ..plant import VARIANTS
from .beyond import TABLE3
from .paper_gains import published

CAMPAIGNS = {
    "ga-haupt": "GA, Haupt & Haupt reading (Table 2), 50 seeds",
    "ga-matlab": "GA, MATLAB ga defaults reading, 50 seeds",
    "bounds-tight": "GA (Haupt), bounds Table 3 +-50 %",
    "bounds-wide": "GA (Haupt), bounds 5x wider",
    "readings": "GA (Haupt), pi, deadzone and physical backlash, total play and half-play",
    "baselines": "DE, Nelder-Mead, CMA-ES, pymoo GA at the GA's budget",
}
GENES = ("kp", "ki", "kp1", "kd1")
# which gains act in each variant: pi ignores the compensator's
ACTIVE_GENES = {"pi": ("kp", "ki"), "parallel": GENES, "feedback": GENES, "series": GENES}
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20261214
STALL_MARGIN = 0.10
"""A run *stalls* when its ITAE ends more than this fraction above the best-known ITAE of its variant
(:func:`best_known_table`: the lowest of any feasible run of any campaign), or when it is infeasible."""
# the campaign whose runs are the GA's reference rows of the baselines' summary (the seeds of the baselines)
GA_REFERENCE_CAMPAIGN = "ga-haupt"


def load_campaign(results: Path, name: str) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """One campaign folder: (results table, concatenated histories, manifest)."""
    folder = Path(results) / name
    df = pd.read_parquet(folder / "results.parquet")
    df.insert(0, "campaign", name)
    hists = sorted((folder / "histories").glob("*.csv"))
    keys = set(df["key"])
    h = pd.concat([pd.read_csv(p) for p in hists if p.stem in keys], ignore_index=True) if hists else pd.DataFrame()
    manifest = json.loads((folder / "manifest.json").read_text())
    return df, h, manifest


def bootstrap_median_ci(x, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI of the median (seeded: the same data give the same interval)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < 2 or np.all(x == x[0]):
        v = float(x[0]) if x.size else math.nan
        return v, v
    res = stats.bootstrap((x,), np.median, n_resamples=BOOTSTRAP_RESAMPLES, confidence_level=level,
                          method="percentile", random_state=np.random.default_rng(BOOTSTRAP_SEED))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def gain_log_distance(df: pd.DataFrame, paper_gains) -> pd.DataFrame:
    """Per run: ``log10(g / g_paper)`` of each gain and the RMS over the variant's active gains."""
    out = pd.DataFrame(index=df.index)
    for g, gp in zip(GENES, paper_gains):
        out[f"log10_{g}_ratio"] = np.log10(df[g] / gp)
    out["gain_distance_log10"] = np.nan
    for v, idx in df.groupby("variant").groups.items():
        cols = [f"log10_{g}_ratio" for g in ACTIVE_GENES[v]]
        out.loc[idx, "gain_distance_log10"] = np.sqrt((out.loc[idx, cols] ** 2).mean(axis=1))
    return out


def ga_runs_table(runs: pd.DataFrame, model: Model) -> pd.DataFrame:
    """Every GA run (campaigns ga-haupt, ga-matlab), with ``log10_<gain>_ratio`` and ``gain_distance_log10``."""
    df = runs.reset_index(drop=True)
    return pd.concat([df, gain_log_distance(df, model.published_gains)], axis=1)


def ga_distribution_table(ga_runs: pd.DataFrame, paper: pd.DataFrame, best: pd.DataFrame,
                          model: Model) -> pd.DataFrame:
    """Per campaign, variant and GA reading: the distribution of the seeds' best ITAE.

    ``ga_runs`` is :func:`ga_runs_table`'s (runs with their gain distances).

    Columns: ``campaign, variant, ga, runs``; ``itae_median, itae_ci_low,
    itae_ci_high`` (bootstrap 95 % CI of the median), ``itae_q25, itae_q75,
    itae_min, itae_max``; ``overshoot_median, overshoot_q25, overshoot_q75``
    (%); ``feasible_share`` (stable and overshoot below the limit); ``kp, ki, kp1, kd1``
    (medians); ``share_below_paper_itae`` (runs below the paper's ITAE);
    ``paper_gains_itae`` (Table 3's gains, physical, 1 deg total, 5 s);
    ``share_below_paper_gains`` (runs better than that);
    ``best_known_itae`` and ``median_gap_pct`` (median above best-known, %);
    ``median_gain_distance_log10``.
    """
    pub = published(model)
    ref = paper[(paper.backlash_model == "physical") & (paper.play == "total") & (paper.horizon_s == model.horizon)]
    ref = ref.set_index("variant")["itae"]
    bk_itae = best.set_index("variant")["itae"]
    rows = []
    for (camp, v, ga), g in ga_runs.groupby(["campaign", "variant", "ga"], sort=False):
        itae = g["itae"].to_numpy(float)
        lo, hi = bootstrap_median_ci(itae)
        pg = float(ref.get(v, math.nan))
        bk = float(bk_itae.get(v, math.nan))
        med = float(np.nanmedian(itae))
        rows.append({
            "campaign": camp, "variant": v, "ga": ga, "runs": len(g),
            "itae_median": med, "itae_ci_low": lo, "itae_ci_high": hi,
            "itae_q25": float(np.nanquantile(itae, 0.25)), "itae_q75": float(np.nanquantile(itae, 0.75)),
            "itae_min": float(np.nanmin(itae)), "itae_max": float(np.nanmax(itae)),
            "overshoot_median": float(g["overshoot_pct"].median()),
            "overshoot_q25": float(g["overshoot_pct"].quantile(0.25)),
            "overshoot_q75": float(g["overshoot_pct"].quantile(0.75)),
            "feasible_share": float(g["feasible"].mean()),
            **{k: float(g[k].median()) for k in GENES},
            "share_below_paper_itae": float(np.mean(itae < pub["itae"])),
            "paper_gains_itae": pg,
            "share_below_paper_gains": float(np.mean(itae < pg)) if np.isfinite(pg) else math.nan,
            "best_known_itae": bk, "median_gap_pct": 100 * (med / bk - 1),
            "median_gain_distance_log10": float(g["gain_distance_log10"].median()),
            "n_simulations_median": float(g["n_simulations"].median()),
            "wall_s_median": float(g["wall_s"].median()),
        })
    return pd.DataFrame(rows)


def convergence_table(hist: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """Per variant, GA reading and generation: ``best_median, best_q25, best_q75`` of the best J so far,
    ``feasible_share`` (runs whose best is feasible) and ``n_simulations_median``."""
    meta = runs[["key", "variant", "ga"]]
    h = hist.merge(meta, on="key", how="inner")
    g = h.groupby(["variant", "ga", "generation"], sort=False)["best_objective"]
    out = pd.DataFrame({
        "best_median": g.median(), "best_q25": g.quantile(0.25), "best_q75": g.quantile(0.75),
        "feasible_share": g.apply(lambda x: float(np.mean(x < 1e5))),
    })
    out["n_simulations_median"] = h.groupby(["variant", "ga", "generation"], sort=False)["n_simulations"].median()
    return out.reset_index()


def gain_distance_table(ga_runs: pd.DataFrame) -> pd.DataFrame:
    """Per variant and GA reading: median ``log10(g/g_paper)`` of each active gain (NaN for inactive ones),
    the median RMS distance, and the share of runs within a factor 1.5 of Table 3 in every active gain."""
    rows = []
    for (v, ga), g in ga_runs.groupby(["variant", "ga"], sort=False):
        row = {"variant": v, "ga": ga, "runs": len(g)}
        within = np.ones(len(g), bool)
        for gene in GENES:
            col = g[f"log10_{gene}_ratio"]
            active = gene in ACTIVE_GENES[v]
            row[f"median_log10_{gene}_ratio"] = float(col.median()) if active else math.nan
            row[f"median_{gene}_ratio"] = float(10 ** col.median()) if active else math.nan
            if active:
                within &= np.abs(col.to_numpy()) <= math.log10(1.5)
        row["median_gain_distance_log10"] = float(g["gain_distance_log10"].median())
        row["share_within_1p5x"] = float(within.mean())
        rows.append(row)
    return pd.DataFrame(rows)


def bounds_table(default: pd.DataFrame, others: dict[str, tuple[pd.DataFrame, dict]], model: Model) -> pd.DataFrame:
    """The GA (Haupt) under other bounds, beside the default bounds' runs of the same seeds.

    Columns: ``bounds`` (default, tight, wide), ``variant``, ``lower``,
    ``upper`` (as text), ``runs``, ``itae_median, itae_ci_low, itae_ci_high,
    itae_min, itae_max``, ``feasible_share``, median gains, and
    ``median_change_pct`` (against the default bounds on the same seeds).
    """
    rows = []
    base = {}
    for name, (df, manifest) in {"default": (default, None), **others}.items():
        lower = manifest["settings"]["lower"] if manifest else list(model.ga["lower"])
        upper = manifest["settings"]["upper"] if manifest else list(model.ga["upper"])
        for v, g in df.groupby("variant", sort=False):
            if name == "default":
                # the same variants and seeds as the other bounds' runs
                seeds = set().union(*[set(o[0][o[0].variant == v]["seed"]) for o in others.values()])
                if not seeds:
                    continue
                g = g[g["seed"].isin(seeds)]
                base[v] = float(g["itae"].median())
            lo, hi = bootstrap_median_ci(g["itae"])
            med = float(g["itae"].median())
            rows.append({"bounds": name, "variant": v, "lower": ", ".join(f"{x:g}" for x in lower),
                         "upper": ", ".join(f"{x:g}" for x in upper), "runs": len(g), "itae_median": med,
                         "itae_ci_low": lo, "itae_ci_high": hi, "itae_min": float(g["itae"].min()),
                         "itae_max": float(g["itae"].max()), "feasible_share": float(g["feasible"].mean()),
                         **{k: float(g[k].median()) for k in GENES},
                         "median_change_pct": 100 * (med / base[v] - 1) if v in base else math.nan})
    return pd.DataFrame(rows)


def readings_table(df: pd.DataFrame, paper: pd.DataFrame, model: Model) -> pd.DataFrame:
    """The GA (Haupt) under each backlash model and play reading, on the same seeds.

    Columns: ``variant, backlash_model, play, runs``, ``itae_median,
    itae_ci_low, itae_ci_high, itae_min, itae_max``, ``feasible_share``,
    median gains, ``paper_gains_itae`` (Table 3's gains, same reading) and
    ``median_change_pct`` (against physical backlash, total play).
    """
    rows = []
    ref = paper[paper.horizon_s == model.horizon].set_index(["variant", "backlash_model", "play"])["itae"]
    for (v, bm, pl), g in df.groupby(["variant", "backlash_model", "play"], sort=False):
        lo, hi = bootstrap_median_ci(g["itae"])
        rows.append({"variant": v, "backlash_model": bm, "play": pl, "runs": len(g),
                     "itae_median": float(g["itae"].median()), "itae_ci_low": lo, "itae_ci_high": hi,
                     "itae_min": float(g["itae"].min()), "itae_max": float(g["itae"].max()),
                     "feasible_share": float(g["feasible"].mean()), **{k: float(g[k].median()) for k in GENES},
                     "paper_gains_itae": float(ref.get((v, bm, pl), math.nan))})
    out = pd.DataFrame(rows)
    base = out[(out.backlash_model == "physical") & (out.play == "total")].set_index("variant")["itae_median"]
    out["median_change_pct"] = [100 * (m / base[v] - 1) if v in base.index else math.nan
                                for v, m in zip(out["variant"], out["itae_median"])]
    return out


def baselines_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per baseline run: ``optimizer, variant, seed, itae, overshoot_pct, feasible``, gains,
    ``n_simulations, wall_s``."""
    cols = ["optimizer", "variant", "seed", "itae", "overshoot_pct", "rise_time_s", "feasible", *GENES,
            "n_simulations", "wall_s"]
    return df[cols].reset_index(drop=True)


def stalled_runs(runs: pd.DataFrame, best: pd.DataFrame, margin: float = STALL_MARGIN) -> pd.Series:
    """Per run of ``runs``: whether it stalls, i.e. is infeasible or ends with an ITAE more than ``margin``
    (:data:`STALL_MARGIN`) above the ``itae`` of its variant in ``best`` (:func:`best_known_table`'s). A missing
    ITAE, or a variant without a best-known run, counts as a stall."""
    threshold = (1 + margin) * runs["variant"].map(best.set_index("variant")["itae"])
    return ~runs["feasible"].astype(bool) | ~(runs["itae"] <= threshold)


def _summary_row(g: pd.DataFrame, stalled: pd.Series) -> dict:
    """The ITAE, feasible and stall statistics of one optimiser's runs on one variant."""
    itae = g["itae"].to_numpy(float)
    lo, hi = bootstrap_median_ci(itae)
    return {"runs": len(g), "itae_median": float(np.nanmedian(itae)), "itae_ci_low": lo, "itae_ci_high": hi,
            "itae_min": float(np.nanmin(itae)), "itae_max": float(np.nanmax(itae)),
            "feasible_share": float(g["feasible"].mean()), "stalled": int(stalled.sum()),
            "stall_share": float(stalled.mean())}


def baselines_summary_table(baselines: pd.DataFrame, ga: pd.DataFrame, best: pd.DataFrame,
                            margin: float = STALL_MARGIN) -> pd.DataFrame:
    """Per optimiser and variant: how the baselines' seeds end, and the GA on the same seeds as a reference.

    ``baselines`` holds the baselines campaign's runs, ``ga`` the reference campaign's
    (:data:`GA_REFERENCE_CAMPAIGN`; only its runs of the baselines' variants and seeds are used) and
    ``best`` :func:`best_known_table`'s rows. Rows are in :data:`study.plant.VARIANTS` order, the
    baselines first and the GA last within a variant.

    Columns: ``variant, optimizer`` (``ga`` for the reference), ``campaign``
    (``baselines`` or the reference's), ``reference`` (the GA's row),
    ``runs`` (seeds); ``itae_median, itae_ci_low, itae_ci_high`` (bootstrap
    95 % CI of the median), ``itae_min, itae_max``; ``feasible_share``;
    ``best_known_itae`` (the variant's, over every campaign);
    ``stall_itae`` (``(1 + margin)`` times that); ``stalled`` (runs above
    ``stall_itae`` or infeasible, :func:`stalled_runs`) and ``stall_share``.
    """
    seeds = baselines.groupby("variant")["seed"].unique()
    ref = ga[ga["variant"].isin(seeds.index)]
    ref = ref[[s in seeds[v] for v, s in zip(ref["variant"], ref["seed"])]]
    bk = best.set_index("variant")["itae"]
    rows = []
    for reference, runs in ((False, baselines), (True, ref)):
        stalled = stalled_runs(runs, best, margin)
        for (v, opt, camp), g in runs.groupby(["variant", "optimizer", "campaign"], sort=False):
            rows.append({"variant": v, "optimizer": opt, "campaign": camp, "reference": reference,
                         **_summary_row(g, stalled.loc[g.index]), "best_known_itae": float(bk.get(v, math.nan)),
                         "stall_itae": (1 + margin) * float(bk.get(v, math.nan))})
    order = {v: i for i, v in enumerate(VARIANTS)}
    cols = ["variant", "optimizer", "campaign", "reference", "runs", "itae_median", "itae_ci_low", "itae_ci_high",
            "itae_min", "itae_max", "feasible_share", "best_known_itae", "stall_itae", "stalled", "stall_share"]
    out = pd.DataFrame(rows, columns=cols)
    return out.sort_values("variant", key=lambda s: s.map(order), kind="stable").reset_index(drop=True)


def best_known_table(all_runs: pd.DataFrame) -> pd.DataFrame:
    """Per variant, the feasible run of lowest ITAE in any campaign: ``variant, itae, overshoot_pct,
    rise_time_s, settling_time_s``, gains, and where it came from (``campaign, optimizer, ga, seed``)."""
    f = all_runs[all_runs["feasible"] & np.isfinite(all_runs["itae"])]
    idx = f.groupby("variant", sort=False)["itae"].idxmin()
    cols = ["variant", "itae", "overshoot_pct", "rise_time_s", "settling_time_s", *GENES, "campaign", "optimizer",
            "ga", "seed"]
    out = f.loc[idx, cols].reset_index(drop=True)
    order = {v: i for i, v in enumerate(VARIANTS)}
    return out.sort_values("variant", key=lambda s: s.map(order)).reset_index(drop=True)


def margins_table(model: Model, best: pd.DataFrame) -> pd.DataFrame:
    """The contact loop (Pade(5) delay) for Table 3's and the best-known gains of each variant.

    Columns: ``variant, gains_source`` (``table3`` or ``best_known``), gains,
    ``stable_linear``, ``max_real_pole`` (1/s), ``gain_margin_db``,
    ``phase_margin_deg``, ``gain_crossover_rad_s``, ``phase_crossover_rad_s``,
    ``delay_margin_s``.
    """
    rows = []
    bk = best.set_index("variant")
    for v in VARIANTS:
        sources = [("table3", tuple(model.published_gains))]
        if v in bk.index:
            sources.append(("best_known", tuple(float(bk.loc[v, g]) for g in GENES)))
        for src, gains in sources:
            pmax = float(linear.max_real_poles(model.plant, v, np.array([gains]))[0])
            row = {"variant": v, "gains_source": src, **dict(zip(GENES, gains)), "stable_linear": pmax < 0,
                   "max_real_pole": pmax}
            m = linear.margins(model.plant, v, gains)
            if pmax >= 0:  # margins of an unstable loop are not margins
                m = {k: math.nan for k in m}
            rows.append(row | m)
    return pd.DataFrame(rows)


def closest_reading_table(paper: pd.DataFrame) -> pd.DataFrame:
    """Per variant (and ``all``), the stable reading of Table 3's gains with the smallest ``distance``."""
    ok = paper[paper["stable"] & np.isfinite(paper["distance"])]
    rows = [ok.loc[g["distance"].idxmin()] for _, g in ok.groupby("variant", sort=False)]
    out = pd.DataFrame(rows).reset_index(drop=True)
    if len(ok):
        best = ok.loc[ok["distance"].idxmin()].copy()
        best["variant"] = f"all (best: {best['variant']})"
        out = pd.concat([out, best.to_frame().T], ignore_index=True)
    return out


# -- the claim ledger -------------------------------------------------------------------------------------------

REPRODUCED, NOT_REPRODUCED, UNDERSPECIFIED = "reproduced", "not reproduced", "underspecified"
_COMPARE = {"<=": lambda x, y: x <= y, ">=": lambda x, y: x >= y, "<": lambda x, y: x < y, ">": lambda x, y: x > y}


@dataclass(frozen=True)
class VerdictRule:
    """How the ledger judges one claim: *reproduced* when ``measure op threshold`` holds, else *not reproduced*.

    Attributes
    ----------
    measure : str
        What is compared with the threshold, in words (the report prints it).
    op : str
        ``<=``, ``>=``, ``<`` or ``>``. A missing measure (NaN) never passes.
    threshold : float
        The threshold, in ``unit``.
    unit : str
        The unit of the measure and the threshold.
    why : str
        Why this threshold.
    """

    measure: str
    op: str
    threshold: float
    unit: str
    why: str

    def __post_init__(self):
        if self.op not in _COMPARE:
            raise ValueError(f"VerdictRule.op must be one of {', '.join(_COMPARE)}, got {self.op!r}")

    def passes(self, value: float) -> bool:
        """Whether ``value`` (the measure) meets the rule."""
        return bool(_COMPARE[self.op](float(value), self.threshold))

    def verdict(self, value: float) -> str:
        """``reproduced`` or ``not reproduced`` for the measured ``value``."""
        return REPRODUCED if self.passes(value) else NOT_REPRODUCED

    def replace(self, **changes) -> VerdictRule:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# The claims whose verdict is *underspecified* whatever the numbers: the paper does not say enough to test them;
# the ledger gives the choice made and its effect.
UNDERSPECIFIED_CLAIMS = ("Table 1 plant", "Backlash size", "Table 2 GA")

LIMIT_CYCLE_CLAIM = "Fig. 4 negligible oscillation: no limit cycle"
# The verdict rules of the other claims, by the ledger's ``claim``.
RULES = {
    "Table 3 gains are the GA's optimum": VerdictRule(
        "share of GA runs ending above the ITAE of Table 3's gains, in the variant and GA reading where fewest do",
        ">=", 0.5, "share of runs", "a typical (median) run of every variant and reading ends no better than Table 3"),
    "Table 3 ITAE": VerdictRule(
        "relative error of the closest stable reading of Table 3's gains against the paper's ITAE", "<=", 0.01,
        "relative", "the ITAE is printed to 3 digits; 1 % leaves room for the paper's solver"),
    "Fig. 4 overshoot": VerdictRule(
        "error of the closest stable reading against the paper's overshoot", "<=", 0.5, "percentage points",
        "the overshoot is read off a figure"),
    "Fig. 4 rise time": VerdictRule(
        "error of the closest stable reading against the paper's rise time", "<=", 0.05, "s",
        "the paper says 'approximately'"),
    "ITAE, overshoot and rise time together": VerdictRule(
        "ITAE of a second-order response with the paper's overshoot and rise time, relative to the paper's ITAE, "
        "minus 1", "<=", 0.01, "relative", "the ITAE tolerance: the three numbers fit when that response has them all"),
    "Fig. 4 stable": VerdictRule(
        "variants whose Table 3 response is stable under every backlash reading", ">=", 1, "variants",
        "the paper's variant is unknown: one stable reading of the block diagram suffices"),
    "Fig. 4 negligible oscillation": VerdictRule(
        "smallest phase margin of the contact loop over the linearly stable variants (Table 3's gains, Pade(5))",
        ">=", 30.0, "deg", "a contact loop with less phase margin than this rings"),
    LIMIT_CYCLE_CLAIM: VerdictRule(
        "variants of the beyond stage whose Table 3 step response ends in a sustained limit cycle or diverges "
        "(long exact simulation, beyond_limit_cycles.csv)", "<=", 0, "variants",
        "an oscillation that the backlash sustains forever is not negligible, whatever the linear margins"),
    "Design spec: overshoot limit": VerdictRule(
        "lowest share of feasible GA runs over the variants and readings (0 when no stable reading of Table 3's "
        "gains meets the limit)", ">", 0.5, "share of runs", "most runs of every variant and reading meet the limit"),
}


def ledger_rules_table(rules: dict[str, VerdictRule] = RULES) -> pd.DataFrame:
    """The verdict rules as a table: ``claim, measure, op, threshold, unit, why`` (the underspecified claims
    with ``op`` ``-``)."""
    rows = [{"claim": c, "measure": "the paper does not say enough to test it", "op": "-", "threshold": math.nan,
             "unit": "-", "why": "the choice made and its effect are given"} for c in UNDERSPECIFIED_CLAIMS]
    rows += [{"claim": c, **dataclasses.asdict(r)} for c, r in rules.items()]
    return pd.DataFrame(rows)


def paper_overshoot_limit_pct(model: Model) -> float:
    """The paper's overshoot limit (%), design specification I (``[published]``)."""
    return float(model.published["overshoot_limit_pct"])


def oscillating_variants(limit_cycles: pd.DataFrame) -> dict[str, str]:
    """The variants whose Table 3 step response does not settle in ``beyond_limit_cycles.csv``:
    ``{variant: "sustained limit cycle" or "diverges"}``, in the table's order."""
    t3 = limit_cycles[limit_cycles["gains"] == TABLE3]
    return {r.variant: "sustained limit cycle" if bool(r.simulated_sustained) else "diverges"
            for r in t3.itertuples() if bool(r.simulated_sustained) or bool(r.diverged)}


def _limit_cycle_row(model: Model, limit_cycles: pd.DataFrame, rule: VerdictRule) -> dict:
    """The ledger's limit-cycle row: Table 3's gains under each variant of the beyond stage."""
    t3 = limit_cycles[limit_cycles["gains"] == TABLE3]
    if not len(t3):
        return {"reproduced": "no Table 3 row in beyond_limit_cycles.csv", "reading": "-", "verdict": NOT_REPRODUCED}
    parts = []
    for r in t3.itertuples():
        if bool(r.simulated_sustained):
            sim = f"sustained, {r.simulated_amplitude_rad:.3g} rad at {r.simulated_frequency_rad_s:.1f} rad/s"
        else:
            sim = "diverges" if bool(r.diverged) else "no sustained cycle"
        pred = (f"{int(r.n_predicted_stable)} stable cycle predicted" if r.n_predicted_stable else "none predicted")
        parts.append(f"{r.variant}: {sim} ({pred})")
    window = f"{t3['window_start_s'].min():g}-{t3['window_end_s'].max():g} s"
    return {"reproduced": "; ".join(parts),
            "reading": f"Table 3 gains, {model.backlash_model} {model.backlash_deg:g} deg; exact simulation of the "
                       f"step, measured on {window}; dual-input describing function",
            "verdict": rule.verdict(len(oscillating_variants(limit_cycles)))}


def _reading(r) -> str:
    if r["backlash_model"] == "none":
        return f"{r['variant']}, no backlash, {r['horizon_s']:g} s"
    return f"{r['variant']}, {r['backlash_model']}, {r['backlash_deg']:g} deg {r['play']} play, {r['horizon_s']:g} s"


def ledger_table(model: Model, paper: pd.DataFrame, consistency: pd.DataFrame, dist: pd.DataFrame,
                 bounds: pd.DataFrame, readings: pd.DataFrame, best: pd.DataFrame,
                 margins: pd.DataFrame, limit_cycles: pd.DataFrame,
                 rules: dict[str, VerdictRule] = RULES) -> pd.DataFrame:
    """The claim ledger: one row per claim of SPEC section 1.

    ``limit_cycles`` is the beyond stage's ``beyond_limit_cycles.csv`` (Table 3's gains at the model's
    backlash, predicted and simulated). Every verdict is a rule of ``rules`` (:data:`RULES`) applied to a
    measure of the tables, or
    *underspecified* for :data:`UNDERSPECIFIED_CLAIMS`; the paper's values are the model's ``[published]``
    and ``[ga]`` (Table 2).

    Columns: ``claim``, ``paper_value``, ``reproduced`` (the value or range
    found), ``reading`` (the reading it was found under), ``verdict``
    (``reproduced``, ``not reproduced`` or ``underspecified``) and
    ``evidence`` (the anchor of the report's section).
    """
    pub = published(model)
    limit = paper_overshoot_limit_pct(model)
    stable = paper[paper["stable"]]
    at_T = stable[stable["horizon_s"] == model.horizon]
    rows = []

    def add(claim, paper_value, reproduced, reading, verdict, evidence):
        rows.append({"claim": claim, "paper_value": paper_value, "reproduced": reproduced, "reading": reading,
                     "verdict": verdict, "evidence": evidence})

    P = model.plant
    pi_T = paper[(paper.variant == "pi") & (paper.horizon_s == model.horizon)]
    add("Table 1 plant", f"Jm {P.Jm:g}, Jl {P.Jl:g}, bm {P.bm:g}, bl {P.bl:g}, k {P.k:g}, b {P.b:g}, "
        f"Td {P.Td * 1e3:g} ms, Tc {P.Tc * 1e3:g} ms",
        f"used as given; Table 3 gains (pi, {model.horizon:g} s): ITAE {pi_T['itae'].min():.4f} to "
        f"{pi_T['itae'].max():.4f} over the 5 backlash readings",
        "SPEC sections 2-4", UNDERSPECIFIED, "#paper-gains")
    phys = at_T[(at_T.backlash_model == "physical")].set_index(["variant", "play"])
    pv = "pi" if ("pi", "total") in phys.index else at_T["variant"].iloc[0]
    a, b = float(phys.loc[(pv, "total"), "itae"]), float(phys.loc[(pv, "half"), "itae"])
    rd = readings[(readings.variant == pv) & ~((readings.backlash_model == "physical") & (readings.play == "total"))]
    ga_txt = ("; GA median under deadzone / half-play: " + ", ".join(
        f"{r.backlash_model} {r.play} {round(r.median_change_pct, 1) + 0.0:+.1f} %" for r in rd.itertuples())
        if len(rd) else "")
    add("Backlash size", f"{model.backlash_deg:g} deg, gear at the motor, ratio 1",
        f"Table 3 gains: ITAE {a:.4f} (total play) vs {b:.4f} (half-play), {100 * (b / a - 1):+.1f} %{ga_txt}",
        f"{pv}, {model.horizon:g} s; against physical, total play", UNDERSPECIFIED, "#readings")
    hp = dist[(dist.campaign == "ga-haupt") & (dist.variant == "pi")]
    mp = dist[(dist.campaign == "ga-matlab") & (dist.variant == "pi")]
    bt = bounds[(bounds.variant == "pi") & (bounds.bounds != "default")]
    rng_b = ", ".join(f"{r.bounds} {r.median_change_pct:+.0f} %" for r in bt.itertuples())
    if len(hp) and len(mp):
        h, m = float(hp["itae_median"].iloc[0]), float(mp["itae_median"].iloc[0])
        gtxt = f"median ITAE (pi) {h:.4f} (Haupt) vs {m:.4f} (MATLAB), {100 * (m / h - 1):+.0f} %; bounds: {rng_b}"
    else:
        gtxt = "GA campaigns missing"
    ga = model.ga
    add("Table 2 GA", f"population {ga['population']:g}, mutation {ga['mutation_rate']:g}, selection "
        f"{ga['selection_rate']:g}, {ga['generations']:g} generations, uniform mutation",
        gtxt, "selection, crossover, bounds, initial population: project choices", UNDERSPECIFIED,
        "#ga-distribution")
    # Table 3's gains as the GA's result: does a typical (median) run of some variant and reading end no
    # better than Table 3's gains do under the same reading?
    ga_all = dist[dist.campaign.isin(["ga-haupt", "ga-matlab"])]
    ga_ok = ga_all[np.isfinite(ga_all["share_below_paper_gains"])]
    best_share = ga_ok.loc[ga_ok["share_below_paper_gains"].idxmin()] if len(ga_ok) else None
    claim = "Table 3 gains are the GA's optimum"
    if best_share is not None:
        worse = 1 - float(best_share["share_below_paper_gains"])
        lead = ("no GA run of any variant or reading ends above the ITAE of Table 3's gains" if worse == 0 else
                f"GA runs ending above the ITAE of Table 3's gains: at most {100 * worse:.0f} % "
                f"({best_share['variant']}, {best_share['ga']})")
        txt = (f"{lead}; median gain distance "
               f"{ga_all['median_gain_distance_log10'].min():.2f} to {ga_all['median_gain_distance_log10'].max():.2f}"
               " decades")
        verdict = rules[claim].verdict(worse)
    else:
        txt, verdict = "GA campaigns missing", NOT_REPRODUCED
    add(claim, ", ".join(f"{k} {v:.4f}" for k, v in zip(GENES, model.published_gains)), txt,
        "every variant, both GA readings, physical 1 deg total, 5 s", verdict, "#gains")
    # the three numbers of Table 3 and Fig. 4: the closest reading of each
    for key, label, fmt, unit, anchor in (
            ("itae", "Table 3 ITAE", "{:.4f}", "", "#paper-gains"),
            ("overshoot_pct", "Fig. 4 overshoot", "{:.2f}", " %", "#paper-gains"),
            ("rise_time_s", "Fig. 4 rise time", "{:.3f}", " s", "#paper-gains")):
        err = (stable[key] / pub[key] - 1) if key == "itae" else (stable[key] - pub[key])
        i = err.abs().idxmin()
        r = stable.loc[i]
        rng = f"{fmt.format(stable[key].min())} to {fmt.format(stable[key].max())}{unit}"
        add(label, fmt.format(pub[key]) + unit,
            f"closest {fmt.format(r[key])}{unit} (all stable readings: {rng})", _reading(r),
            rules[label].verdict(abs(err.loc[i])), anchor)
    c = consistency.set_index("case")
    claim = "ITAE, overshoot and rise time together"
    add(claim, f"{pub['itae']:g}, {pub['overshoot_pct']:g} %, {pub['rise_time_s']:g} s",
        f"a second-order response with {pub['overshoot_pct']:g} % and {pub['rise_time_s']:g} s has ITAE "
        f"{c.loc['second_order', 'itae']:.3f}; with ITAE {pub['itae']:g} it rises in "
        f"{c.loc['second_order_at_paper_itae', 'rise_time_s']:.3f} s; any shape: ITAE >= "
        f"{c.loc['bound', 'itae']:.4f}", "reference shapes, no plant",
        rules[claim].verdict(c.loc["second_order", "itae_vs_paper"] - 1), "#consistency")
    vs = paper[(paper.horizon_s == model.horizon)].groupby("variant")["stable"].all()
    stab = ", ".join(f"{v} {'stable' if s else 'unstable'}" for v, s in vs.items())
    add("Fig. 4 stable", "stable", stab, "Table 3 gains, every backlash reading",
        rules["Fig. 4 stable"].verdict(int(vs.sum())), "#margins")
    m3 = margins[(margins.gains_source == "table3") & margins["stable_linear"]]
    if len(m3):
        rule = rules["Fig. 4 negligible oscillation"]
        pm = ", ".join(f"{r.variant} {r.phase_margin_deg:.1f} deg" for r in m3.itertuples())
        add("Fig. 4 negligible oscillation", "negligible oscillation", f"phase margin {pm}",
            f"contact loop, Pade(5); ringing if below {rule.threshold:g} deg",
            rule.verdict(m3["phase_margin_deg"].min(skipna=False)), "#margins")
    lc = _limit_cycle_row(model, limit_cycles, rules[LIMIT_CYCLE_CLAIM])
    add(LIMIT_CYCLE_CLAIM, "negligible oscillation, which indicates system stability", lc["reproduced"],
        lc["reading"], lc["verdict"], "#limit-cycles")
    feas = at_T[at_T["overshoot_pct"] < limit]
    ga_feas = ga_all["feasible_share"].min() if len(ga_all) else math.nan
    add("Design spec: overshoot limit", f"overshoot < {limit:g} %",
        f"Table 3 gains: {len(feas)} of {len(at_T)} stable readings; GA runs feasible: at least "
        f"{100 * ga_feas:.0f} % per variant and reading", f"{model.horizon:g} s",
        rules["Design spec: overshoot limit"].verdict(ga_feas if len(feas) else 0.0), "#ga-distribution")
    return pd.DataFrame(rows)


def read_paper_gains(tables: Path) -> pd.DataFrame:
    """``paper_gains.csv`` of the paper-gains stage (``stable`` as bool, the ``-`` play of ``none`` kept)."""
    paper = pd.read_csv(Path(tables) / "paper_gains.csv", keep_default_na=False, na_values=[""])
    paper["stable"] = paper["stable"].astype(bool)
    return paper


# the tables the ledger judges, besides paper_gains.csv (the beyond stage's limit cycles last)
LEDGER_INPUTS = ("consistency", "ga_distribution", "bounds", "readings", "best_known", "margins",
                 "beyond_limit_cycles")


def build_ledger(model: Model, tables: Path, out: Path | None = None) -> pd.DataFrame:
    """The ledger stage: read the tables it judges (``paper_gains`` and :data:`LEDGER_INPUTS`, from the
    tables, paper-gains and beyond stages) and write ``out/ledger.csv`` (``out`` defaults to ``tables``)."""
    tables = Path(tables)
    t = {n: pd.read_csv(tables / f"{n}.csv") for n in LEDGER_INPUTS}
    ledger = ledger_table(model, read_paper_gains(tables), t["consistency"], t["ga_distribution"], t["bounds"],
                          t["readings"], t["best_known"], t["margins"], t["beyond_limit_cycles"])
    _write(Path(out) if out is not None else tables, {"ledger": ledger})
    return ledger


def _write(tables: Path, out: dict[str, pd.DataFrame]) -> None:
    from ..atomic import atomic_write

    tables.mkdir(parents=True, exist_ok=True)
    for name, df in out.items():
        atomic_write(tables / f"{name}.csv", lambda tmp, df=df: df.to_csv(tmp, index=False))


def build_tables(model: Model, results: Path, tables: Path) -> dict[str, pd.DataFrame]:
    """Read the campaigns and the paper-gains tables; write every table of the report but the ledger as CSV
    (the ledger is :func:`build_ledger`'s, after the beyond stage)."""
    results, tables = Path(results), Path(tables)
    paper = read_paper_gains(tables)
    camp = {name: load_campaign(results, name) for name in CAMPAIGNS}
    ga = pd.concat([camp["ga-haupt"][0], camp["ga-matlab"][0]], ignore_index=True)
    hist = pd.concat([camp["ga-haupt"][1], camp["ga-matlab"][1]], ignore_index=True)
    everything = pd.concat([c[0] for c in camp.values()], ignore_index=True)
    best = best_known_table(everything)
    ga_runs = ga_runs_table(ga, model)
    out = {
        "closest_reading": closest_reading_table(paper),
        "ga_runs": ga_runs,
        "ga_distribution": ga_distribution_table(ga_runs, paper, best, model),
        "convergence": convergence_table(hist, ga),
        "bounds": bounds_table(camp["ga-haupt"][0], {"tight": camp["bounds-tight"][::2],
                                                     "wide": camp["bounds-wide"][::2]}, model),
        "readings": readings_table(camp["readings"][0], paper, model),
        "baselines": baselines_table(camp["baselines"][0]),
        "baselines_summary": baselines_summary_table(camp["baselines"][0], camp[GA_REFERENCE_CAMPAIGN][0], best),
        "best_known": best,
        "margins": margins_table(model, best),
    }
    out["gain_distance"] = gain_distance_table(out["ga_runs"])
    _write(tables, out)
    return out

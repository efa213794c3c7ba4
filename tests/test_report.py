"""The report's stages end to end on a tiny campaign set: tables, ledger, figures, report.md and report.html.

The full study is `make report`; here every stage runs on 2-3 seeds of a
population of 8 for 3 generations, so the pipeline (not the numbers) is
checked: files appear, the ledger has a verdict for every claim, the HTML is
self-contained, numbers in the text are those of the tables, bad input ends
with one line.
"""

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import study
from study.campaign import run_campaign
from study.report import beyond as B
from study.report import tables as T
from study.report.paper_gains import consistency_table, paper_gains_table
from study.report.timing import read_log, run_stage
from study.robustness import MEETS

MODEL = study.load_model()
TINY = {"population": 8, "generations": 3}
VERDICTS = {"reproduced", "not reproduced", "underspecified"}
BASELINE_SEEDS = (0, 1)  # fewer than the GA's (0, 1, 2): the GA's reference rows must keep the baselines' seeds
# the beyond stage shrunk to seconds: the pipeline and the tables' shape are checked, not the report's numbers
BEYOND_TINY = B.FULL.replace(lc_horizon_s=6.0, lc_window_s=3.0, map_size=2, map_variants=("pi",),
                             backlash_sweep=(0.0, 3.0, 1.0), plant_factors=(0.5, 2.0, 3), gain_scales=(0.5, 2.0, 3),
                             mc_samples=12, ga_population=6, ga_generations=2, n_tune=2, n_holdout=10,
                             pareto_population=8, pareto_generations=2, workers=2)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    res, out = root / "results", root / "report"
    kw = {"progress": False, "ga_overrides": TINY}
    run_campaign(res / "ga-haupt", variants=("pi", "feedback"), gas=("haupt",), seeds=(0, 1, 2), **kw)
    run_campaign(res / "ga-matlab", variants=("pi", "feedback"), gas=("matlab",), seeds=(0, 1, 2), **kw)
    run_campaign(res / "bounds-tight", variants=("pi",), seeds=(0, 1), progress=False,
                 ga_overrides={**TINY, "lower": (24.0, 48.0, 3.0, 0.25), "upper": (72.0, 145.0, 9.0, 0.76)})
    run_campaign(res / "bounds-wide", variants=("pi",), seeds=(0, 1), progress=False,
                 ga_overrides={**TINY, "upper": (500.0, 1000.0, 100.0, 10.0)})
    run_campaign(res / "readings", variants=("pi",), backlash_models=("deadzone", "physical"), plays=("total", "half"),
                 seeds=(0, 1), **kw)
    run_campaign(res / "baselines", variants=("pi", "feedback"), optimizers=("de", "nelder-mead"), seeds=BASELINE_SEEDS,
                 budget=30, progress=False)
    tables = out / "tables"
    tables.mkdir(parents=True)
    # the paper-gains stage, reduced to the variants and readings the test needs
    pg = paper_gains_table(MODEL, variants=("pi", "feedback", "series"),
                           readings=(("none", "-"), ("physical", "total"), ("physical", "half")), horizons=(5.0,))
    pg.to_csv(tables / "paper_gains.csv", index=False)
    consistency_table(MODEL).to_csv(tables / "consistency.csv", index=False)
    pd.DataFrame({"variant": ["pi"], "metric": ["itae"], "exact": [1.0], "casadi": [1.0], "abs_diff": [0.0],
                  "rel_diff": [0.0]}).to_csv(tables / "engine_check.csv", index=False)
    tabs = T.build_tables(MODEL, res, tables)
    from study.report.document import build_document
    from study.report.figures import build_figures

    figs = build_figures(MODEL, res, tables, out / "figures")
    beyond = B.build_beyond(MODEL, res, tables, tables, out / "figures", BEYOND_TINY)
    T.build_ledger(MODEL, tables)  # after beyond: the ledger reads beyond_limit_cycles.csv
    md, html = build_document(MODEL, res, tables, out / "figures", out)
    tabs["ledger"] = pd.read_csv(tables / "ledger.csv")
    return {"res": res, "out": out, "tables": tabs, "figs": figs, "md": md.read_text(), "html": html.read_text(),
            "beyond": beyond}


def test_ledger_has_a_verdict_for_every_claim(built):
    L = built["tables"]["ledger"]
    claims = set(L["claim"])
    for c in ("Table 1 plant", "Backlash size", "Table 2 GA", "Table 3 gains are the GA's optimum",
              "Table 3 ITAE", "Fig. 4 overshoot", "Fig. 4 rise time", "Fig. 4 stable", T.LIMIT_CYCLE_CLAIM,
              "Design spec: overshoot limit"):
        assert c in claims
    assert set(L["verdict"]) <= VERDICTS
    assert L["evidence"].str.startswith("#").all()
    # every evidence anchor exists in the report
    for a in L["evidence"]:
        assert f'id="{a[1:]}"' in built["md"], a


def test_table3_itae_verdict_follows_the_numbers(built):
    L = built["tables"]["ledger"].set_index("claim")
    pg = pd.read_csv(built["out"] / "tables" / "paper_gains.csv")
    closest = np.nanmin(np.abs(pg["itae"] / MODEL.published["itae"] - 1))
    want = "reproduced" if closest <= T.RULES["Table 3 ITAE"].threshold else "not reproduced"
    assert L.loc["Table 3 ITAE", "verdict"] == want


def test_distribution_statistics(built):
    d = built["tables"]["ga_distribution"]
    runs = built["tables"]["ga_runs"]
    for r in d.itertuples():
        x = runs[(runs.variant == r.variant) & (runs.ga == r.ga)]["itae"]
        assert r.runs == len(x) == 3
        assert r.itae_median == pytest.approx(x.median())
        assert r.itae_ci_low <= r.itae_median <= r.itae_ci_high
        assert r.itae_min <= r.itae_q25 <= r.itae_median <= r.itae_q75 <= r.itae_max
    # the bootstrap is seeded: the same data give the same interval
    x = runs["itae"].to_numpy()
    assert T.bootstrap_median_ci(x) == T.bootstrap_median_ci(x)


def test_bounds_table_compares_on_the_same_seeds(built):
    b = built["tables"]["bounds"]
    assert set(b["bounds"]) == {"default", "tight", "wide"}
    assert set(b[b.bounds == "default"]["variant"]) == {"pi"}
    assert (b[b.bounds == "default"]["runs"] == 2).all()
    assert b[b.bounds == "tight"]["lower"].iloc[0].startswith("24")


def test_readings_table_is_against_physical_total(built):
    r = built["tables"]["readings"].set_index(["backlash_model", "play"])
    assert len(r) == 4 and (r["runs"] == 2).all()
    base = r.loc[("physical", "total"), "itae_median"]
    for reading in [("deadzone", "total"), ("deadzone", "half"), ("physical", "half")]:  # each against the base
        assert r.loc[reading, "median_change_pct"] == pytest.approx(100 * (r.loc[reading, "itae_median"] / base - 1))
    assert np.isfinite(r.loc[("physical", "half"), "paper_gains_itae"])


def test_baselines_summary_follows_its_runs(built):
    s = built["tables"]["baselines_summary"]
    runs = built["tables"]["baselines"]
    best = built["tables"]["best_known"].set_index("variant")["itae"]
    combos = set(zip(runs["variant"], runs["optimizer"]))
    assert set(zip(s.loc[~s.reference, "variant"], s.loc[~s.reference, "optimizer"])) == combos
    ref = s[s.reference]  # one GA row per variant of the baselines, on the baselines' seeds
    assert sorted(ref["variant"]) == sorted(runs["variant"].unique())
    assert (ref["optimizer"] == "ga").all() and (ref["campaign"] == T.GA_REFERENCE_CAMPAIGN).all()
    assert (s["runs"] == len(BASELINE_SEEDS)).all()
    assert s["stall_share"].between(0, 1).all() and s["feasible_share"].between(0, 1).all()
    assert (s["stall_share"] == s["stalled"] / s["runs"]).all()
    assert (s["itae_min"] <= s["itae_median"]).all() and (s["itae_median"] <= s["itae_max"]).all()
    assert (s["itae_min"] <= s["itae_ci_low"]).all() and (s["itae_ci_high"] <= s["itae_max"]).all()
    assert np.allclose(s["stall_itae"], (1 + T.STALL_MARGIN) * s["variant"].map(best))
    ga = built["tables"]["ga_runs"]
    pool = pd.concat([runs, ga[(ga.campaign == T.GA_REFERENCE_CAMPAIGN) & ga.seed.isin(BASELINE_SEEDS)]])
    for r in s.itertuples():  # the stall share counted again from the runs
        x = pool[(pool.variant == r.variant) & (pool.optimizer == r.optimizer)]
        assert sorted(x["seed"]) == list(BASELINE_SEEDS)
        want = np.mean(~x["feasible"].to_numpy(bool) | (x["itae"].to_numpy() > (1 + T.STALL_MARGIN) * best[r.variant]))
        assert r.stall_share == pytest.approx(want)
        assert r.itae_median == pytest.approx(x["itae"].median())


def _runs(variant, optimizer, campaign, itae, feasible=None, seeds=None) -> pd.DataFrame:
    n = len(itae)
    return pd.DataFrame({"variant": variant, "optimizer": optimizer, "campaign": campaign, "itae": itae,
                         "feasible": [True] * n if feasible is None else feasible,
                         "seed": list(range(n)) if seeds is None else seeds})


def test_baselines_summary_of_a_known_case():
    best = pd.DataFrame({"variant": ["pi"], "itae": [1.0]})
    # within the margin, just above it, far above it, feasible but at the best, infeasible at the best
    base = pd.concat([_runs("pi", "de", "baselines", [1.0, 1.09, 1.11, 3.0]),
                      _runs("pi", "cma", "baselines", [1.0, 1.0, 1.0, 1.0], feasible=[True, True, True, False])],
                     ignore_index=True)
    # the GA: seeds 0-3 as the baselines, seed 7 and the parallel variant are not theirs
    ga = pd.concat([_runs("pi", "ga", "ga-haupt", [1.0, 1.2, 1.0, 1.0, 9.0], seeds=[0, 1, 2, 3, 7]),
                    _runs("parallel", "ga", "ga-haupt", [5.0])], ignore_index=True)
    s = T.baselines_summary_table(base, ga, best).set_index("optimizer")
    assert list(s.index) == ["de", "cma", "ga"] and list(s["reference"]) == [False, False, True]
    assert s.loc["de", "stalled"] == 2 and s.loc["de", "stall_share"] == 0.5
    assert s.loc["cma", "stall_share"] == 0.25 and s.loc["cma", "feasible_share"] == 0.75
    assert s.loc["ga", "runs"] == 4 and s.loc["ga", "stall_share"] == 0.25 and s.loc["ga", "itae_max"] == 1.2
    assert s.loc["de", "itae_median"] == pytest.approx(1.1) and s.loc["de", "itae_max"] == 3.0
    # the margin is the rule: a wider one forgives 1.11, a missing ITAE always stalls
    assert T.baselines_summary_table(base, ga, best, margin=0.2).set_index("optimizer").loc["de", "stalled"] == 1
    assert T.stalled_runs(_runs("pi", "de", "baselines", [np.nan]), best).all()
    assert T.stalled_runs(_runs("series", "de", "baselines", [1.0]), best).all()  # no best known: nothing to reach


def test_baselines_section_shows_the_summary_and_who_stalls(built):
    md = built["md"]
    sec = md[md.index('<a id="baselines"></a>'):md.index('<a id="margins"></a>')]
    s = built["tables"]["baselines_summary"]
    assert "tables/baselines_summary.csv" in sec and "tables/baselines.csv" in sec
    assert "| seed |" not in sec.split("Best known per variant")[0]  # the per-run table is linked, not shown
    assert f"{s['itae_median'].iloc[0]:.5f}" in sec
    assert f"seeds {BASELINE_SEEDS[0]}-{BASELINE_SEEDS[-1]} per optimiser and variant" in sec
    label = s["optimizer"].where(~s.reference, f"GA ({T.GA_REFERENCE_CAMPAIGN}, reference)")
    pooled = s.groupby(label)[["stalled", "runs"]].sum()
    for o, r in pooled.iterrows():
        assert f"{o} {r.stalled} of {r.runs} runs" in sec, o
    share = pooled["stalled"] / pooled["runs"]
    worst = " and ".join(o for o in label.unique() if share[o] == share.max())
    assert (f"{worst} stall" in sec) if share.max() > 0 else ("No run of any optimiser stalls" in sec)


def test_makefile_campaign_seeds():
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(["make", "-n", "-C", str(root), "report", "OUT=/nonexistent/report",
                        "RESULTS=/nonexistent/results", "WORKERS=1"], capture_output=True, text=True)
    seeds = dict(re.findall(r"campaign:(\S+) -- .*--seeds (\S+)", r.stdout))
    assert seeds == {"ga-haupt": "0-49", "ga-matlab": "0-49", "bounds-tight": "0-19", "bounds-wide": "0-19",
                     "readings": "0-19", "baselines": "0-9"}, r.stdout


def test_every_table_of_the_tables_stage_is_in_the_makefile(built):
    built_names = set(built["tables"]) - {"ledger"}  # the ledger is a stage of its own
    assert set(_make_list("TABLE_NAMES")) == built_names
    assert {p.stem for p in (built["out"] / "tables").glob("*.csv")} >= built_names


def test_figures_written_png_and_svg(built):
    names = {p.name for p in built["figs"]}
    for f in ("fig4_pi", "convergence", "itae_distribution", "gains_pairs", "bode", "nyquist", "consistency"):
        assert f"{f}.png" in names and f"{f}.svg" in names
    for p in built["figs"]:
        assert p.stat().st_size > 5000


def test_html_is_self_contained_and_numbers_come_from_the_tables(built):
    html, md = built["html"], built["md"]
    srcs = re.findall(r'<img[^>]+src="([^"]+)"', html)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<table>" in html
    best = built["tables"]["best_known"].set_index("variant")
    assert f"{best.loc['pi', 'itae']:.6f}" in md
    d = built["tables"]["ga_distribution"]
    assert f"{d.iloc[0]['itae_median']:.5f}" in md


def test_stage_error_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "study.report", "tables", "--results", str(tmp_path / "none"),
                        "--out", str(tmp_path / "t")], capture_output=True, text=True)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "missing input" in r.stderr


def test_timing_log_records_each_stage(tmp_path, monkeypatch):
    monkeypatch.setenv("REPORT_RUN_ID", "t1")
    log = tmp_path / "times.tsv"
    assert run_stage(log, "ok-stage", [sys.executable, "-c", "pass"]) == 0
    assert run_stage(log, "bad-stage", [sys.executable, "-c", "raise SystemExit(3)"]) == 3
    df = read_log(log)
    assert list(df["stage"]) == ["ok-stage", "bad-stage"]
    assert list(df["status"]) == [0, 3]
    assert (df["seconds"] >= 0).all() and (df["run_id"] == "t1").all()


# -- the beyond stage ------------------------------------------------------------------------------------------

BEYOND_COLUMNS = {  # a documented subset of each table's columns
    "gain_sets": ["variant", "gains", "kp", "ki", "kp1", "kd1"],
    "margins": ["variant", "gains", "stable_linear", "phase_margin_deg", "phase_margin_deg_pade", "gain_margin_db",
                "gain_margin_db_pade", "delay_margin_s", "sensitivity_peak", "phase_margin_diff_deg"],
    "limit_cycles": ["variant", "gains", "n_predicted", "n_predicted_stable", "predicted_frequency_rad_s",
                     "predicted_amplitude_rad", "simulated_sustained", "simulated_frequency_rad_s",
                     "simulated_amplitude_rad", "diverged", "window_start_s", "window_end_s", "class"],
    "limit_cycle_map": ["variant", "kp", "ki", "predicted", "simulated", "class", "contact_stable"],
    "backlash_sweep": ["variant", "backlash_deg", "gains", *B.SWEEP_COLUMNS],
    "backlash_limit": ["variant", "gains", "limit_backlash_deg", "overshoot_at_model_pct"],
    "plant_sweeps": ["variant", "parameter", "factor", "value", "gains", *B.SWEEP_COLUMNS],
    "backlash_gain_map": ["backlash_deg", "gain_scale", "gains", *B.SWEEP_COLUMNS],
    "monte_carlo": ["variant", "sample", "Jm", "Jl", "k", "Td", "gains", *B.MC_COLUMNS],
    "monte_carlo_summary": ["variant", "gains", "n", "share_meets_limit", "share_stable", "share_meets_and_stable",
                            "share_diverged", "itae_median", "itae_worst_ok"],
    "load_step": ["variant", "gains", "load_step_nm", "load_step_time_s", "load_dip_pct", "load_dip_time_s",
                  "recovery_time_s", "iae_load", "peak_motor_torque_nm"],
    "robust_tuning": ["variant", "name", "share_stable", "share_feasible", "itae_mean", "itae_worst", "n_simulations"],
    "margin_cost": ["variant", "name", "constraint", "itae", "itae_cost_pct", "phase_margin_deg", "sensitivity_peak"],
    "pareto_front": ["variant", "front", "kp", "ki", "kp1", "kd1", "itae", "overshoot_pct", "delay_margin_s"],
    "pareto_points": ["variant", "front", "name", "itae", "dominated", "itae_gap_pct"],
    "config": ["name", "value", "description"],
}


def _beyond_csv(built, name):
    return pd.read_csv(built["out"] / "tables" / f"beyond_{name}.csv")


def test_beyond_writes_every_table_with_its_columns(built):
    assert set(BEYOND_COLUMNS) == set(B.TABLE_NAMES)
    for name, cols in BEYOND_COLUMNS.items():
        df = _beyond_csv(built, name)
        assert len(df) > 0, name
        assert [c for c in cols if c not in df.columns] == [], name
    figs = {p.name for p in (built["out"] / "figures").iterdir()}
    for f in B.figure_names(BEYOND_TINY):
        assert f"{f}.png" in figs and f"{f}.svg" in figs, f


def test_beyond_gain_sets_are_table3_and_the_campaign_optima(built):
    sets = built["beyond"]["gain_sets"]
    best = built["tables"]["best_known"].set_index("variant")
    for r in sets.itertuples():
        want = MODEL.published_gains if r.gains == B.TABLE3 else tuple(best.loc[r.variant, list(B.GENES)])
        assert (r.kp, r.ki, r.kp1, r.kd1) == pytest.approx(tuple(want), rel=1e-12)
    # the tiny campaigns ran pi and feedback: parallel has Table 3's gains only
    assert set(sets[sets.gains == B.OPTIMUM]["variant"]) == {"pi", "feedback"}
    assert set(sets[sets.gains == B.TABLE3]["variant"]) == set(B.VARIANTS)


def test_beyond_config_records_what_ran(built):
    c = _beyond_csv(built, "config").set_index("name")["value"].astype(str)
    assert c["mc_samples"] == str(BEYOND_TINY.mc_samples) and c["mc_seed"] == str(B.MC_SEED)
    mc = built["beyond"]["monte_carlo"]
    assert mc.groupby(["variant", "gains"]).size().eq(BEYOND_TINY.mc_samples).all()
    # one seed: every variant meets the same plants
    plants = mc.drop_duplicates(["variant", "sample"]).set_index(["variant", "sample"])["k"].unstack(0)
    assert (plants.nunique(axis=1) == 1).all()


def test_beyond_summary_and_limit_follow_their_rows(built):
    t = built["beyond"]
    for r in t["monte_carlo_summary"].itertuples():
        d = t["monte_carlo"][(t["monte_carlo"].variant == r.variant) & (t["monte_carlo"].gains == r.gains)]
        assert r.share_stable == pytest.approx(d["stable"].mean())
        assert r.share_meets_and_stable == pytest.approx((d["stable"] & d[MEETS]).mean())
    sweep = t["backlash_sweep"]
    for r in t["backlash_limit"].itertuples():
        d = sweep[(sweep.variant == r.variant) & (sweep.gains == r.gains)].sort_values("backlash_deg")
        meets = d[MEETS].to_numpy(bool)
        if meets.all():
            assert r.limit_backlash_deg == np.inf
        else:  # the limit lies in the bracket of the first grid point that breaks it
            j = int(np.flatnonzero(~meets)[0])
            hi = d["backlash_deg"].iloc[j]
            lo = d["backlash_deg"].iloc[j - 1] if j else hi
            assert lo <= r.limit_backlash_deg <= hi


def test_beyond_section_renders_numbers_of_its_tables(built):
    md, t = built["md"], built["beyond"]
    assert '## 5. Beyond the paper <a id="beyond"></a>' in md
    for anchor in ("beyond-margins", "limit-cycles", "robustness", "robust-tuning", "load-step"):
        assert f'id="{anchor}"' in md
    m = t["margins"].iloc[0]
    assert f"{m['phase_margin_deg']:.4f}" in md and f"{m['phase_margin_deg_pade']:.4f}" in md
    s = t["monte_carlo_summary"].iloc[0]
    assert f"{s['share_meets_and_stable']:.3f}" in md
    ls = t["load_step"]
    assert f"{ls['load_dip_pct'].min():.2f} to {ls['load_dip_pct'].max():.2f} %" in md
    r = t["robust_tuning"].set_index("name")
    assert f"{100 * r.loc['robust-mean', 'share_feasible']:.1f} %" in md
    assert f"{BEYOND_TINY.mc_samples} plants" in md and f"seed {B.MC_SEED}" in md
    for f in B.figure_names(BEYOND_TINY):
        assert f"figures/{f}.png" in md, f


def test_beyond_stage_without_tables_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "study.report", "beyond", "--results", str(tmp_path), "--tables",
                        str(tmp_path / "none"), "--figures", str(tmp_path / "f"), "--out", str(tmp_path / "t")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "best_known.csv" in r.stderr


def _make_list(name: str) -> list[str]:
    """A ``NAME := a b c`` list of the Makefile (continuation lines joined)."""
    text = (Path(__file__).resolve().parents[1] / "Makefile").read_text().replace("\\\n", " ")
    m = re.search(rf"^{name} := (.*)$", text, flags=re.M)
    assert m, name
    return m.group(1).split()


def test_makefile_declares_every_beyond_target():
    assert _make_list("BEYOND_TABLE_NAMES") == list(B.TABLE_NAMES)
    assert ["beyond_" + f for f in _make_list("BEYOND_FIGURE_NAMES")] == B.figure_names(B.FULL)


# -- the ledger's rules, the paper's numbers, the limit-cycle verdict, the stages' files -----------------------

NEGATED = {"<=": ">", ">=": "<", "<": ">=", ">": "<="}


def _ledger(built, rules=T.RULES, limit_cycles=None, model=MODEL) -> pd.DataFrame:
    """The ledger recomputed from the built tables (the ledger stage's inputs), by claim."""
    tables = built["out"] / "tables"
    t = {n: pd.read_csv(tables / f"{n}.csv") for n in T.LEDGER_INPUTS}
    lc = t["beyond_limit_cycles"] if limit_cycles is None else limit_cycles
    return T.ledger_table(model, T.read_paper_gains(tables), t["consistency"], t["ga_distribution"], t["bounds"],
                          t["readings"], t["best_known"], t["margins"], lc, rules=rules).set_index("claim")


def test_every_verdict_comes_from_a_rule_or_is_underspecified(built):
    L = built["tables"]["ledger"].set_index("claim")
    assert _ledger(built)["verdict"].equals(L["verdict"])  # the helper is the stage
    for claim, verdict in L["verdict"].items():
        assert claim in T.RULES or claim in T.UNDERSPECIFIED_CLAIMS, claim
        assert (verdict == T.UNDERSPECIFIED) == (claim in T.UNDERSPECIFIED_CLAIMS), claim
    rules = T.ledger_rules_table()
    assert list(rules["claim"]) == [*T.UNDERSPECIFIED_CLAIMS, *T.RULES]
    for r in T.RULES.values():  # the report prints every rule
        assert r.measure in built["md"] and r.why in built["md"]


def test_a_changed_rule_changes_its_verdict_and_no_other(built):
    base = _ledger(built)["verdict"]
    judged = [c for c in T.RULES if c in base.index]
    assert len(judged) >= 8
    for claim in judged:
        rule = T.RULES[claim]
        flipped = _ledger(built, rules={**T.RULES, claim: rule.replace(op=NEGATED[rule.op])})["verdict"]
        assert {base[claim], flipped[claim]} == {T.REPRODUCED, T.NOT_REPRODUCED}, claim
        assert flipped.drop(claim).equals(base.drop(claim)), claim


def test_itae_verdict_moves_with_its_threshold(built):
    pg = T.read_paper_gains(built["out"] / "tables")
    err = float(np.min(np.abs(pg.loc[pg["stable"], "itae"] / MODEL.published["itae"] - 1)))
    rule = T.RULES["Table 3 ITAE"]
    assert _ledger(built, {**T.RULES, "Table 3 ITAE": rule.replace(threshold=1.01 * err)}).loc[
        "Table 3 ITAE", "verdict"] == T.REPRODUCED
    assert _ledger(built, {**T.RULES, "Table 3 ITAE": rule.replace(threshold=0.99 * err)}).loc[
        "Table 3 ITAE", "verdict"] == T.NOT_REPRODUCED


def test_verdict_rule_never_passes_a_missing_measure():
    rule = T.VerdictRule("x", ">=", 1.0, "-", "why")
    assert rule.verdict(2.0) == T.REPRODUCED and rule.verdict(0.5) == T.NOT_REPRODUCED
    assert rule.verdict(float("nan")) == T.NOT_REPRODUCED
    assert rule.replace(op="<").verdict(float("nan")) == T.NOT_REPRODUCED
    with pytest.raises(ValueError, match="op"):
        T.VerdictRule("x", "==", 1.0, "-", "why")


REPORT_SOURCES = ("document.py", "figures.py", "tables.py", "beyond.py", "limit_cycle_figures.py",
                  "robustness_figures.py", "tuning_figures.py")


def _number_patterns(value: float) -> list[str]:
    """Regexes for ``value`` typed as a number: its spellings as a whole token; a whole number only as a
    percentage (``20 %``), since ``20`` alone is also a dB factor or a figure size."""
    if float(value).is_integer():
        return [rf"(?<![\w.]){int(value)}(\.0+)?\s*%"]
    spellings = {repr(float(value)), f"{value:g}", f"{value:.4f}"}
    return [rf"(?<![\w.]){re.escape(s)}(?![\w.])" for s in spellings]


def test_no_paper_number_is_typed_in_the_report_modules():
    """Every [published] value (Table 3's gains and ITAE, Fig. 4's overshoot and rise time, the limit) comes
    from the model file; a typed copy in the report's code would not follow a corrected model."""
    folder = Path(__file__).resolve().parents[1] / "study" / "report"
    assert set(MODEL.published) >= {"kp", "ki", "kp1", "kd1", "itae", "overshoot_pct", "rise_time_s",
                                    "overshoot_limit_pct"}
    found = []
    for name in REPORT_SOURCES:
        for i, line in enumerate((folder / name).read_text().splitlines(), 1):
            for key, value in MODEL.published.items():
                if any(re.search(p, line) for p in _number_patterns(value)):
                    found.append(f"{name}:{i}: {key} = {value:g}: {line.strip()}")
    assert found == []


def test_the_patterns_catch_a_typed_number():
    assert re.search(_number_patterns(0.0897)[0], 'label="paper\'s ITAE 0.0897"')
    assert any(re.search(p, "kd1 0.5060") for p in _number_patterns(0.506))
    assert re.search(_number_patterns(20.0)[0], '"overshoot < 20 %"')
    assert not re.search(_number_patterns(20.0)[0], "20 * np.log10(mag)")
    assert not any(re.search(p, "MC_SEED = 20260901, 8.55") for p in _number_patterns(8.5))


def test_the_paper_numbers_in_the_text_follow_the_model(built):
    from study.report import document as D

    pub = {**MODEL.published, "kp": 11.25, "ki": 22.5, "kp1": 3.25, "kd1": 0.125, "itae": 0.1234,
           "overshoot_pct": 7.25, "rise_time_s": 0.61, "overshoot_limit_pct": 15.0}
    ga = {**MODEL.ga, "population": 30, "mutation_rate": 0.15, "selection_rate": 0.4, "generations": 70}
    other = dataclasses.replace(MODEL, published=pub, ga=ga)
    L = _ledger(built, model=other)
    assert L.loc["Table 3 gains are the GA's optimum", "paper_value"] == "kp 11.2500, ki 22.5000, kp1 3.2500, kd1 0.1250"
    assert L.loc["Table 3 ITAE", "paper_value"] == "0.1234"
    assert L.loc["Fig. 4 overshoot", "paper_value"] == "7.25 %" and L.loc["Fig. 4 rise time", "paper_value"] == "0.610 s"
    assert L.loc["Design spec: overshoot limit", "paper_value"] == "overshoot < 15 %"
    assert L.loc["Table 2 GA", "paper_value"].startswith("population 30, mutation 0.15, selection 0.4, 70 generations")
    # the tables that carry the paper's numbers as values, recomputed for the other model
    t = D.load_tables(built["out"] / "tables") | {"ledger": L.reset_index(), "consistency": consistency_table(other)}
    prov = D.provenance(other, built["res"], pd.DataFrame(columns=["stage", "seconds"]))
    md = D.render_markdown(other, t, prov)
    for typed in ("0.0897", "8.5 %", "0.72 s", "48.1875", "96.7149", "population 40"):
        assert typed not in md, typed
    assert "### 4.2 Can ITAE 0.1234, 7.25 % and 0.61 s hold together?" in md
    assert "kp 11.25, ki 22.5, kp1 3.25, kd1 0.125, ITAE 0.1234" in md and "population 30" in md


def _limit_cycle_claim(tables: Path) -> pd.Series:
    T.build_ledger(MODEL, tables)
    return pd.read_csv(tables / "ledger.csv").set_index("claim").loc[T.LIMIT_CYCLE_CLAIM]


def test_oscillation_verdict_follows_beyond_limit_cycles(built, tmp_path):
    import shutil

    tables = tmp_path / "tables"
    shutil.copytree(built["out"] / "tables", tables)
    path = tables / "beyond_limit_cycles.csv"
    lc = pd.read_csv(path)
    t3 = lc[lc["gains"] == B.TABLE3]
    assert set(t3["variant"]) == set(B.VARIANTS)
    row = _limit_cycle_claim(tables)
    settles = not (t3["simulated_sustained"] | t3["diverged"]).any()
    assert row["verdict"] == (T.REPRODUCED if settles else T.NOT_REPRODUCED)
    assert row["evidence"] == "#limit-cycles" and 'id="limit-cycles"' in built["md"]
    for v in B.VARIANTS:
        assert f"{v}: " in row["reproduced"]
    # every Table 3 response settles -> reproduced; one sustained cycle -> not, with its amplitude and frequency
    calm = lc.assign(simulated_sustained=False, diverged=False)
    calm.to_csv(path, index=False)
    assert _limit_cycle_claim(tables)["verdict"] == T.REPRODUCED
    pi3 = (calm["variant"] == "pi") & (calm["gains"] == B.TABLE3)
    cycling = calm.copy()
    cycling.loc[pi3, ["simulated_sustained", "simulated_amplitude_rad", "simulated_frequency_rad_s"]] = [True, 0.0021, 151.3]
    cycling.to_csv(path, index=False)
    row = _limit_cycle_claim(tables)
    assert row["verdict"] == T.NOT_REPRODUCED and "pi: sustained, 0.0021 rad at 151.3 rad/s" in row["reproduced"]
    # the optimum's cycle is not the paper's claim
    opt_only = calm.copy()
    opt_only.loc[(calm["gains"] == B.OPTIMUM), "simulated_sustained"] = True
    opt_only.to_csv(path, index=False)
    assert _limit_cycle_claim(tables)["verdict"] == T.REPRODUCED
    # a divergence is not negligible either
    diverging = calm.copy()
    diverging.loc[(calm["variant"] == "feedback") & (calm["gains"] == B.TABLE3), "diverged"] = True
    diverging.to_csv(path, index=False)
    row = _limit_cycle_claim(tables)
    assert row["verdict"] == T.NOT_REPRODUCED and "feedback: diverges" in row["reproduced"]
    # the rule decides: allowing one oscillating variant makes the cycling table pass
    lenient = {**T.RULES, T.LIMIT_CYCLE_CLAIM: T.RULES[T.LIMIT_CYCLE_CLAIM].replace(threshold=1)}
    assert _ledger(built, lenient, limit_cycles=cycling).loc[T.LIMIT_CYCLE_CLAIM, "verdict"] == T.REPRODUCED
    # and section 5.2 says what the ledger says
    from study.report import document as D

    cycling.to_csv(path, index=False)
    T.build_ledger(MODEL, tables)
    md = D.render_markdown(MODEL, D.load_tables(tables), D.provenance(MODEL, built["res"], pd.DataFrame(
        columns=["stage", "seconds"])))
    assert "does not hold under pi (sustained limit cycle)" in md and "Ledger verdict ([1](#ledger)): not reproduced" in md


def test_ledger_stage_without_the_limit_cycles_is_one_line(built, tmp_path):
    import shutil

    tables = tmp_path / "tables"
    shutil.copytree(built["out"] / "tables", tables)
    (tables / "beyond_limit_cycles.csv").unlink()
    r = subprocess.run([sys.executable, "-m", "study.report", "ledger", "--tables", str(tables), "--out", str(tables)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "beyond_limit_cycles.csv" in r.stderr


def test_document_writes_only_its_declared_targets(built, tmp_path):
    import shutil

    from study.report.document import build_document

    out = tmp_path / "report"
    shutil.copytree(built["out"], out)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    build_document(MODEL, built["res"], out / "tables", out / "figures", out)
    after = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    written = {p.relative_to(out).as_posix() for p in after if before.get(p) != after[p]}
    targets = {t.replace("$(OUT)/", "") for t in _make_rule("$(OUT)/report.md")[0]}
    assert written == targets == {"report.md", "report.html", "tables/provenance.json"}


def _make_rule(first_target: str) -> tuple[list[str], list[str], list[str]]:
    """(targets, prerequisites, order-only prerequisites) of the Makefile rule whose targets start so."""
    text = (Path(__file__).resolve().parents[1] / "Makefile").read_text().replace("\\\n", " ")
    for line in text.splitlines():
        if line.startswith(first_target + " ") or line.startswith(first_target + ":"):
            head, _, deps = line.partition(":")
            normal, _, order = deps.lstrip("&: ").partition("|")
            return head.replace("&", "").split(), normal.split(), order.split()
    raise AssertionError(first_target)


def test_makefile_orders_tables_beyond_ledger_document():
    assert _make_list("LEDGER_INPUTS") == ["paper_gains", *T.LEDGER_INPUTS]
    assert "ledger" not in _make_list("TABLE_NAMES")
    _, beyond, _ = _make_rule("$(BEYOND_TABLES)")
    assert "$(OUT)/tables/best_known.csv" in beyond and "$(TABLES)" not in beyond and "$(LEDGER)" not in beyond
    targets, deps, order = _make_rule("$(OUT)/report.md")
    assert "$(LEDGER)" in deps and "$(BEYOND_TABLES)" in deps and "$(CAMPAIGNS)" in deps
    assert "$(TIMES)" in order and "$(TIMES)" not in deps  # read for the provenance; appended to by every stage
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(["make", "-n", "-C", str(root), "report", "OUT=/nonexistent/report",
                        "RESULTS=/nonexistent/results", "WORKERS=1"], capture_output=True, text=True)
    assert r.returncode == 0 and "Circular" not in r.stderr, r.stderr
    stages = re.findall(r"-m study\.report (\S+)", r.stdout)
    assert stages == ["paper-gains", "tables", "beyond", "ledger", "figures", "document"] or \
        stages.index("tables") < stages.index("beyond") < stages.index("ledger") < stages.index("document")

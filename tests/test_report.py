"""The report's stages end to end on a tiny campaign set: tables, ledger, figures, report.md and report.html.

The full study is `make report`; here every stage runs on 2-3 seeds of a
population of 8 for 3 generations, so the pipeline (not the numbers) is
checked: files appear, the ledger has a verdict for every claim, the HTML is
self-contained, numbers in the text are those of the tables, bad input ends
with one line.
"""

import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import study
from study.campaign import run_campaign
from study.report import tables as T
from study.report.paper_gains import consistency_table, paper_gains_table
from study.report.timing import read_log, run_stage

MODEL = study.load_model()
TINY = {"population": 8, "generations": 3}
VERDICTS = {"reproduced", "not reproduced", "underspecified"}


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
    run_campaign(res / "baselines", variants=("pi", "feedback"), optimizers=("de", "nelder-mead"), seeds=(0,),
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
    md, html = build_document(MODEL, res, tables, out / "figures", out)
    return {"res": res, "out": out, "tables": tabs, "figs": figs, "md": md.read_text(), "html": html.read_text()}


def test_ledger_has_a_verdict_for_every_claim(built):
    L = built["tables"]["ledger"]
    claims = set(L["claim"])
    for c in ("Table 1 plant", "Backlash 1 degree", "Table 2 GA", "Table 3 gains are the GA's optimum",
              "Table 3 ITAE", "Fig. 4 overshoot", "Fig. 4 rise time", "Fig. 4 stable", "Design spec: overshoot < 20 %"):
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
    want = "reproduced" if closest <= T.TOL_ITAE_REL else "not reproduced"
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

"""Robustness sweeps and the Monte Carlo of Table 1 (issue 9, item 2): study.robustness and its figures."""

from __future__ import annotations

import json
import math

import matplotlib
import numpy as np
import pandas as pd
import pytest

import study
from study import robustness as rb
from study.metrics import METRIC_KEYS
from study.report import robustness_figures as rf

matplotlib.use("Agg")

# Table 3's gains with ki x 2.3 under `feedback`: about 19.5 % overshoot at no backlash, rising with the play
# (measured: 19.47 % at 0 deg, 20.00 % at 8 deg), so the 20 % limit is lost inside the 0-8 deg grid
KI_SCALE = (1.0, 2.3, 1.0, 1.0)


@pytest.fixture(scope="module")
def table3(model):
    return np.array(model.published_gains)


def same_metrics(row, metrics: dict):
    for k in (*METRIC_KEYS, "n_switches"):
        want = metrics[k]
        assert (row[k] == want) or (want is None and math.isnan(row[k])), k


def test_sweep_at_one_degree_equals_simulate(model):
    nominal = study.simulate(model, variant="pi", backlash_model="physical", backlash_deg=1.0, trajectory=False)
    df = rb.sweep(model, "pi", None, "backlash-deg", [1.0], backlash_model="physical")
    assert list(df.columns[:2]) == ["backlash_deg", "gains"] and len(df) == 1
    same_metrics(df.iloc[0], nominal.metrics)
    assert bool(df[rb.MEETS][0]) == (nominal.metrics["overshoot_pct"] < rb.overshoot_limit_pct(model))
    # a Table 1 parameter at its nominal value is the nominal plant too
    same_metrics(rb.sweep(model, "pi", None, "k", [model.plant.k]).iloc[0], nominal.metrics)


def test_inertia_ratio_keeps_the_total_inertia(model):
    total = model.plant.Jm + model.plant.Jl
    df = rb.sweep(model, "pi", None, "Jl/Jm", [model.plant.Jl / model.plant.Jm, 4.0])
    assert list(df.columns[:3]) == ["inertia_ratio", "Jm", "Jl"]
    np.testing.assert_allclose(df["Jm"] + df["Jl"], total, rtol=1e-15)
    assert df["Jl"][1] / df["Jm"][1] == pytest.approx(4.0, rel=1e-14)
    nominal = study.simulate(model, variant="pi", trajectory=False).metrics
    assert df["itae"][0] == pytest.approx(nominal["itae"], rel=1e-9)  # 14 = 5.6/0.4 up to rounding of Jm
    assert df["itae"][1] != pytest.approx(nominal["itae"], rel=1e-3)  # and the ratio does change the response


def test_sweep_batches_named_gain_sets_in_order(model, table3):
    gains = {"a": table3, "b": table3 * KI_SCALE}
    df = rb.sweep(model, "feedback", gains, "backlash-deg", [0.0, 2.0])
    assert list(df["gains"]) == ["a", "b", "a", "b"] and list(df["backlash_deg"]) == [0.0, 0.0, 2.0, 2.0]
    one = rb.sweep(model, "feedback", table3 * KI_SCALE, "backlash-deg", [2.0])
    assert one["gains"][0] == rb.GIVEN_GAINS_NAME
    assert df["itae"][3] == one["itae"][0]


def test_monte_carlo_deterministic_and_independent_of_n(model, table3):
    gains = {"table3": table3, "ki_x2.3": table3 * KI_SCALE}
    five = rb.monte_carlo(model, "pi", gains, 5, spread=0.2, seed=3)
    assert len(five) == 10 and list(five["sample"]) == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]
    assert list(five.columns[:10]) == ["sample", *rb.PLANT_PARAMS, "gains"]
    pd.testing.assert_frame_equal(five, rb.monte_carlo(model, "pi", gains, 5, spread=0.2, seed=3))
    three = rb.monte_carlo(model, "pi", gains, 3, spread=0.2, seed=3)
    pd.testing.assert_frame_equal(three, five[five["sample"] < 3].reset_index(drop=True))
    other = rb.monte_carlo(model, "pi", gains, 3, spread=0.2, seed=4)
    assert not np.allclose(other["k"], three["k"])
    nominal = model.plant.as_dict()
    for p in rb.PLANT_PARAMS:
        assert np.all(np.abs(five[p] / nominal[p] - 1.0) <= 0.2)
    # each row is the plain evaluation of its sampled plant
    m2 = study.model_spec.with_plant(model, **five.loc[4, list(rb.PLANT_PARAMS)].to_dict())
    direct = study.evaluate(m2, variant="pi", gains=np.vstack([table3, table3 * KI_SCALE]))
    np.testing.assert_array_equal(five.loc[4:5, "itae"].to_numpy(), direct["itae"].to_numpy())


def test_monte_carlo_bit_identical_across_worker_counts(model):
    one = rb.monte_carlo(model, "pi", None, 6, spread=0.2, seed=11, workers=1)
    two = rb.monte_carlo(model, "pi", None, 6, spread=0.2, seed=11, workers=2)
    pd.testing.assert_frame_equal(one, two, check_exact=True)


def test_monte_carlo_summary(model, table3):
    df = rb.monte_carlo(model, "pi", {"t3": table3}, 4, spread=0.2, seed=0)
    s = rb.summarise_monte_carlo(df).iloc[0]
    assert s["n"] == 4 and s["share_meets_limit"] == df[rb.MEETS].mean()
    assert s["itae_worst"] == df["itae"].max() and s["share_meets_and_stable"] <= s["share_stable"]


@pytest.mark.parametrize("text, name, n, last", [
    ("backlash-deg=0:8:0.5", "backlash-deg", 17, 8.0),
    ("k=1000:5000:1000", "k", 5, 5000.0),
    ("Jl/Jm=2:20:3", "inertia-ratio", 7, 20.0),
    ("Td=0.001:0.01:0.001", "Td", 10, 0.01),
    ("backlash-deg=1:1:1", "backlash-deg", 1, 1.0),
    ("bm=0:0.2:0.3", "bm", 1, 0.0),  # bm may be 0; STOP off the grid is not reached
])
def test_parse_sweep(text, name, n, last):
    got, values = rb.parse_sweep(text)
    assert got == name and len(values) == n and values[-1] == last
    assert np.all(np.diff(values) > 0)
    if name == "Td":
        assert values[2] == 0.003  # rounded, not 0.0030000000000000005


@pytest.mark.parametrize("text, says", [
    ("backlash-deg", "NAME=START:STOP:STEP"),
    ("friction=0:1:0.1", "unknown sweep parameter"),
    ("backlash-deg=0:8", "three numbers"),
    ("backlash-deg=0:8:0.5:1", "three numbers"),
    ("backlash-deg=a:b:c", "must be numbers"),
    ("backlash-deg=0:inf:1", "finite"),
    ("backlash-deg=0:8:0", "STEP must be > 0"),
    ("backlash-deg=0:8:-0.5", "STEP must be > 0"),
    ("backlash-deg=8:0:0.5", "below START"),
    ("backlash-deg=0:1000:0.001", "above the limit"),
    ("backlash-deg=-1:1:1", ">= 0"),
    ("k=0:3300:1100", "> 0"),
    ("Jl/Jm=0:10:1", "> 0"),
])
def test_parse_sweep_errors_are_one_line(text, says):
    with pytest.raises(study.StudyError) as err:
        rb.parse_sweep(text)
    msg = str(err.value)
    assert says in msg and "\n" not in msg


def test_bad_inputs(model, table3):
    cases = [
        lambda: rb.sweep(model, "pi", None, "gear", [1.0]),
        lambda: rb.sweep(model, "pi", None, "backlash-deg", []),
        lambda: rb.sweep(model, "pi", None, "Td", [0.006, float("nan")]),
        lambda: rb.sweep(model, "pi", {"a": np.vstack([table3, table3])}, "k", [3300.0]),
        lambda: rb.sweep(model, "pi", None, "k", [3300.0], scenario=study.Scenario(), horizon=2.0),
        lambda: rb.monte_carlo(model, "pi", None, 0),
        lambda: rb.monte_carlo(model, "pi", None, 2, workers=0),
        lambda: rb.monte_carlo(model, "pi", None, 2, spread=1.5),
        lambda: rb.robustness_report(model, "pi"),
        lambda: rb.robustness_report(model, "pi", sweep_spec="k=1:2:1", monte_carlo_n=3),
        lambda: rb.overshoot_limit_backlash(model, "pi", np.vstack([table3, table3])),
        lambda: rb.grid(model, "pi", None, ("k", [3300.0]), ("k", [3300.0])),
    ]
    for case in cases:
        with pytest.raises(study.StudyError) as err:
            case()
        assert "\n" not in str(err.value)


def test_overshoot_limit_backlash_is_bracketed(model, table3):
    gains = table3 * KI_SCALE
    limit = rb.overshoot_limit_pct(model)
    assert limit == model.ga["overshoot_limit_pct"] == 20.0
    deg = rb.overshoot_limit_backlash(model, "feedback", gains, xtol=1e-4)
    assert 0.0 < deg < 8.0

    def overshoot(d):
        return study.simulate(model, variant="feedback", gains=gains, backlash_deg=d, trajectory=False).metrics[
            "overshoot_pct"]

    assert overshoot(deg - 0.005) < limit <= overshoot(deg + 0.005)
    assert overshoot(0.0) < limit  # met below it from the start of the grid
    # not met at the start of the range: the range's start; met throughout: inf (Table 3's gains, pi, 0-8 deg)
    assert rb.overshoot_limit_backlash(model, "pi", gains, step=4.0) == 0.0
    assert rb.overshoot_limit_backlash(model, "pi", table3, step=2.0) == math.inf
    assert rb.sweep(model, "pi", table3, "backlash-deg", [0.0, 2.0, 4.0, 6.0, 8.0])[rb.MEETS].all()


def test_zero_backlash_is_the_rigid_gear_and_a_tiny_play_is_close(model):
    rigid = study.simulate(model, variant="pi", backlash_model="none", trajectory=False).metrics
    df = rb.sweep(model, "pi", None, "backlash-deg", [0.0, 1e-4], backlash_model="physical")
    same_metrics(df.iloc[0], rigid)
    assert df["n_switches"][1] > 0  # the play is simulated ...
    assert abs(df["itae"][1] - rigid["itae"]) < 1e-5  # ... and 1e-4 deg of it hardly moves the response
    assert abs(df["overshoot_pct"][1] - rigid["overshoot_pct"]) < 1e-3


def test_report_json_is_safe_and_shaped(model):
    rep = rb.robustness_report(model, "series", None, sweep_spec="Td=0.004:0.008:0.002")
    text = json.dumps(rep, allow_nan=False)
    back = json.loads(text)
    assert back["sweep"] == "Td" and len(back["rows"]) == 3 and back["overshoot_limit_pct"] == 20.0
    row = back["rows"][0]
    assert {"Td", "gains", *METRIC_KEYS, rb.MEETS} <= set(row)
    assert [r["Td"] for r in back["rows"]] == [0.004, 0.006, 0.008]
    assert not row["stable"] and row["itae"] is None  # Table 3's gains in series diverge: null, not NaN

    rep = rb.robustness_report(model, "feedback", {"k": np.array(model.published_gains) * KI_SCALE},
                               sweep_spec="backlash-deg=0:8:4")
    deg = rep["overshoot_limit_backlash_deg"]["k"]
    assert 4.0 < deg < 8.0 and rep["sweep"] == "backlash-deg" and "backlash_deg" in rep["rows"][0]

    rep = rb.robustness_report(model, "pi", None, monte_carlo_n=3, spread=0.1, seed=2)
    json.dumps(rep, allow_nan=False)
    assert rep["monte_carlo"] == {"n": 3, "spread": 0.1, "seed": 2} and len(rep["rows"]) == 3
    assert {"sample", *rb.PLANT_PARAMS} <= set(rep["rows"][0]) and rep["summary"][0]["n"] == 3


def test_figures(model, table3):
    limit = rb.overshoot_limit_pct(model)
    sw = rb.sweep(model, "pi", {"t3": table3, "ki": table3 * KI_SCALE}, "backlash-deg", [0.0, 4.0, 8.0])
    fig = rf.fig_sweep(sw, "backlash-deg", limit, limit_at={"t3": math.inf, "ki": 0.0})
    assert len(fig.axes) == 2
    assert any(np.allclose(line.get_ydata(), limit) for line in fig.axes[0].lines)  # the limit is drawn
    mp = rb.backlash_gain_map(model, "pi", table3, [0.0, 4.0], [0.8, 1.2])
    assert sorted(mp["gain_scale"].unique()) == [0.8, 1.2]
    assert mp.loc[mp["gain_scale"] == 1.2, "kp"].iloc[0] == pytest.approx(1.2 * table3[0])
    fig2 = rf.fig_heatmap(mp, "backlash_deg", "gain_scale", "overshoot_pct", limit_pct=limit,
                          marks={"Table 3": (1.0, 1.0)})
    assert len(fig2.axes) == 2  # the map and its colour bar
    mc = rb.monte_carlo(model, "pi", {"t3": table3}, 3, seed=0)
    fig3 = rf.fig_monte_carlo(mc, limit)
    assert len(fig3.axes) == 3
    with pytest.raises(study.StudyError):
        rf.fig_heatmap(sw, "backlash_deg", "kp", "itae")  # two gain sets per cell
    for f in (fig, fig2, fig3):
        matplotlib.pyplot.close(f)


def test_monte_carlo_limit_cycles_match_the_long_simulation():
    """The limit-cycle column of a Monte Carlo row is measure_limit_cycle on that row's plant."""
    from study.limit_cycle import measure_limit_cycle
    from study.robustness import LIMIT_CYCLE_COLUMNS, monte_carlo, sample_plants, summarise_monte_carlo

    model = study.load_model()
    ringing = {"ringing": (57.8, 96.7149, 5.9591, 0.5060)}  # kp x 1.2: a limit cycle on the nominal plant
    df = monte_carlo(model, "pi", ringing, 4, 0.05, seed=3, limit_cycles=True)
    assert set(LIMIT_CYCLE_COLUMNS) <= set(df.columns)
    plants = sample_plants(model, 4, 0.05, seed=3)
    for i in (0, 3):
        c = measure_limit_cycle(plants[i], "pi", ringing["ringing"])
        assert bool(df["limit_cycle"].iloc[i]) == c.sustained
        if c.sustained:
            assert df["limit_cycle_frequency_rad_s"].iloc[i] == c.frequency_rad_s
    assert df["limit_cycle"].any()  # +-5 % around a cycling plant keeps some cycles
    share = summarise_monte_carlo(df)["share_limit_cycle"].iloc[0]
    assert share == df["limit_cycle"].mean()
    two = monte_carlo(model, "pi", ringing, 4, 0.05, seed=3, limit_cycles=True, workers=2)
    assert df.equals(two)

"""Robust and margin-constrained objectives (study.robust_tuning), checked against direct evaluations."""

import numpy as np
import pandas as pd
import pytest

import study
from study import frequency, linear
from study.errors import StudyError
from study.ga import GASettings, run_ga
from study.objective import CachedObjective, Objective
from study.robust_tuning import (
    HOLDOUT_COLUMNS,
    MAX_SHORTFALL,
    MarginLimits,
    MarginObjective,
    RobustObjective,
    compare_on_holdout,
    holdout_samples,
    loop_margins,
)
from study.robustness import sample_plants

N_TUNE, TUNE_SEED = 4, 0
# pi gain sets, found by short robust GA runs (20 x 30): stable and below the overshoot limit on the tuning sample
ROBUST_PI = [(33.0969, 5.6669, 7.7302, 0.1550), (34.0441, 6.0327, 8.4213, 1.2922)]
PM30_PI = (15.4060, 2.6595, 16.0359, 0.3313)  # phase margin about 32 deg, Ms about 2.1 (Pade)


def direct(model, gains, n=N_TUNE, seed=TUNE_SEED, variant="pi"):
    """ITAE and overshoot of each gain set on each sampled plant, by study.evaluate: arrays (n_samples, n_gains)."""
    dfs = [study.evaluate(m, variant=variant, gains=np.array(gains)) for m in sample_plants(model, n, 0.2, seed)]
    return (np.stack([d["itae"].to_numpy(float) for d in dfs]), np.stack([d["overshoot_pct"].to_numpy(float) for d in dfs]),
            np.stack([d["stable"].to_numpy(bool) for d in dfs]))


@pytest.mark.parametrize("statistic, reduce", [("mean", np.mean), ("worst", np.max)])
def test_robust_value_is_the_statistic_of_per_plant_itae(model, statistic, reduce):
    itae, os_, stable = direct(model, ROBUST_PI)
    assert stable.all() and (os_ < 20.0).all()  # the premise: feasible on every plant
    f = RobustObjective.for_sample(model, N_TUNE, 0.2, TUNE_SEED, statistic, variant="pi")
    J = f(np.array(ROBUST_PI))
    np.testing.assert_allclose(J, reduce(itae, axis=0), rtol=1e-12)
    m = f.metrics(np.array(ROBUST_PI[0]))
    assert m["itae_mean"] == pytest.approx(itae[:, 0].mean(), rel=1e-12)
    assert m["itae_worst"] == pytest.approx(itae[:, 0].max(), rel=1e-12)
    assert m["overshoot_pct"] == pytest.approx(os_[:, 0].max(), rel=1e-12)
    assert m["n_feasible"] == N_TUNE and m["n_samples"] == N_TUNE and m["stable"]
    assert f.n_simulations == 2 * N_TUNE


def test_robust_penalty_is_the_worst_sample_penalty(model):
    """Under a tight overshoot limit some plants break it: J is the penalty of the worst overshoot."""
    limit = 0.3
    itae, os_, stable = direct(model, ROBUST_PI)
    assert ((os_ >= limit).any(axis=0)).all() and stable.all()
    obj = Objective(overshoot_limit_pct=limit)
    sc = study.Scenario.from_model(model, variant="pi")
    f = RobustObjective(tuple(CachedObjective(m, sc, obj) for m in sample_plants(model, N_TUNE, 0.2, TUNE_SEED)))
    np.testing.assert_allclose(f(np.array(ROBUST_PI)), obj.penalty_infeasible + os_.max(axis=0) - limit, rtol=1e-12)


def test_robust_objective_unstable_on_one_plant_is_unstable(model):
    """Table 3's gains leave some of 8 sampled plants (seed 0) linearly unstable under pi."""
    _, _, stable = direct(model, [model.published_gains], n=8)
    assert not stable.all() and stable.any()
    f = RobustObjective.for_sample(model, 8, 0.2, TUNE_SEED, "mean", variant="pi")
    assert f(np.array([model.published_gains]))[0] == Objective.from_model(model).penalty_unstable
    assert f.metrics(np.array(model.published_gains))["n_feasible"] == int(stable.sum())


def test_run_ga_takes_the_robust_objective(model):
    f = RobustObjective.for_sample(model, 2, 0.2, TUNE_SEED, "worst", variant="pi")
    s = GASettings.from_model(model, population=8, generations=3)
    res = run_ga(f, s, seed=2)
    assert res.objective == pytest.approx(f(res.gains[None, :])[0])
    assert f.objective.feasible(res.objective)  # seed 2 finds a gain set feasible on both plants
    assert res.metrics["itae"] == pytest.approx(res.objective, rel=1e-12)  # worst: the objective is the largest ITAE
    assert res.n_simulations == f.n_simulations == sum(g.n_simulations for g in f.per_plant)
    assert list(res.history["n_simulations"])[-1] == res.n_simulations
    again = run_ga(RobustObjective.for_sample(model, 2, 0.2, TUNE_SEED, "worst", variant="pi"), s, seed=2)
    np.testing.assert_array_equal(res.gains, again.gains)


def test_bad_statistic_and_empty_sample(model):
    with pytest.raises(StudyError, match="robust statistic"):
        RobustObjective.for_sample(model, 2, statistic="median")
    with pytest.raises(StudyError, match="at least one plant"):
        RobustObjective(())


# --------------------------------------------------------------------------- margins


def test_margin_violation_is_penalised_by_its_shortfall(model):
    f = MarginObjective.for_model(model, MarginLimits(phase_margin_deg=30.0), variant="pi")
    g = np.array(model.published_gains)
    pm = linear.margins(model.plant, "pi", g)["phase_margin_deg"]
    assert 0 < pm < 30.0
    base = CachedObjective.for_model(model, variant="pi")(g[None, :])[0]
    assert Objective.from_model(model).feasible(base)  # feasible without the margin limit
    J = f(g[None, :])[0]
    assert J == pytest.approx(f.objective.penalty_infeasible + (30.0 - pm) / 30.0, rel=1e-12)
    assert not f.objective.feasible(J) and J < f.objective.penalty_unstable


def test_margin_satisfied_is_not_penalised(model):
    g = np.array(PM30_PI)
    assert linear.margins(model.plant, "pi", g)["phase_margin_deg"] >= 30.0
    base = CachedObjective.for_model(model, variant="pi")(g[None, :])[0]
    for lim in (MarginLimits(phase_margin_deg=30.0), MarginLimits(gain_margin_db=6.0), MarginLimits(sensitivity_peak=2.5)):
        f = MarginObjective.for_model(model, lim, variant="pi")
        assert f(g[None, :])[0] == base, lim.label()
        assert f.metrics(g)["phase_margin_deg"] >= 30.0


def test_exact_delay_margins_give_the_same_verdicts(model):
    """With study.frequency.margins (delay exact) in place of the Pade margins: the same J for both gain sets."""
    G = np.array([model.published_gains, PM30_PI])
    lim = MarginLimits(phase_margin_deg=30.0, sensitivity_peak=2.5)
    pade = MarginObjective.for_model(model, lim, variant="pi")(G)
    exact = MarginObjective.for_model(model, lim, margins_of=frequency.margins, variant="pi")(G)
    np.testing.assert_allclose(exact, pade, rtol=1e-6)
    assert not Objective.from_model(model).feasible(exact[0]) and Objective.from_model(model).feasible(exact[1])


@pytest.mark.parametrize("limits", [MarginLimits(gain_margin_db=6.0), MarginLimits(sensitivity_peak=2.0)])
def test_table3_breaks_gain_margin_and_ms_limits(model, limits):
    f = MarginObjective.for_model(model, limits, variant="pi")
    J = f(np.array([model.published_gains]))[0]
    assert f.objective.penalty_infeasible < J < f.objective.penalty_infeasible + MAX_SHORTFALL


def test_sensitivity_peak_matches_a_dense_frequency_grid(model):
    for g in (model.published_gains, PM30_PI):
        L = linear.open_loop(model.plant, "pi", g)
        w = np.logspace(1, 3, 20_001)  # rad/s; the peaks are near 110-160 rad/s
        ms_grid = np.max(1.0 / np.abs(1.0 + L(1j * w)))
        assert loop_margins(model.plant, "pi", g)["sensitivity_peak"] == pytest.approx(ms_grid, rel=1e-3)


def test_margin_limits_shortfall_and_validation():
    lim = MarginLimits(phase_margin_deg=30.0, sensitivity_peak=2.0)
    assert lim.shortfall({"phase_margin_deg": 45.0, "sensitivity_peak": 1.5}) == 0.0
    assert lim.shortfall({"phase_margin_deg": 15.0, "sensitivity_peak": 3.0}) == pytest.approx(0.5 + 0.5)
    assert lim.shortfall({"phase_margin_deg": float("inf"), "sensitivity_peak": 1.0}) == 0.0
    assert lim.shortfall({"phase_margin_deg": float("nan"), "sensitivity_peak": 1.0}) == MAX_SHORTFALL
    assert lim.shortfall({"phase_margin_deg": 30.0, "sensitivity_peak": float("inf")}) == MAX_SHORTFALL
    assert MarginLimits().label() == "unconstrained"
    with pytest.raises(StudyError, match="phase_margin_deg"):
        MarginLimits(phase_margin_deg=-5)
    with pytest.raises(StudyError, match=">= 1"):
        MarginLimits(sensitivity_peak=0.5)


# --------------------------------------------------------------------------- hold-out


def test_holdout_matches_direct_evaluation(model):
    gains = {"table3": model.published_gains, "robust": ROBUST_PI[0]}
    n, seed = 5, 7
    table = compare_on_holdout(model, "pi", gains, n=n, spread=0.2, seed=seed, tuning_seed=TUNE_SEED)
    assert list(table.columns) == list(HOLDOUT_COLUMNS) and list(table["name"]) == ["table3", "robust"]
    itae, os_, stable = direct(model, list(gains.values()), n=n, seed=seed)
    feasible = stable & (os_ < 20.0)
    for j, row in table.iterrows():
        ok = stable[:, j]
        assert row["share_stable"] == pytest.approx(ok.mean())
        assert row["share_feasible"] == pytest.approx(feasible[:, j].mean())
        assert row["itae_mean"] == pytest.approx(itae[ok, j].mean(), rel=1e-12)
        assert row["itae_worst"] == pytest.approx(itae[ok, j].max(), rel=1e-12)
        assert row["overshoot_pct_worst"] == pytest.approx(os_[ok, j].max(), rel=1e-12)
    long = holdout_samples(model, "pi", gains, n=n, seed=seed)
    assert len(long) == 2 * n and set(long["sample"]) == set(range(n))
    pd.testing.assert_frame_equal(long, holdout_samples(model, "pi", gains, n=n, seed=seed))


def test_holdout_refuses_the_tuning_seed_and_empty_input(model):
    with pytest.raises(StudyError, match="tuning seed"):
        compare_on_holdout(model, "pi", {"a": model.published_gains}, n=2, seed=0, tuning_seed=0)
    with pytest.raises(StudyError, match="no gain sets"):
        compare_on_holdout(model, "pi", {}, n=2, seed=1)
    with pytest.raises(StudyError, match="gains must be >= 0"):
        compare_on_holdout(model, "pi", {"bad": (-1.0, 1.0, 1.0, 1.0)}, n=2, seed=1)

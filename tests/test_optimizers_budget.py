"""A budget is a hard limit: every baseline stays within it, counted on what the objective really ran."""

import numpy as np
import pytest

import study.objective
from study.ga import GASettings
from study.model_spec import load_model
from study.objective import CachedObjective
from study.optimizers import OPTIMIZERS, run_optimizer
from study.scenario import Scenario

MODEL = load_model()
SCENARIO = Scenario.from_model(MODEL, variant="pi", horizon=1.0)  # short: the count, not the response, is tested
BASELINES = [o for o in OPTIMIZERS if o != "ga"]


class Counting(CachedObjective):
    """The objective, counting every distinct gain set it was asked for, independently of its own counter."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.asked: set[bytes] = set()

    def __call__(self, G):
        G = np.atleast_2d(np.asarray(G, dtype=float))
        self.asked.update(row.tobytes() for row in G)
        return super().__call__(G)


@pytest.fixture
def simulated(monkeypatch):
    """The number of gain sets the objective really simulated (study.simulation.evaluate_columns)."""
    count = {"n": 0}
    evaluate_columns = study.objective.evaluate_columns

    def counting_evaluate(model, scenario, G, **kw):
        count["n"] += len(G)
        return evaluate_columns(model, scenario, G, **kw)

    monkeypatch.setattr(study.objective, "evaluate_columns", counting_evaluate)
    return count


# 50 and 100 are the cases (DE used 80 of 50, pymoo's GA 120 of 100); 1 and 41 cut the first batches
@pytest.mark.parametrize("budget", [1, 41, 50, 100])
@pytest.mark.parametrize("name", BASELINES)
def test_each_baseline_stays_within_its_budget(name, budget, simulated):
    f = Counting(MODEL, SCENARIO)
    res = run_optimizer(name, f, GASettings.from_model(MODEL), seed=3, budget=budget)
    assert len(f.asked) <= budget, f"{name} asked for {len(f.asked)} gain sets on a budget of {budget}"
    assert simulated["n"] <= budget
    assert res.n_simulations == f.n_simulations == len(f.asked)
    # the whole budget is used (Nelder-Mead's starts are budget/10 evaluations each, scipy may end one early)
    assert res.n_simulations >= (0.8 * budget if name == "nelder-mead" else budget)
    assert np.isfinite(res.objective) and res.history["n_simulations"].max() <= budget


def test_the_ga_stays_within_its_settings():
    s = GASettings.from_model(MODEL, population=10, generations=4)
    f = Counting(MODEL, SCENARIO)
    res = run_optimizer("ga", f, s, seed=0)
    assert res.n_simulations == len(f.asked) <= s.population * (s.generations + 1)


@pytest.mark.parametrize("budget", [0, -5, 2.5, True])
def test_a_budget_below_one_simulation_is_refused(budget):
    from study.errors import StudyError

    with pytest.raises(StudyError, match="budget"):
        run_optimizer("de", CachedObjective(MODEL, SCENARIO), GASettings.from_model(MODEL), seed=0, budget=budget)

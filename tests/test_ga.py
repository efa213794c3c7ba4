"""The GA of Table 2 and the baselines: optimum finding, determinism, constraints, bad settings."""

import json

import numpy as np
import pandas as pd
import pytest

import study
from study.errors import StudyError
from study.ga import GASettings, run_ga
from study.objective import CachedObjective, Objective
from study.optimizers import OPTIMIZERS, run_optimizer

MODEL = study.load_model()


class Toy:
    """A known optimum inside the bounds: a shifted, scaled sphere."""

    def __init__(self, opt, scale):
        self.opt, self.scale, self.n_simulations, self.cache = np.asarray(opt), np.asarray(scale), 0, {}

    def __call__(self, G):
        G = np.atleast_2d(G)
        self.n_simulations += len(G)
        J = np.sum(((G - self.opt) / self.scale) ** 2, axis=1)
        for g, j in zip(G, J):
            self.cache[g.tobytes()] = j
        return J

    def metrics(self, g):
        return {"itae": float(self.cache[np.asarray(g).tobytes()]), "overshoot_pct": 0.0}


@pytest.mark.parametrize("reading", ["haupt", "matlab"])
def test_ga_finds_a_known_optimum(reading):
    s = GASettings.from_model(MODEL, reading=reading)
    opt = np.array([30.0, 50.0, 5.0, 0.7])
    scale = np.array(s.upper) - np.array(s.lower)
    res = run_ga(Toy(opt, scale), s, seed=3)
    assert np.all(np.abs(res.gains - opt) / scale < 0.02)
    assert res.history["best_objective"].is_monotonic_decreasing


def test_same_seed_same_bits_other_seed_differs():
    s = GASettings.from_model(MODEL, population=10, generations=4)
    f = lambda: CachedObjective.for_model(MODEL, variant="pi")  # noqa: E731
    a, b, c = run_ga(f(), s, 7), run_ga(f(), s, 7), run_ga(f(), s, 8)
    assert np.array_equal(a.gains, b.gains) and a.objective == b.objective
    pd.testing.assert_frame_equal(a.history, b.history)
    assert not np.array_equal(a.gains, c.gains)


def test_kept_genomes_are_not_simulated_again():
    s = GASettings.from_model(MODEL, population=12, generations=6)
    res = run_ga(CachedObjective.for_model(MODEL, variant="pi"), s, 0)
    # 12 at the start; then per generation the 6 children plus at most the 5 kept rows below the best that a
    # mutation changed (Haupt: ceil(11 * 4 * 0.2) = 9 mutated genes): 12 + 6 * (6 + 5) = 78 new genomes at most
    assert res.n_simulations <= 12 + 6 * (6 + 5)
    assert res.history["n_simulations"].iloc[-1] == res.n_simulations


def test_over_the_limit_never_beats_feasible_and_penalties_are_finite():
    P = Objective.from_model(MODEL)
    df = pd.DataFrame({
        "itae": [0.5, 0.01, np.nan, 12000.0, 0.02], "overshoot_pct": [5.0, 25.0, np.nan, 10.0, 19.999],
        "stable": [True, True, False, True, False],
    })
    J = P(df)
    assert np.all(np.isfinite(J))
    assert J[1] > max(J[0], J[3])  # overshoot 25 % with ITAE 0.01 loses to every feasible candidate
    assert J[2] == J[4] == P.penalty_unstable > J[1]
    assert J[0] == 0.5 and J[3] == 12000.0
    # on real simulations: unstable gains get the finite penalty
    f = CachedObjective.for_model(MODEL)
    Jr = f(np.array([MODEL.published_gains, [100.0, 200.0, 20.0, 2.0]]))
    assert np.all(np.isfinite(Jr)) and Jr[0] < P.penalty_infeasible


@pytest.mark.parametrize("name", [o for o in OPTIMIZERS if o != "ga"])
def test_baselines_respect_budget_and_bounds(name):
    s = GASettings.from_model(MODEL)
    f = CachedObjective.for_model(MODEL, variant="feedback")
    res = run_optimizer(name, f, s, seed=1, budget=120)
    assert res.n_simulations <= 120  # the budget is a hard limit
    assert np.all(res.gains >= np.array(s.lower)) and np.all(res.gains <= np.array(s.upper))
    assert np.isfinite(res.objective)
    again = run_optimizer(name, CachedObjective.for_model(MODEL, variant="feedback"), s, seed=1, budget=120)
    assert np.array_equal(res.gains, again.gains)


def test_ci_target_a_short_seeded_run_meets_the_design_spec():
    t = MODEL.targets
    s = GASettings.from_model(MODEL, population=int(t["ci_population"]), generations=int(t["ci_generations"]))
    res = run_ga(CachedObjective.for_model(MODEL, variant="pi"), s, int(t["ci_seed"]))
    assert res.metrics["overshoot_pct"] < MODEL.ga["overshoot_limit_pct"]
    assert res.metrics["itae"] <= t["ci_itae_max"]


def test_reversed_bounds_in_a_model_file(tmp_path, cli):
    text = MODEL.path and open(MODEL.path).read()
    bad = tmp_path / "m.toml"
    bad.write_text(text.replace("lower = { value = [0.01, 0.01, 0.01, 0.001]", "lower = { value = [200.0, 0.01, 0.01, 0.001]"))
    out = cli("tune", "--model", str(bad))
    assert out.returncode == 2 and "bounds reversed" in out.stderr


def test_tune_json(cli):
    out = cli("tune", "--seed", "0", "--population", "8", "--generations", "2", "--json")
    d = json.loads(out.stdout)
    assert set(d["gains"]) == {"kp", "ki", "kp1", "kd1"}
    for k in ("itae", "overshoot_pct", "rise_time_s", "objective", "seed", "n_simulations", "wall_s"):
        assert k in d


def test_two_switches_at_one_instant_do_not_break_a_run():
    # seed 3 of the Table-2 GA (pi, physical) meets a candidate whose gear switches twice at
    # one instant; the delayed input then has a piece of zero length (once a ZeroDivisionError)
    res = run_ga(CachedObjective.for_model(MODEL, variant="pi"), GASettings.from_model(MODEL), 3)
    assert np.isfinite(res.objective) and res.metrics["overshoot_pct"] < 20


@pytest.mark.parametrize("elite", [6, 100, -1])
def test_a_matlab_elite_count_outside_the_population_is_refused(elite):
    # a count of the whole population left no parents: a division by zero, then a GA of elites only
    with pytest.raises(StudyError, match=r"elite count \(matlab_elite_count\) must be in \[0, population\)"):
        GASettings(reading="matlab", population=6, elite_count=elite).validate()
    GASettings(reading="matlab", population=6, elite_count=5).validate()


def test_the_history_median_is_numpys_to_the_bit():
    # ga.median replaces numpy.median in every generation's record: the same value for odd and even counts, ties
    # and the finite penalties of J (never NaN)
    from study.ga import median

    rng = np.random.default_rng(11)
    for n in [1, 2, 3, 4, 39, 40, 41, 100]:
        for _ in range(50):
            x = rng.choice([rng.random(), 1e5 + rng.random(), 1e7], size=n)  # ties and penalties
            x = np.where(rng.random(n) < 0.5, x, rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n))
            assert median(x) == float(np.median(x)), (n, x)

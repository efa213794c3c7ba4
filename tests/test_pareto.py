"""Pareto fronts by NSGA-II (study.pareto): non-dominated, seeded, within the GA's bounds, placed points."""

import matplotlib
import numpy as np
import pandas as pd
import pytest

import study
from study.errors import StudyError
from study.ga import GASettings
from study.objective import GENES
from study.pareto import FRONT_COLUMNS, PLACE_COLUMNS, non_dominated, pareto_front, place_on_front, point_metrics
from study.report.tuning_figures import fig_pareto

POP, GENS = 12, 6  # a small NSGA-II run: 72 evaluations


def dominated_any(F: np.ndarray) -> bool:
    """Some row of F (minimised columns) is dominated by another row."""
    for i in range(len(F)):
        better_eq = np.all(F <= F[i], axis=1)
        strictly = np.any(F < F[i], axis=1)
        if np.any(better_eq & strictly):
            return True
    return False


@pytest.fixture(scope="module")
def settings(model):
    return GASettings.from_model(model, population=POP, generations=GENS)


@pytest.fixture(scope="module")
def fronts(model, settings):
    return {against: pareto_front(model, "parallel", against, settings, seed=0) for against in ("overshoot", "delay-margin")}


@pytest.mark.parametrize("against, col, sense", [("overshoot", "overshoot_pct", 1.0), ("delay-margin", "delay_margin_s", -1.0)])
def test_front_is_non_dominated_and_within_bounds(fronts, settings, against, col, sense):
    front = fronts[against]
    assert list(front.columns) == list(FRONT_COLUMNS) and len(front) >= 2
    assert front.attrs["n_evaluated"] >= len(front)
    F = np.column_stack([front["itae"], sense * front[col]])
    assert np.all(np.isfinite(F)) and not dominated_any(F)
    assert np.all(np.diff(front["itae"].to_numpy()) >= 0)
    G = front[list(GENES)].to_numpy()
    assert np.all(G >= np.array(settings.lower)) and np.all(G <= np.array(settings.upper))


def test_front_metrics_are_the_engines(model, fronts):
    """The front's ITAE and overshoot are those study.evaluate gives its gain sets; the delay-margin front meets the limit."""
    for front in fronts.values():
        df = study.evaluate(model, variant="parallel", gains=front[list(GENES)].to_numpy())
        np.testing.assert_allclose(front["itae"], df["itae"], rtol=1e-12)
        np.testing.assert_allclose(front["overshoot_pct"], df["overshoot_pct"], rtol=1e-12)
        assert df["stable"].all()
    assert (fronts["delay-margin"]["overshoot_pct"] < 20.0).all() and (fronts["delay-margin"]["delay_margin_s"] > 0).all()


def test_front_is_seeded_deterministic(model, settings, fronts):
    again = pareto_front(model, "parallel", "overshoot", settings, seed=0)
    pd.testing.assert_frame_equal(again, fronts["overshoot"])
    other = pareto_front(model, "parallel", "overshoot", settings, seed=1)
    assert not other[list(GENES)].equals(fronts["overshoot"][list(GENES)])


def test_non_dominated_of_a_known_set():
    df = pd.DataFrame({"itae": [1.0, 2.0, 2.0, 3.0, 0.5, 1.0], "overshoot_pct": [5.0, 1.0, 3.0, 0.0, 9.0, 5.0],
                       "delay_margin_s": [1.0, 2.0, 3.0, 0.5, 0.1, 1.0]})
    assert non_dominated(df, "overshoot")["itae"].tolist() == [0.5, 1.0, 2.0, 3.0]  # (2, 3) dominated by (2, 1), a duplicate dropped
    dm = non_dominated(df, "delay-margin")
    assert list(zip(dm["itae"], dm["delay_margin_s"])) == [(0.5, 0.1), (1.0, 1.0), (2.0, 3.0)]


def test_place_on_front_by_hand():
    front = pd.DataFrame({"itae": [0.1, 0.2, 0.4], "overshoot_pct": [10.0, 5.0, 0.0], "delay_margin_s": [1.0, 2.0, 4.0]})
    pts = pd.DataFrame({"name": ["behind", "on", "beyond"], "kp": 1.0, "ki": 1.0, "kp1": 1.0, "kd1": 1.0,
                        "itae": [0.3, 0.2, 0.05], "overshoot_pct": [6.0, 5.0, 20.0], "delay_margin_s": [1.5, 2.0, 5.0],
                        "stable": True, "feasible": True})
    p = place_on_front(front, pts, "overshoot").set_index("name")
    assert list(p.reset_index().columns) == list(PLACE_COLUMNS)
    assert p.loc["behind", "dominated"] and p.loc["behind", "n_dominating"] == 1  # (0.2, 5) beats (0.3, 6)
    assert p.loc["behind", "itae_gap"] == pytest.approx(0.1) and p.loc["behind", "second_gap"] == pytest.approx(6.0 - 5.0)
    assert not p.loc["on", "dominated"] and p.loc["on", "itae_gap"] == pytest.approx(0.0)
    assert not p.loc["beyond", "dominated"] and np.isnan(p.loc["beyond", "second_gap"])  # no front point that fast
    q = place_on_front(front, pts, "delay-margin").set_index("name")
    assert q.loc["behind", "dominated"] and q.loc["behind", "second_gap"] == pytest.approx(2.0 - 1.5)
    assert not q.loc["beyond", "dominated"] and np.isnan(q.loc["beyond", "itae_gap"])


def test_points_and_figure(model, fronts):
    pts = point_metrics(model, "parallel", {"Table 3": model.published_gains, "slow": (5.0, 2.0, 1.0, 0.1)})
    df = study.evaluate(model, variant="parallel", gains=np.array([model.published_gains, (5.0, 2.0, 1.0, 0.1)]))
    np.testing.assert_allclose(pts["itae"], df["itae"], rtol=1e-12)
    placed = place_on_front(fronts["overshoot"], pts, "overshoot")
    fig = fig_pareto(fronts["overshoot"], placed, "overshoot", overshoot_limit_pct=20.0, title="parallel")
    assert isinstance(fig, matplotlib.figure.Figure)
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert any(lab.startswith("Table 3 (") for lab in labels) and any(lab.startswith("slow (") for lab in labels)
    matplotlib.pyplot.close(fig)


def test_bad_front_name(model, settings):
    with pytest.raises(StudyError, match="unknown front"):
        pareto_front(model, "pi", "settling", settings)
    with pytest.raises(StudyError, match="no gain sets"):
        point_metrics(model, "pi", {})

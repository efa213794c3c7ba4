"""CI check of the targets recorded in models/paper.toml [targets].

A change that moves a reproduced number of Table 3's gains beyond
``reproduced_rel_tol`` fails here, whichever stage it came from (model file,
plant, engine, metrics).
"""

import itertools

import pytest

import study
from study.model_spec import TARGET_METRIC_UNITS, TARGET_READINGS

MODEL = study.load_model()
TARGETS = MODEL.targets
VARIANTS = ("parallel", "feedback", "pi")


def _reading(reading: str) -> dict:
    if reading == "none_rigid":
        return {"backlash_model": "none", "play": "total"}
    bm, play = reading.split("_")
    return {"backlash_model": bm, "play": play}


CASES = [(m, v, r) for m, v, r in itertools.product(TARGET_METRIC_UNITS, VARIANTS, TARGET_READINGS)
         if f"paper_{m}_{v}_{r}" in TARGETS]


def test_every_reading_has_its_targets():
    missing = [f"paper_{m}_{v}_{r}" for m, v, r in itertools.product(TARGET_METRIC_UNITS, VARIANTS, TARGET_READINGS)
               if f"paper_{m}_{v}_{r}" not in TARGETS]
    assert not missing, f"models/paper.toml [targets] lacks {missing}"
    assert 0 < TARGETS["reproduced_rel_tol"] <= 1e-4


@pytest.fixture(scope="module")
def responses():
    cache = {}

    def get(variant, reading):
        key = (variant, reading)
        if key not in cache:
            cache[key] = study.simulate(MODEL, variant=variant, gains=MODEL.published_gains,
                                        backlash_deg=MODEL.backlash_deg, horizon=MODEL.horizon, **_reading(reading))
        return cache[key]

    return get


@pytest.mark.parametrize("metric,variant,reading", CASES, ids=[f"{m}-{v}-{r}" for m, v, r in CASES])
def test_reproduced_number_of_table3_gains_holds(responses, metric, variant, reading):
    target = TARGETS[f"paper_{metric}_{variant}_{reading}"]
    got = responses(variant, reading).metrics[metric]
    assert got is not None, f"{variant}, {reading}: response diverged"
    tol = TARGETS["reproduced_rel_tol"] * abs(target)
    assert abs(got - target) <= tol, f"{metric} {variant} {reading}: {got!r} moved from {target!r} (tol {tol:.2e})"


def test_overshoot_limit_is_the_papers_and_table3_meets_it(responses):
    limit = MODEL.published["overshoot_limit_pct"]
    assert MODEL.ga["overshoot_limit_pct"] == limit == 20.0
    for variant, reading in itertools.product(VARIANTS, TARGET_READINGS):
        m = responses(variant, reading).metrics
        assert m["stable"] and m["overshoot_pct"] < limit, (variant, reading)


def test_series_with_table3_gains_is_unstable_in_every_reading(responses):
    for reading in TARGET_READINGS:
        m = responses("series", reading).metrics
        assert not m["stable"], reading


def test_no_reading_reproduces_the_papers_itae(responses):
    """The finding of the ledger, held fixed: a change that brings some reading within 1 % of 0.0897
    must be looked at (and the ledger and report regenerated), not slip through."""
    paper = MODEL.published["itae"]
    for variant, reading in itertools.product(VARIANTS, TARGET_READINGS):
        itae = responses(variant, reading).metrics["itae"]
        assert abs(itae / paper - 1) > 0.01, (variant, reading, itae)

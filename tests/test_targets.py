"""CI check of the engine's regression values for Table 3's gains (tests/data/regression.toml).

A change that moves a reproduced number of Table 3's gains beyond
``reproduced_rel_tol`` fails here, whichever stage it came from (model file,
plant, engine, metrics). The values are engine output, so they live with the
tests, not in the model file (issue 8 item 4). After an intended change,
``python tests/test_targets.py`` rewrites the file from the current engine.
"""

import itertools
import math
import tomllib
from pathlib import Path

import pytest

import study

MODEL = study.load_model()
REGRESSION_FILE = Path(__file__).resolve().parent / "data" / "regression.toml"
VARIANTS = ("parallel", "feedback", "pi")
# paper_<metric>_<variant>_<reading>; a reading is none_rigid (no backlash) or <backlash model>_<play>
METRIC_UNITS = {"itae": "rad*s", "overshoot_pct": "%", "rise_time_s": "s"}
READINGS = ("none_rigid", "deadzone_total", "deadzone_half", "physical_total", "physical_half")
KEYS = {f"paper_{m}_{v}_{r}": u for m, u in METRIC_UNITS.items() for v in VARIANTS for r in READINGS}
TOL_KEY = "reproduced_rel_tol"


def load_regression(path=REGRESSION_FILE) -> dict[str, float]:
    """The [regression] values of ``path``, each checked for the model files' value/unit/source shape and unit."""
    table = tomllib.loads(path.read_text())["regression"]
    out = {}
    for key, entry in table.items():
        unit = "-" if key == TOL_KEY else KEYS.get(key)
        assert unit is not None, f"{path}: unknown key {key}"
        assert set(entry) == {"value", "unit", "source"}, f"{path}: {key} needs exactly value, unit, source"
        assert entry["unit"] == unit, f"{path}: {key} has unit {entry['unit']!r}, expected {unit!r}"
        assert isinstance(entry["value"], float) and math.isfinite(entry["value"]) and entry["value"] > 0, key
        out[key] = entry["value"]
    return out


REGRESSION = load_regression()


def _reading(reading: str) -> dict:
    if reading == "none_rigid":
        return {"backlash_model": "none", "play": "total"}
    bm, play = reading.split("_")
    return {"backlash_model": bm, "play": play}


def _simulate(variant, reading):
    return study.simulate(MODEL, variant=variant, gains=MODEL.published_gains, backlash_deg=MODEL.backlash_deg,
                          horizon=MODEL.horizon, **_reading(reading))


CASES = [(m, v, r) for m, v, r in itertools.product(METRIC_UNITS, VARIANTS, READINGS)]


def test_every_reading_has_its_regression_value():
    missing = sorted(set(KEYS) - set(REGRESSION))
    assert not missing, f"{REGRESSION_FILE} lacks {missing}"
    assert 0 < REGRESSION[TOL_KEY] <= 1e-4


def test_the_model_file_holds_no_engine_output():
    assert not {k for k in MODEL.targets if k.startswith("paper_") or k == TOL_KEY}


@pytest.fixture(scope="module")
def responses():
    cache = {}

    def get(variant, reading):
        key = (variant, reading)
        if key not in cache:
            cache[key] = _simulate(variant, reading)
        return cache[key]

    return get


@pytest.mark.parametrize("metric,variant,reading", CASES, ids=[f"{m}-{v}-{r}" for m, v, r in CASES])
def test_reproduced_number_of_table3_gains_holds(responses, metric, variant, reading):
    target = REGRESSION[f"paper_{metric}_{variant}_{reading}"]
    got = responses(variant, reading).metrics[metric]
    assert got is not None, f"{variant}, {reading}: response diverged"
    tol = REGRESSION[TOL_KEY] * abs(target)
    assert abs(got - target) <= tol, f"{metric} {variant} {reading}: {got!r} moved from {target!r} (tol {tol:.2e})"


def test_overshoot_limit_is_the_papers_and_table3_meets_it(responses):
    limit = MODEL.published["overshoot_limit_pct"]
    assert MODEL.ga["overshoot_limit_pct"] == limit == 20.0
    for variant, reading in itertools.product(VARIANTS, READINGS):
        m = responses(variant, reading).metrics
        assert m["stable"] and m["overshoot_pct"] < limit, (variant, reading)


def test_series_with_table3_gains_is_unstable_in_every_reading(responses):
    for reading in READINGS:
        m = responses("series", reading).metrics
        assert not m["stable"], reading


def test_no_reading_reproduces_the_papers_itae(responses):
    """The finding of the ledger, held fixed: a change that brings some reading within 1 % of 0.0897
    must be looked at (and the ledger and report regenerated), not slip through."""
    paper = MODEL.published["itae"]
    for variant, reading in itertools.product(VARIANTS, READINGS):
        itae = responses(variant, reading).metrics["itae"]
        assert abs(itae / paper - 1) > 0.01, (variant, reading, itae)


def regenerate(path=REGRESSION_FILE) -> None:
    """Rewrite the values of ``path`` from the current engine, keeping its header, tolerance and sources."""
    text = path.read_text()
    head, _ = text.split("[regression]\n", 1)
    table = tomllib.loads(text)["regression"]
    lines = [next(line for line in text.splitlines() if line.startswith(f"{TOL_KEY} ="))]  # a setting, kept verbatim
    for m, v, r in CASES:
        key = f"paper_{m}_{v}_{r}"
        value = _simulate(v, r).metrics[m]
        bm, play = r.split("_")
        where = "no backlash" if r == "none_rigid" else f"{bm}, 1 deg {'total play' if play == 'total' else 'half-play'}"
        source = table.get(key, {}).get(
            "source", f"reproduced: Table 3 gains, {v}, {where}, 5 s (exact engine, h = 1 ms); not the paper's number")
        lines.append(f"{key} = {{ value = {value!r}, unit = \"{METRIC_UNITS[m]}\", source = \"{source}\" }}")
    path.write_text(head + "[regression]\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    regenerate()
    print(f"rewrote {REGRESSION_FILE}")

"""The model file loader: the paper's values, and every kind of bad file rejected in one line."""

import math
import re
from pathlib import Path

import pytest

import study
from study.model_spec import PAPER_MODEL

PAPER = PAPER_MODEL.read_text()


def test_paper_model_holds_table_1_and_table_3(model):
    p = model.plant
    assert (p.Jm, p.Jl, p.bm, p.bl, p.k, p.b, p.Td, p.Tc) == (0.4, 5.6, 0.1, 1.0, 3300.0, 1.0, 0.006, 0.004)
    assert model.published_gains == (48.1875, 96.7149, 5.9591, 0.5060)
    assert model.published["itae"] == 0.0897 and model.published["overshoot_pct"] == 8.5
    assert model.backlash_deg == 1.0 and model.backlash_model == "physical"
    assert all("Table 1" in model.sources[f"plant.{k}"] for k in ("Jm", "Jl", "bm", "bl", "k", "b", "Td", "Tc"))


def write(tmp_path, text):
    f = tmp_path / "drive.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    "change,pattern",
    [
        (("Jm = { value = 0.4,", "Jm = { value = -0.4,"), r"\[plant\] Jm must be > 0"),
        (("Tc = { value = 0.004,", "Tc = { value = 0.0,"), r"\[plant\] Tc must be > 0"),
        (("k = { value = 3300.0,", "k = { value = nan,"), r"\[plant\] k must be finite"),
        (("Jl = { value = 5.6,", "Jl = { value = \"heavy\","), r"\[plant\] Jl must be a number"),
        (('unit = "kg*m^2", source = "Table 1, motor', 'unit = "g*cm^2", source = "Table 1, motor'), r"expected \"kg\*m\^2\""),
        (("[plant]\n", "[plant]\nfriction = { value = 1.0, unit = \"N*m\" }\n"), r"unknown key\(s\) \['friction'\]"),
        (("[scenario]", "[scenaro]"), r"unknown section\(s\) \['scenaro'\]"),
        (("Td = { value = 0.006, unit = \"s\", source = \"Table 1, actuator transport delay (6 ms)\" }\n", ""), r"missing \['Td'\]"),
        (("[plant]\n", "[plant\n"), r"not valid TOML"),
        # found by a new user's audit: these ended in an internal error, or were read as something else
        (('[meta]\nname = "paper"\ntitle = "Motion Control of Mechanical Systems with Backlash"\n'
          'citation = "shared/paper/000_3db976d48acecc55.txt"\n', "meta = 5\n"), r"\[meta\] must be a table"),
        (('name = "paper"', 'nmae = "paper"'), r"\[meta\] has unknown key\(s\) \['nmae'\]"),
        (('name = "paper"', 'name = 5'), r"\[meta\] name must be a string"),
        (("lower = { value = [0.01, 0.01, 0.01, 0.001],", "lower = { value = 0.5,"), r"\[ga\] lower must be a list"),
        (("population = { value = 40,", "population = { value = 2.5,"), r"\[ga\] population must be a whole number"),
        (("max_switches_per_step = { value = 16,", "max_switches_per_step = { value = 2.5,"),
         r"\[numerics\] max_switches_per_step must be a whole number"),
    ],
)
def test_bad_model_files_are_rejected_naming_file_and_key(tmp_path, change, pattern):
    f = write(tmp_path, PAPER.replace(*change, 1))
    with pytest.raises(study.StudyError, match=pattern) as exc:
        study.load_model(f)
    msg = str(exc.value)
    assert "\n" not in msg and str(f) in msg


def test_missing_file_message():
    with pytest.raises(study.StudyError, match="cannot read model file"):
        study.load_model(Path("/nonexistent/drive.toml"))


def test_a_users_drive_is_another_file(tmp_path):
    f = write(tmp_path, re.sub(r"Jl = \{ value = 5.6", "Jl = { value = 2.0", PAPER))
    m = study.load_model(f)
    assert m.plant.Jl == 2.0 and m.sha256 != study.load_model().sha256
    r1 = study.simulate(m, "pi", backlash_model="none").metrics["itae"]
    r0 = study.simulate(None, "pi", backlash_model="none").metrics["itae"]
    # the same content under another name simulates bit for bit like the default: only the content matters
    same = tmp_path / "same.toml"
    same.write_text(PAPER)
    assert math.isclose(study.simulate(study.load_model(same), "pi", backlash_model="none").metrics["itae"], r0, rel_tol=0)
    # a lighter load answers faster: ITAE drops (measured 0.0227 vs 0.0718), by far more than the engine's ~1e-7 error
    assert r1 < 0.9 * r0


def test_the_pi_loop_has_a_step_of_its_own(tmp_path, model):
    """h_pi (Td/4) for pi, whose delayed signal is smoother; h (Td/6) for the others; h where h_pi is unset."""
    from study.model_spec import with_plant
    assert model.numerics.step("pi") == 0.0015 and model.numerics.step("parallel") == 0.001
    m = with_plant(model, Td=0.0045)  # both steps become the largest Td / n not above the model's
    assert m.numerics.step("pi") == pytest.approx(0.0045 / 3) and m.numerics.h == pytest.approx(0.0045 / 5)
    f = write(tmp_path, re.sub(r"h_pi = \{[^\n]*\n", "", PAPER))
    assert study.load_model(f).numerics.step("pi") == 0.001
    f = write(tmp_path, PAPER.replace("h_pi = { value = 0.0015,", "h_pi = { value = -0.0015,", 1))
    with pytest.raises(study.StudyError, match=r"\[numerics\] h_pi must be > 0"):
        study.load_model(f)


def test_a_plants_dict_is_its_fields_in_order():
    # PlantParams.as_dict walks PLANT_KEYS, not dataclasses.fields: the two must name the same fields, in order
    import dataclasses

    from study.model_spec import PLANT_KEYS, PlantParams

    plant = study.load_model().plant
    assert tuple(f.name for f in dataclasses.fields(PlantParams)) == tuple(PLANT_KEYS)
    assert plant.as_dict() == dataclasses.asdict(plant)


def test_a_scenario_from_the_model_is_validated_whatever_was_built_before(model):
    # Scenario.from_model caches its scenarios (simulate() builds one a call): a value refused must stay refused
    # after an equal-comparing one was taken (True == 1), and a value that cannot be hashed is still checked
    sc = study.Scenario.from_model(model, variant="pi", horizon=1)
    assert sc.horizon == 1.0 and isinstance(sc.horizon, float)
    assert study.Scenario.from_model(model, variant="pi", horizon=1.0) == sc
    for bad, pattern in ((True, "must be a number"), ([1], "must be a number"), (-1, "must be > 0")):
        with pytest.raises(study.StudyError, match=pattern):
            study.Scenario.from_model(model, variant="pi", horizon=bad)
    with pytest.raises(study.StudyError, match="unknown scenario setting"):
        study.Scenario.from_model(model, variant="pi", horizn=1.0)

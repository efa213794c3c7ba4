"""The command line of the questions after the paper (SPEC section 9): limit-cycle, robustness, margins, load step.

Each command's JSON is checked for SPEC's keys and against the Python function it prints.
"""

import json

import numpy as np
import pytest

import study
from study import frequency, linear
from study.cli import main
from study.metrics import LOAD_METRIC_KEYS

MODEL = study.load_model()
SECTION7 = {"itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error",
            "peak_time_s", "stable", "settled"}
RINGING = "57.8,96.7149,5.9591,0.5060"  # kp x 1.2: a limit cycle at about 166 rad/s (tests/test_limit_cycle.py)


def run_json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_simulate_load_step_json(capsys):
    d = run_json(capsys, "simulate", "--load-step", "2", "--load-step-time", "2.5", "--json")
    assert d["load_step_nm"] == 2.0 and d["load_step_time_s"] == 2.5
    sc = study.Scenario.from_model(MODEL, load_step_nm=2.0, load_step_time_s=2.5)
    ref = study.simulate(MODEL, scenario=sc, trajectory=False).metrics
    for k in LOAD_METRIC_KEYS + ("itae",):
        assert d[k] == ref[k], k
    off = run_json(capsys, "simulate", "--json")
    assert not set(LOAD_METRIC_KEYS) & set(off) and "load_step_nm" not in off


def test_limit_cycle_json_shape_and_values(capsys):
    d = run_json(capsys, "limit-cycle", "--gains", RINGING, "--json")
    assert {"predicted", "simulated", "variant", "backlash_model", "backlash_deg", "horizon_s", "gains"} <= set(d)
    assert d["gains"] == dict(zip(("kp", "ki", "kp1", "kd1"), map(float, RINGING.split(","))))
    assert d["simulated"]["diverged"] is False and d["horizon_s"] == 30.0
    assert all(set(c) == {"frequency_rad_s", "amplitude_rad", "stable"} for c in d["predicted"])
    assert set(d["simulated"]) == {"sustained", "frequency_rad_s", "amplitude_rad", "window_s", "diverged"}
    sim = d["simulated"]
    assert sim["sustained"] and sim["window_s"] == [20.0, 30.0]
    stable = [c for c in d["predicted"] if c["stable"]]
    assert len(stable) == 1
    assert stable[0]["frequency_rad_s"] == pytest.approx(sim["frequency_rad_s"], rel=5e-3)
    assert stable[0]["amplitude_rad"] == pytest.approx(sim["amplitude_rad"], rel=3e-2)


def test_limit_cycle_of_a_diverging_loop_says_so(capsys):
    # the series loop with Table 3's gains diverges in about 0.02 s: it used to read as "no sustained oscillation"
    assert main(["limit-cycle", "--variant", "series", "--horizon", "1", "--window", "0.5"]) == 0
    assert "simulated: diverged (|wm| or |wl| beyond the divergence bound)" in capsys.readouterr().out
    d = run_json(capsys, "limit-cycle", "--variant", "series", "--horizon", "1", "--window", "0.5", "--json")
    assert d["simulated"]["diverged"] is True and d["simulated"]["sustained"] is False


def test_limit_cycle_help_gives_its_own_horizon(capsys):
    with pytest.raises(SystemExit):
        main(["limit-cycle", "--help"])
    assert "default 30: the window is its last 10 s" in " ".join(capsys.readouterr().out.split())


def test_limit_cycle_none_for_table3(capsys):
    d = run_json(capsys, "limit-cycle", "--json", "--horizon", "20", "--window", "5")
    assert d["predicted"] == [] and d["simulated"]["sustained"] is False
    assert d["simulated"]["window_s"] == [15.0, 20.0]


def test_robustness_sweep_json(capsys):
    d = run_json(capsys, "robustness", "--sweep", "backlash-deg=0:2:1", "--json")
    assert d["sweep"] == "backlash-deg"
    assert [r["backlash_deg"] for r in d["rows"]] == [0.0, 1.0, 2.0]
    assert all(SECTION7 <= set(r) for r in d["rows"])
    one = study.simulate(MODEL, trajectory=False).metrics
    assert d["rows"][1]["itae"] == one["itae"]
    assert d["overshoot_limit_backlash_deg"] == {"table3": None}  # Table 3 keeps the 20 % limit up to 2 deg


def test_robustness_monte_carlo_json_is_seeded(capsys, tmp_path):
    a = run_json(capsys, "robustness", "--monte-carlo", "6", "--spread", "0.1", "--seed", "4", "--json")
    b = run_json(capsys, "robustness", "--monte-carlo", "6", "--spread", "0.1", "--seed", "4", "--json",
                 "--plot", str(tmp_path / "mc.svg"))
    assert a == b and len(a["rows"]) == 6 and a["monte_carlo"] == {"n": 6, "spread": 0.1, "seed": 4}
    assert (tmp_path / "mc.svg").read_bytes().lstrip().startswith(b"<?xml")
    k = np.array([r["k"] for r in a["rows"]])
    assert np.all(np.abs(k / MODEL.plant.k - 1) <= 0.1)


def test_margins_json_exact_and_pade_agree(capsys):
    d = run_json(capsys, "margins", "--variant", "parallel", "--json")
    exact, pade = d["exact_delay"], d[f"pade_{linear.PADE_ORDER}"]
    assert exact == pytest.approx(frequency.margins(MODEL.plant, "parallel", MODEL.published_gains))
    assert exact["phase_margin_deg"] == pytest.approx(pade["phase_margin_deg"], abs=1e-4)
    assert exact["gain_margin_db"] == pytest.approx(pade["gain_margin_db"], abs=1e-5)


def test_text_outputs(capsys):
    assert main(["limit-cycle", "--gains", RINGING]) == 0
    out = capsys.readouterr().out
    assert "predicted: 166" in out and "simulated: sustained" in out
    assert main(["robustness", "--monte-carlo", "3"]) == 0
    assert "plants," in capsys.readouterr().out
    assert main(["margins"]) == 0
    assert "phase_margin_deg" in capsys.readouterr().out


def test_pareto_json_front_is_non_dominated_and_seeded(capsys, tmp_path):
    argv = ["pareto", "--population", "10", "--generations", "4", "--seed", "2", "--json"]
    a = run_json(capsys, *argv)
    b = run_json(capsys, *argv, "--plot", str(tmp_path / "front.png"))
    assert a == b and (tmp_path / "front.png").stat().st_size > 1000
    front = a["front"]
    assert front and a["n_evaluated"] <= 10 * 5 and a["n_feasible"] >= len(front)
    pts = [(r["itae"], r["overshoot_pct"]) for r in front]
    for i, (ei, oi) in enumerate(pts):
        assert not any(ej <= ei and oj <= oi and (ej < ei or oj < oi) for j, (ej, oj) in enumerate(pts) if j != i)
    placed = a["placed"][0]
    assert placed["name"] == "table3"
    assert placed["itae"] == study.simulate(MODEL, trajectory=False).metrics["itae"]


def test_margins_plot_is_an_svg(capsys, tmp_path):
    assert main(["margins", "--variant", "feedback", "--plot", str(tmp_path / "bode.svg")]) == 0
    assert (tmp_path / "bode.svg").read_bytes().lstrip().startswith(b"<?xml")


def test_margins_of_an_unstable_loop_give_no_delay_margin(capsys):
    # the series loop with Table 3's gains is unstable (GM -3.9 dB): its "delay margin" of 0.111 s read as safe
    d = run_json(capsys, "margins", "--variant", "series", "--json")
    assert d["stable"] is False and d["exact_delay"]["gain_margin_db"] < 0
    assert d["exact_delay"]["delay_margin_s"] is None and d["pade_5"]["delay_margin_s"] is None
    assert main(["margins", "--variant", "series"]) == 0
    assert "the closed contact loop is unstable" in capsys.readouterr().out
    d = run_json(capsys, "margins", "--json")
    assert d["stable"] is True and d["exact_delay"]["delay_margin_s"] > 0

"""The command line: SPEC JSON, files, and one-line errors with exit status 2."""

import json

import pandas as pd
import pytest

from study.cli import main

SPEC_KEYS = {
    "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error",
    "peak_time_s", "stable", "settled", "variant", "backlash_model", "backlash_deg", "horizon_s", "r0", "gains",
}


@pytest.mark.parametrize("variant", ["pi", "parallel", "feedback", "series"])
@pytest.mark.parametrize("bm", ["none", "deadzone", "physical"])
def test_simulate_json_has_spec_keys(capsys, variant, bm):
    rc = main(["simulate", "--variant", variant, "--gains", "48.1875,96.7149,5.9591,0.5060",
               "--backlash-model", bm, "--backlash-deg", "1", "--horizon", "5", "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert SPEC_KEYS <= set(d)
    assert set(d["gains"]) == {"kp", "ki", "kp1", "kd1"}
    assert d["variant"] == variant and d["backlash_model"] == bm and d["horizon_s"] == 5.0
    if d["diverged"]:  # SPEC: metrics null, the time of divergence reported, not stable
        assert d["itae"] is None and d["t_diverged_s"] > 0 and not d["stable"]
    else:
        assert d["itae"] > 0 and d["t_diverged_s"] is None


def test_python_m_study_is_the_same_program(cli):
    out = cli("simulate", "--json", "--horizon", "1", check=True)
    assert json.loads(out.stdout)["horizon_s"] == 1.0


def test_csv_and_plot(tmp_path, capsys):
    csv, png = tmp_path / "r.csv", tmp_path / "r.png"
    assert main(["simulate", "--csv", str(csv), "--plot", str(png)]) == 0
    df = pd.read_csv(csv)
    assert {"t", "wm", "wl", "Ts", "Tm", "u", "mode"} <= set(df.columns)
    assert df["t"].is_monotonic_increasing and df["t"].iloc[-1] == pytest.approx(5.0)
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert [p.name for p in tmp_path.iterdir()] and not list(tmp_path.glob(".*tmp"))


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["simulate", "--variant", "cascade"], "unknown variant 'cascade'"),
        (["simulate", "--gains", "1,2,3"], "--gains needs 4"),
        (["simulate", "--gains", "1,-2,3,4"], "gains must be >= 0"),
        (["simulate", "--gains", "1,nan,3,4"], "gains must be finite"),
        (["simulate", "--backlash-model", "hysteresis"], "unknown backlash model"),
        (["simulate", "--horizon", "-1"], "horizon must be > 0"),
        (["simulate", "--backlash-deg", "inf"], "backlash_deg must be finite"),
        (["simulate", "--model", "/nonexistent.toml"], "cannot read model file"),
        (["simulate", "--horizon", "abc"], "invalid float value"),
        (["simulate", "--csv", "/nonexistent/dir/r.csv"], "does not exist"),
        (["tune", "--population", "1"], "population must be at least 2"),
        (["tune", "--mutation-rate", "1.5"], "mutation rate must be in [0, 1]"),
        (["tune", "--optimizer", "simplex"], "unknown optimiser 'simplex'"),
        (["tune", "--ga", "darwin"], "unknown GA reading 'darwin'"),
        (["campaign", "--out", "/tmp/x", "--seeds", "5-1"], "reversed"),
        (["campaign", "--out", "/tmp/x", "--variants", "pid"], "unknown variant"),
        (["tune", "--upper", "1,2,3"], "bounds must be 4 finite numbers"),
        (["tune", "--lower", "5,5,5,5", "--upper", "1,1,1,1"], "bounds reversed"),
        (["simulate", "--gains", "48.1875,,96.7,5.9,0.5"], "empty field"),
        (["simulate", "--gains", "-1,2,3,4"], "needs '='"),
        (["simulate", "--plot", "/tmp/p.jpeg"], "use .png, .svg or .pdf"),
        (["simulate", "--horizon", "1e6"], "above the limit"),
        (["tune", "--seed=-1"], "--seed must be >= 0"),
        (["campaign", "--out", "", "--seeds", "0"], "--out is empty"),
        (["campaign", "--out", "/tmp/x", "--seeds", "0-1000000000"], "more than 100000 runs"),
        (["campaign", "--out", "/tmp/x", "--horizon", "-5"], "horizon must be > 0"),
    ],
)
def test_bad_input_exits_2_with_one_line(cli, argv, needle):
    out = cli(*argv)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr


def test_plot_format_follows_the_extension(tmp_path):
    svg, pdf = tmp_path / "r.svg", tmp_path / "r.pdf"
    assert main(["simulate", "--plot", str(svg), "--horizon", "1"]) == 0
    assert main(["simulate", "--plot", str(pdf), "--horizon", "1"]) == 0
    assert svg.read_bytes().lstrip().startswith(b"<?xml") and pdf.read_bytes()[:4] == b"%PDF"


def test_out_that_is_a_file_is_refused_and_kept(tmp_path, cli):
    f = tmp_path / "results"
    f.write_text("precious")
    out = cli("campaign", "--out", str(f), "--seeds", "0")
    assert out.returncode == 2 and "is a file" in out.stderr and f.read_text() == "precious"


def test_diverged_text_output_says_when(capsys):
    assert main(["simulate", "--gains", "1000,2000,1,1"]) == 0
    assert "diverged at t = " in capsys.readouterr().out

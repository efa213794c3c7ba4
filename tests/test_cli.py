"""The command line: SPEC JSON, files, and one-line errors (exit 2 bad input, 1 a failure of the tool)."""

import errno
import json
import os
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest

import study
import study.cli
from study.atomic import atomic_write
from study.cli import main
from study.errors import DEBUG_ENV, StudyError, ToolError
from study.report.__main__ import main as report_main

SPEC_KEYS = {
    "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error",
    "peak_time_s", "stable", "settled", "variant", "backlash_model", "backlash_deg", "horizon_s", "r0", "gains",
}
PAPER_TOML = study.load_model().path
DIVERGING = (1000.0, 2000.0, 1.0, 1.0)  # diverges under the paper's plant (see test_diverged_text_output_says_when)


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


def test_t_diverged_is_none_for_one_gain_set_and_nan_in_a_batch_at_the_same_value(model):
    """SPEC's nulls: None in the metrics dict (null in the JSON), NaN in evaluate's DataFrame; same time."""
    one = study.simulate(model, gains=DIVERGING, trajectory=False).metrics
    fine = study.simulate(model, trajectory=False).metrics
    batch = study.evaluate(model, gains=np.array([DIVERGING, model.published_gains]))
    assert one["diverged"] and one["t_diverged_s"] > 0 and fine["t_diverged_s"] is None
    assert batch["t_diverged_s"].dtype == float
    assert batch["t_diverged_s"].iloc[0] == one["t_diverged_s"] and np.isnan(batch["t_diverged_s"].iloc[1])
    assert one["itae"] is None and np.isnan(batch["itae"].iloc[0])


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


# ------------------------------------------------------------------------------------------ bad input
# Placeholders, filled per test in a fresh folder: {tmp} the folder, {file} a regular file in it ("precious"),
# {dir} a sub-folder, {neg_jm} / {bad_toml} / {big_r0} broken copies of the paper's model file.

BAD_INPUT = [
    # simulate
    (["simulate", "--variant", "cascade"], "unknown variant 'cascade'"),
    (["simulate", "--gains", "1,2,3"], "--gains needs 4"),
    (["simulate", "--gains", "1,-2,3,4"], "gains must be >= 0"),
    (["simulate", "--gains", "1,nan,3,4"], "gains must be finite"),
    (["simulate", "--gains", "a,b,c,d"], "--gains must be numbers"),
    (["simulate", "--gains", "1e308,1,1,1"], "gains must be at most 1e+12"),
    (["simulate", "--variant", "parallel", "--gains", "1,1,1,1e308"], "gains must be at most 1e+12"),
    (["simulate", "--gains", "48.1875,,96.7,5.9,0.5"], "empty field"),
    (["simulate", "--gains", "-1,2,3,4"], "needs '='"),
    (["simulate", "--backlash-model", "hysteresis"], "unknown backlash model"),
    (["simulate", "--backlash-deg", "inf"], "backlash_deg must be finite"),
    (["simulate", "--backlash-deg", "-1"], "backlash_deg must be >= 0"),
    (["simulate", "--play", "quarter"], "invalid choice: 'quarter'"),
    (["simulate", "--horizon", "-1"], "horizon must be > 0"),
    (["simulate", "--horizon", "abc"], "invalid float value"),
    (["simulate", "--horizon", "1e6"], "above the limit"),
    (["simulate", "--r0", "1e300"], "outside the accepted range 1e-06 to 1e+06 rad/s"),
    (["simulate", "--r0", "1e-9"], "outside the accepted range"),
    (["simulate", "--r0", "0"], "r0 must be > 0"),
    (["simulate", "--engine", "rk4"], "invalid choice: 'rk4'"),
    (["simulate", "--frobnicate"], "unrecognized arguments"),
    (["simulate", "--model", "/nonexistent.toml"], "cannot read model file"),
    (["simulate", "--model", "{neg_jm}"], "must be > 0"),
    (["simulate", "--model", "{bad_toml}"], "is not valid TOML"),
    (["simulate", "--model", "{big_r0}"], "r0 = 1e+300 rad/s is outside the accepted range"),
    (["simulate", "--csv", "/nonexistent/dir/r.csv"], "does not exist"),
    (["simulate", "--csv", "{file}/r.csv"], "precious.txt is a file, not a folder"),
    (["simulate", "--csv", "{dir}"], "it is a folder"),
    (["simulate", "--csv", ""], "--csv is empty"),
    (["simulate", "--plot", "{tmp}/p.jpeg"], "use .png, .svg or .pdf"),
    (["simulate", "--plot", "{file}/p.png"], "precious.txt is a file, not a folder"),
    (["simulate", "--load-step", "2", "--load-step-time", "2.5004"], "not a multiple of the exact engine's step"),
    (["simulate", "--load-step", "2", "--load-step-time", "9"], "not inside the horizon"),
    (["simulate", "--load-step", "nan"], "load step must be finite"),
    (["simulate", "--load-step", "2", "--engine", "casadi"], "does not model a load step"),
    # the analyses of issue 9
    (["robustness"], "give exactly one of --sweep"),
    (["robustness", "--sweep", "k=1:2:1", "--monte-carlo", "5"], "give exactly one of --sweep"),
    (["robustness", "--sweep", "foo=1:2:1"], "unknown sweep parameter 'foo'"),
    (["robustness", "--sweep", "k=2:1:1"], "is below START"),
    (["robustness", "--sweep", "backlash-deg=0:8"], "START:STOP:STEP"),
    (["robustness", "--monte-carlo", "0"], "samples"),
    (["robustness", "--monte-carlo", "5", "--spread", "1.5"], "spread"),
    (["robustness", "--sweep", "k=1000:2000:1000", "--spread", "0.1"], "--spread belongs to --monte-carlo"),
    (["robustness", "--monte-carlo", "5", "--seed=-2"], "--seed must be >= 0"),
    (["robustness", "--sweep", "k=1000:2000:1000", "--limit-cycles"], "--limit-cycles belongs to --monte-carlo"),
    (["robustness", "--sweep", "k=1000:2000:1000", "--plot", "{tmp}/p.gif"], "use .png, .svg or .pdf"),
    (["limit-cycle", "--window", "40"], "window"),
    (["limit-cycle", "--variant", "cascade"], "unknown variant 'cascade'"),
    (["limit-cycle", "--plot", "{file}/p.png"], "precious.txt is a file, not a folder"),
    (["margins", "--gains", "1,2,3"], "--gains needs 4"),
    # found by the seventeenth session's new-user audit: options that were taken and then ignored, wrong advice
    (["margins", "--horizon", "3"], "--horizon: the margins are the linear contact loop's"),
    (["margins", "--backlash-deg", "2", "--r0", "2"], "--r0, --backlash-deg: the margins are"),
    (["pareto", "--mutation-rate", "0.9"], "unrecognized arguments: --mutation-rate"),
    (["tune", "--optimizer", "de", "--ga", "matlab"], "--ga belong to the GA; --optimizer de does not use them"),
    (["tune", "--optimizer", "nelder-mead", "--mutation-rate", "0.3"], "--mutation-rate belong to the GA"),
    (["campaign", "--optimizer", "de", "--selection-rate", "0.3", "--out", "{tmp}/c"], "--selection-rate belong"),
    (["robustness", "--sweep", "k=1000:2000:1000", "--workers", "2"], "--workers belongs to --monte-carlo"),
    (["simulate", "--load-step-time", "1"], "--load-step-time needs --load-step NM"),
    (["simulate", "--csv", "{tmp}/a.png", "--plot", "{tmp}/a.png"], "--csv and --plot name the same file"),
    (["simulate", "--model", ""], "the model file's name is empty"),
    (["limit-cycle", "--horizon", "20000"], "above the limit of 5e+06 points; shorten --horizon"),
    (["margins", "--plot", "{tmp}/b.bmp"], "use .png, .svg or .pdf"),
    # the eighteenth session: a sweep of the backlash size the rigid gear does not use
    (["robustness", "--backlash-model", "none", "--sweep", "backlash-deg=0:2:1"], "gives one result for every size"),
    (["pareto", "--against", "cost"], "invalid choice: 'cost'"),
    (["pareto", "--seed=-1"], "--seed must be >= 0"),
    (["pareto", "--population", "1"], "population must be at least 2"),
    # tune
    (["tune", "--population", "1"], "population must be at least 2"),
    (["tune", "--generations", "-1"], "generations must be >= 0"),
    (["tune", "--population", "100000000", "--generations", "0"], "must be at most 100000 each"),
    (["tune", "--mutation-rate", "1.5"], "mutation rate must be in [0, 1]"),
    (["tune", "--selection-rate", "1.5"], "selection rate must be in (0, 1)"),
    (["tune", "--optimizer", "simplex"], "unknown optimiser 'simplex'"),
    (["tune", "--ga", "darwin"], "unknown GA reading 'darwin'"),
    (["tune", "--upper", "1,2,3"], "bounds must be 4 finite numbers"),
    (["tune", "--upper", "1,1,1,1e13"], "bounds must be at most 1e+12"),
    (["tune", "--lower", "5,5,5,5", "--upper", "1,1,1,1"], "bounds reversed"),
    (["tune", "--seed=-1"], "--seed must be >= 0"),
    (["tune", "--seed", "1.5"], "invalid int value"),
    (["tune", "--budget", "50"], "--budget limits the baseline optimisers"),
    (["tune", "--optimizer", "de", "--budget", "0"], "--budget must be >= 1"),
    (["tune", "--r0", "1e300"], "outside the accepted range"),
    (["tune", "--history", "{file}/h.csv"], "precious.txt is a file, not a folder"),
    # campaign
    (["campaign", "--seeds", "0"], "the following arguments are required: --out"),
    (["campaign", "--out", "{tmp}/c", "--seeds", "5-1"], "reversed"),
    (["campaign", "--out", "{tmp}/c", "--seeds", "x"], "--seeds must be integers"),
    (["campaign", "--out", "{tmp}/c", "--seeds=-1"], "--seeds must be integers"),
    (["campaign", "--out", "{tmp}/c", "--seeds", "0-1000000000"], "more than 100000 runs"),
    (["campaign", "--out", "{tmp}/c", "--variants", "pid"], "unknown variant"),
    (["campaign", "--out", "{tmp}/c", "--play", "quarter"], "unknown play"),
    (["campaign", "--out", "{tmp}/c", "--backlash-deg", "one"], "--backlash-deg must be numbers"),
    (["campaign", "--out", "{tmp}/c", "--horizon", "-5"], "horizon must be > 0"),
    (["campaign", "--out", "{tmp}/c", "--r0", "1e9"], "outside the accepted range"),
    (["campaign", "--out", "{tmp}/c", "--workers", "0"], "--workers must be >= 1"),
    (["campaign", "--out", "{tmp}/c", "--workers", "1000"], "--workers 1000 is more than 4 per CPU"),
    (["robustness", "--monte-carlo", "20", "--workers", "1000"], "--workers 1000 is more than 4 per CPU"),
    (["campaign", "--out", "{tmp}/c", "--budget", "5"], "--budget limits the baseline optimisers"),
    (["campaign", "--out", "{tmp}/c", "--mutation-rate", "2"], "mutation rate must be in [0, 1]"),
    (["campaign", "--out", "{tmp}/c", "--selection-rate", "0"], "selection rate must be in (0, 1)"),
    (["campaign", "--out", "{tmp}/c", "--scheduler", "foo://bar"], "is not a Dask address"),
    (["campaign", "--out", "", "--seeds", "0"], "--out is empty"),
    (["campaign", "--out", "{file}", "--seeds", "0"], "is a file, not a folder"),
    (["campaign", "--out", "{file}/c", "--seeds", "0"], "precious.txt is a file, not a folder"),
    # python -m study.report
    (["report"], "the following arguments are required: stage"),
    (["report", "bogus"], "invalid choice: 'bogus'"),
    (["report", "tables", "--out", "{tmp}/t"], "the following arguments are required: --results"),
    (["report", "tables", "--results", "{tmp}/none", "--out", "{tmp}/t"], "missing input"),
    (["report", "figures", "--results", "{tmp}/none", "--tables", "{tmp}/none", "--out", "{file}/f"],
     "precious.txt is a file, not a folder"),
    (["report", "paper-gains", "--model", "/nonexistent.toml", "--out", "{tmp}/o"], "cannot read model file"),
    (["report", "document", "--results", "x", "--tables", "x", "--figures", "x", "--out", ""], "--out is empty"),
]


@pytest.fixture
def places(tmp_path):
    """The placeholders of :data:`BAD_INPUT`, made in a fresh folder."""
    (tmp_path / "precious.txt").write_text("precious")
    (tmp_path / "folder").mkdir()
    paper = open(PAPER_TOML).read()
    broken = {"neg_jm": paper.replace("Jm = { value = 0.4,", "Jm = { value = -0.4,"),
              "bad_toml": paper.replace("[plant]", "[plant", 1),
              "big_r0": paper.replace("r0 = { value = 1.0,", "r0 = { value = 1e300,")}
    out = {"tmp": str(tmp_path), "file": str(tmp_path / "precious.txt"), "dir": str(tmp_path / "folder")}
    for name, text in broken.items():
        assert text != paper, f"the {name} edit did not apply"
        (tmp_path / f"{name}.toml").write_text(text)
        out[name] = str(tmp_path / f"{name}.toml")
    return out


def _listing(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_size) for p in folder.rglob("*"))


def _shown_warnings(record):
    """The warnings a user would see (Python hides deprecation warnings outside __main__)."""
    return [w for w in record if not issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning))]


@pytest.mark.parametrize("argv,needle", BAD_INPUT, ids=[" ".join(a)[:60] for a, _ in BAD_INPUT])
def test_bad_input_exits_2_with_one_line(argv, needle, places, tmp_path, capfd):
    argv = [a.format(**places) for a in argv]
    before = _listing(tmp_path)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        rc = report_main(argv[1:]) if argv[0] == "report" else main(argv)
    out = capfd.readouterr()  # file descriptors 1 and 2: also what C code would print
    lines = out.err.strip().splitlines()
    assert rc == 2, out.err
    assert len(lines) == 1 and needle in lines[0], out.err
    assert "Traceback" not in out.err and not _shown_warnings(record)
    assert _listing(tmp_path) == before  # nothing partial left on disk
    assert (tmp_path / "precious.txt").read_text() == "precious"


def _case(command, needle):
    return next(c for c in BAD_INPUT if c[0][0] == command and needle in c[1])


# a sample of the table, one per command, as separate processes (imports, warnings and all)
REAL_PROCESS = [_case("simulate", "at most 1e+12"), _case("simulate", "outside the accepted range 1e-06"),
                _case("tune", "--budget limits"), _case("campaign", "precious.txt"), _case("report", "missing input")]


@pytest.mark.parametrize("argv,needle", REAL_PROCESS, ids=[" ".join(a)[:60] for a, _ in REAL_PROCESS])
def test_bad_input_in_a_real_process(argv, needle, places, cli):
    argv = [a.format(**places) for a in argv]
    out = (subprocess.run([sys.executable, "-m", "study.report", *argv[1:]], capture_output=True, text=True)
           if argv[0] == "report" else cli(*argv))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr, out.stderr


def test_the_table_covers_every_command():
    commands = [a[0] for a, _ in BAD_INPUT]
    assert len(BAD_INPUT) >= 40 and {"simulate", "tune", "campaign", "report"} <= set(commands)


# ------------------------------------------------------------------------------------------ tool failures


@pytest.mark.parametrize("exc,needle", [
    (ToolError("the integrator failed at t = 1.2 s"), "failed: the integrator failed at t = 1.2 s"),
    (ZeroDivisionError("float division by zero"), "internal error: ZeroDivisionError: float division by zero"),
    (RuntimeError("two\nlines"), "internal error: RuntimeError: two; lines"),
    (MemoryError(), "out of memory"),
])
def test_a_failure_of_the_tool_exits_1_with_one_line_and_a_hint(exc, needle, monkeypatch, capfd):
    def broken(args):
        raise exc

    monkeypatch.delenv(DEBUG_ENV, raising=False)
    monkeypatch.setattr(study.cli, "cmd_simulate", broken)
    assert main(["simulate"]) == 1
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in lines[0]
    if not isinstance(exc, MemoryError):
        assert f"{DEBUG_ENV}=1" in lines[0]


@pytest.mark.parametrize("how", ["env", "flag"])
def test_debug_shows_the_traceback_then_the_line(how, monkeypatch, capfd):
    def broken(args):
        raise ToolError("a worker died")

    monkeypatch.setattr(study.cli, "cmd_simulate", broken)
    if how == "env":
        monkeypatch.setenv(DEBUG_ENV, "1")
    else:
        monkeypatch.delenv(DEBUG_ENV, raising=False)
    assert main(["simulate", "--debug"] if how == "flag" else ["simulate"]) == 1
    err = capfd.readouterr().err
    assert err.startswith("Traceback") and "in broken" in err
    assert err.strip().splitlines()[-1] == "backlash-study: failed: a worker died"


def test_a_full_disk_is_a_tool_failure_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "r.csv"
    target.write_text("old")

    def write(tmp):
        open(tmp, "w").write("half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(ToolError, match="cannot write .*r.csv: No space left on device"):
        atomic_write(target, write)
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["r.csv"]


@pytest.fixture
def unwritable(tmp_path):
    """A folder nothing can be written into (immutable for root, read-only otherwise), holding a precious file."""
    d = tmp_path / "locked"
    d.mkdir()
    (d / "r.csv").write_text("precious")
    if os.geteuid() == 0:
        if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode != 0:
            pytest.skip("root, and chattr +i is not available here")
        undo = ["chattr", "-i", str(d)]
    else:
        d.chmod(0o555)
        undo = ["chmod", "755", str(d)]
    yield d
    subprocess.run(undo, check=True)


@pytest.mark.parametrize("argv", [
    ["simulate", "--csv", "{d}/r.csv"],
    ["simulate", "--plot", "{d}/r.png"],
    ["tune", "--history", "{d}/r.csv"],
    ["campaign", "--seeds", "0", "--out", "{d}"],
    ["campaign", "--seeds", "0", "--out", "{d}/c"],
])
def test_an_unwritable_folder_is_named_and_nothing_is_damaged(argv, unwritable, capfd):
    argv = [a.format(d=unwritable) for a in argv]
    assert main(argv) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and str(unwritable) in lines[0] and "not writable" in lines[0]
    assert sorted(p.name for p in unwritable.iterdir()) == ["r.csv"]
    assert (unwritable / "r.csv").read_text() == "precious"


def _not_root() -> list:
    """The command prefix that runs a command as a user who is not root: nothing for one, and for root user
    65534 with only the capability to read and search every folder (``setpriv``; this machine's Python lives
    under /root), so that writes are checked as for any user."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("root, and setpriv is not available here")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "--inh-caps=+dac_read_search",
            "--ambient-caps=+dac_read_search", "--"]


@pytest.mark.parametrize("argv", [
    ["simulate", "--csv", "{d}/r.csv"],
    ["tune", "--history", "{d}/r.csv"],
    ["campaign", "--seeds", "0", "--out", "{d}/c"],
])
def test_a_user_who_is_not_root_gets_the_same_error_for_a_read_only_folder(argv, tmp_path):
    # the fixture above makes root's folder immutable; a user's is read-only (mode 555), which root would ignore
    d = tmp_path / "locked"
    d.mkdir()
    (d / "r.csv").write_text("precious")
    d.chmod(0o555)
    cache = tmp_path / "numba"  # the package's compiled-code folders, created at import: writable by that user
    cache.mkdir()
    cache.chmod(0o777)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), HOME=str(tmp_path))
    out = subprocess.run([*_not_root(), sys.executable, "-m", "study.cli", *[a.format(d=d) for a in argv]],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    d.chmod(0o755)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    assert str(d) in lines[0] and "not writable (Permission denied)" in lines[0]
    assert sorted(p.name for p in d.iterdir()) == ["r.csv"] and (d / "r.csv").read_text() == "precious"


# ------------------------------------------------------------------------------------------ other outputs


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
    assert main(["simulate", "--gains", ",".join(map(str, DIVERGING))]) == 0
    assert "diverged at t = " in capsys.readouterr().out


def test_tune_text_output_of_a_best_gain_set_without_metrics_says_so(capsys):
    # every gain set of these bounds is unstable in the series loop: the best one has no ITAE, no overshoot
    args = ["tune", "--variant", "series", "--lower", "40,90,5,0.4", "--upper", "50,100,6,0.6", "--generations", "1",
            "--population", "6", "--horizon", "1"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "ITAE -  overshoot - %  objective 1e+07  (unstable or diverged: the objective is a penalty)" in out
    assert main([*args, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["itae"] is None and d["objective"] == 1e7


def test_casadi_engine_says_nothing_on_stderr(capfd):
    for horizon in ("0.2", "0.3"):  # two integrators built: CasADi's event notice came once per integrator
        assert main(["simulate", "--engine", "casadi", "--horizon", horizon, "--json"]) == 0
    out = capfd.readouterr()
    assert out.err == "" and len(out.out.splitlines()) == 2


def test_the_r0_range_is_accepted_at_both_ends(capsys):
    lo, hi = study.cli.R0_RANGE_RAD_S
    for r0 in (lo, hi):
        assert main(["simulate", "--r0", repr(r0), "--horizon", "1", "--json"]) == 0
        d = json.loads(capsys.readouterr().out)
        assert d["r0"] == r0 and d["itae"] > 0


def test_ga_knobs_reach_the_settings():
    args = study.cli.build_parser().parse_args(
        ["campaign", "--out", "x", "--r0", "2", "--mutation-rate", "0.3", "--selection-rate", "0.4"])
    assert args.r0 == 2.0 and study.cli.ga_overrides(args)["mutation_rate"] == 0.3
    assert study.cli.ga_overrides(args)["selection_rate"] == 0.4


def test_study_error_is_bad_input_and_tool_error_is_not():
    assert issubclass(StudyError, ValueError) and not issubclass(ToolError, StudyError)


def test_a_first_run_says_that_it_compiles_the_engine(capsys, monkeypatch, tmp_path):
    """A fresh clone's first run compiles the kernel for about 1.5 min: one line on stderr says so; stdout stays
    the JSON object; a warm cache says nothing."""
    import study.engine

    args = ["simulate", "--horizon", "0.1", "--json"]
    compiles = []

    def as_on_a_fresh_cache(m):  # the compile itself stubbed: this process has the kernel already
        m.setattr(study.engine, "kernel_is_cached", lambda: False)
        m.setattr(study.engine, "_kernel_loaded", False)
        m.setattr(study.engine, "_compile_in_child", lambda: compiles.append(True))

    with monkeypatch.context() as m:
        as_on_a_fresh_cache(m)
        assert main(args) == 0
        out, err = capsys.readouterr()
    assert compiles == [True]
    assert "compiling the exact engine for its first run" in err and len(err.strip().splitlines()) == 1
    assert json.loads(out)["variant"] == "pi"
    with monkeypatch.context() as m:  # bad input: its error alone, before any compile
        as_on_a_fresh_cache(m)
        assert main(["simulate", "--variant", "cascade"]) == 2
        err = capsys.readouterr().err
    assert "compiling" not in err and len(err.strip().splitlines()) == 1 and compiles == [True]
    assert study.engine.kernel_is_cached() is True  # the run above compiled or loaded it
    assert main(args) == 0
    assert capsys.readouterr().err == ""
    code = "from study.engine import kernel_is_cached; print(kernel_is_cached())"
    fresh = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})
    assert fresh.stdout.strip() == "False", fresh.stderr


@pytest.mark.parametrize("args", [["margins", "--json"], ["simulate", "--engine", "casadi", "--horizon", "0.05",
                                                          "--json"]])
def test_a_command_that_does_not_run_the_exact_engine_says_nothing_of_its_compile(capsys, monkeypatch, args):
    import study.engine

    monkeypatch.setattr(study.engine, "kernel_is_cached", lambda: False)
    assert main(args) == 0
    assert "compiling the exact engine" not in capsys.readouterr().err


def test_a_folder_that_takes_no_new_files_is_not_said_to_be_missing(tmp_path):
    # /proc exists, but creating a file there fails with ENOENT: "folder /proc does not exist" was wrong
    from study.atomic import write_error

    msg = str(write_error(tmp_path / "x.csv", OSError(errno.ENOENT, "No such file or directory")))
    assert f"folder {tmp_path} takes no new files" in msg
    msg = str(write_error(tmp_path / "nowhere" / "x.csv", OSError(errno.ENOENT, "No such file or directory")))
    assert f"folder {tmp_path / 'nowhere'} does not exist" in msg

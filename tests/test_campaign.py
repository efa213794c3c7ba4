"""Campaigns: bit-identical on 1 or 2 workers and on Dask, resumable after kill -9, never mixing settings."""

import importlib.metadata
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from study import run
from study.campaign import parse_seeds, run_campaign, summarise

SMALL = {"population": 8, "generations": 3}
GRID = dict(variants=("pi", "feedback"), seeds=(0, 1, 2), optimizers=("ga",), ga_overrides=SMALL, progress=False)


def table(df):
    return df.drop(columns=["wall_s"]).sort_values("key").reset_index(drop=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return table(run_campaign(tmp_path_factory.mktemp("ref"), workers=1, **GRID))


def test_two_workers_give_the_same_bits(tmp_path, reference):
    pd.testing.assert_frame_equal(table(run_campaign(tmp_path, workers=2, **GRID)), reference)


def test_dask_cluster_gives_the_same_bits(tmp_path, reference):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        df = run_campaign(tmp_path, scheduler=cluster.scheduler_address, **GRID)
    pd.testing.assert_frame_equal(table(df), reference)


def test_outputs_and_manifest(tmp_path, reference):
    run_campaign(tmp_path, workers=1, **GRID)
    df = pd.read_parquet(tmp_path / "results.parquet")
    assert len(df) == 6 and set(df["variant"]) == {"pi", "feedback"}
    for col in ("variant", "backlash_model", "backlash_deg", "ga", "optimizer", "seed", "kp", "ki", "kp1", "kd1",
                "objective", "itae", "overshoot_pct", "rise_time_s", "n_simulations", "wall_s"):
        assert col in df.columns
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["model_sha256"] and m["settings"]["population"] == 8
    assert m["packages"]["casadi"] == importlib.metadata.version("casadi")  # the installed one, not a constant
    assert len(list((tmp_path / "histories").glob("*.csv"))) == 6
    # a second call computes nothing
    run_campaign(tmp_path, workers=1, **GRID)
    assert json.loads((tmp_path / "manifest.json").read_text())["n_computed_now"] == 0


def _manifest(folder):
    return json.loads((folder / "manifest.json").read_text())


def test_changed_settings_are_not_mixed_with_old_results_and_keep_them(tmp_path, reference):
    run_campaign(tmp_path, workers=1, **GRID)
    other = dict(GRID, ga_overrides={"population": 8, "generations": 2})
    df = run_campaign(tmp_path, workers=1, **other)
    m = _manifest(tmp_path)
    assert m["n_computed_now"] == 6 and m["n_set_aside_now"] == 6
    assert (table(df)["n_simulations"] <= reference["n_simulations"]).all()
    # the finished runs of the first settings were kept, keyed by their hash, with their histories
    assert len(list((tmp_path / "superseded").glob("*.json"))) == 6
    assert len(list((tmp_path / "superseded").glob("*.csv"))) == 6
    # asking for them again computes nothing: they come back, and the second settings' runs are kept in turn
    df = run_campaign(tmp_path, workers=1, **GRID)
    m = _manifest(tmp_path)
    assert m["n_computed_now"] == 0 and m["n_set_aside_now"] == 6
    pd.testing.assert_frame_equal(table(df), reference)
    assert len(list((tmp_path / "superseded").glob("*.json"))) == 6
    assert len(list((tmp_path / "runs").glob("*.json"))) == 6


def test_r0_and_the_ga_knobs_reach_the_runs(tmp_path):
    tiny = dict(seeds=(0,), progress=False)
    knobs = {"population": 6, "generations": 1, "mutation_rate": 0.3, "selection_rate": 0.5}
    base = run_campaign(tmp_path / "a", ga_overrides=knobs, **tiny)
    big = run_campaign(tmp_path / "b", ga_overrides=knobs, r0=2.0, **tiny)
    m = _manifest(tmp_path / "b")
    assert m["r0"] == 2.0 and _manifest(tmp_path / "a")["r0"] == 1.0
    assert m["settings"]["mutation_rate"] == 0.3 and m["settings"]["selection_rate"] == 0.5
    # the same seed draws the same genomes; the ITAE of a step twice as high is not the same number
    assert base["kp"].iloc[0] == big["kp"].iloc[0] and base["itae"].iloc[0] != big["itae"].iloc[0]


def test_a_campaign_shows_its_progress_bar_on_a_terminal_only(tmp_path, capsys):
    # a log (make report > log, CI) took an update of the bar a run; the GA's and the Monte Carlo's were already
    # terminal-only
    run_campaign(tmp_path / "a", variants=("pi",), seeds=(0,), ga_overrides={"population": 4, "generations": 1},
                 progress=True)
    assert "campaign" not in capsys.readouterr().err


def test_an_unreachable_scheduler_is_one_line_after_the_timeout_and_writes_nothing(tmp_path, cli):
    from study.campaign import SCHEDULER_TIMEOUT_S

    t0 = time.time()
    r = cli("campaign", "--seeds", "0", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "x"))
    wall = time.time() - t0
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert "cannot reach the Dask scheduler tcp://127.0.0.1:1" in lines[0] and "Traceback" not in r.stderr
    assert SCHEDULER_TIMEOUT_S <= wall < SCHEDULER_TIMEOUT_S + 30
    assert not (tmp_path / "x").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pgrep -P")
def test_a_worker_that_dies_ends_the_campaign_with_one_line_and_status_1(tmp_path):
    proc, workers = _campaign_with_two_workers(tmp_path, stderr=subprocess.PIPE)
    os.kill(workers[0], signal.SIGKILL)  # as the kernel's OOM killer would
    try:
        err = proc.communicate(timeout=60)[1]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    lines = err.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, err
    assert "a campaign worker process died" in lines[0] and "Traceback" not in err
    left = _survivors(workers)
    assert not left, f"workers {left} outlived the campaign"


def test_a_corrupt_run_file_is_recomputed(tmp_path, reference):
    run_campaign(tmp_path, workers=1, **GRID)
    victim = sorted((tmp_path / "runs").glob("*.json"))[0]
    victim.write_text('{"hash": "tru')  # as a crash mid-write would leave it, were writes not atomic
    df = run_campaign(tmp_path, workers=1, **GRID)
    assert json.loads((tmp_path / "manifest.json").read_text())["n_computed_now"] == 1
    pd.testing.assert_frame_equal(table(df), reference)


def test_resume_after_kill_9_gives_identical_results(tmp_path, reference):
    cmd = [sys.executable, "-m", "study", "campaign", "--variants", "pi,feedback", "--seeds", "0-2",
           "--population", "8", "--generations", "3", "--workers", "1", "--no-progress", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((tmp_path / "runs").glob("*.json"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list((tmp_path / "runs").glob("*.json")))
    assert 2 <= done < 6, "the kill should land mid-campaign"
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["n_computed_now"] == 6 - done
    pd.testing.assert_frame_equal(table(pd.read_parquet(tmp_path / "results.parquet")), reference)


def test_seed_lists():
    assert parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7]


def _campaign_with_two_workers(tmp_path, stderr, seeds="0-1"):
    """A long two-worker campaign started in its own session, once both workers run: (process, worker pids)."""
    cmd = [sys.executable, "-m", "study", "campaign", "--seeds", seeds, "--workers", "2", "--generations", "300",
           "--out", str(tmp_path / "c"), "--no-progress"]
    return _with_two_workers(cmd, stderr)


def _as_a_foreground_job():
    # a shell's background job (as CI may start the suite) ignores SIGINT, and so would every process under it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _with_two_workers(cmd, stderr):
    """``cmd`` started in its own session (a process group, as a terminal's job), once two workers of its run."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, text=True, start_new_session=True,
                            preexec_fn=_as_a_foreground_job)
    deadline = time.time() + 60
    workers = []
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.5)
        workers = _children(proc.pid)
    assert len(workers) >= 2, "the command did not start its two workers"
    return proc, workers


def _survivors(workers, wait_s: float = 10.0):
    """The workers still alive after ``wait_s``; killed, so that none is left to the next test."""
    deadline = time.time() + wait_s
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    left = [p for p in workers if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    return left


def _children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as fh:  # a zombie waits for its reaper, but runs no more
        return fh.read().split(") ")[-1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_kill_9_of_a_campaign_leaves_no_worker_behind(tmp_path):
    proc, workers = _campaign_with_two_workers(tmp_path, stderr=subprocess.DEVNULL)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    left = _survivors(workers)
    assert not left, f"workers {left} outlived the killed campaign"


def _interrupted(proc, workers, group_signal=signal.SIGINT):
    """Ctrl-C as a terminal sends it, to the whole process group: (seconds to the exit, stderr, survivors)."""
    t = time.time()
    os.killpg(proc.pid, group_signal)
    try:
        err = proc.communicate(timeout=120)[1]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return time.time() - t, err, _survivors(workers, wait_s=3.0)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pgrep -P")
def test_ctrl_c_ends_a_campaign_and_its_workers_at_once_with_one_line(tmp_path):
    # eight long runs on two workers: the workers, which took the group's SIGINT too, used to drop their run with a
    # traceback of their own and go on with the queued ones, and the campaign waited for them (25 s in an audit)
    proc, workers = _campaign_with_two_workers(tmp_path, stderr=subprocess.PIPE, seeds="0-7")
    wall, err, left = _interrupted(proc, workers)
    assert proc.returncode == 130 and err.strip().splitlines() == ["backlash-study: interrupted"], err
    assert wall < 5.0, f"the interrupted campaign took {wall:.1f} s to end"
    assert not left, f"workers {left} outlived the interrupted campaign"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("how", ["kill -9", "ctrl-c"])
def test_a_monte_carlo_on_two_workers_leaves_no_worker_behind(tmp_path, how):
    cmd = [sys.executable, "-m", "study", "robustness", "--monte-carlo", "3000", "--limit-cycles", "--workers", "2",
           "--json"]
    proc, workers = _with_two_workers(cmd, stderr=subprocess.PIPE)
    if how == "kill -9":
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        left = _survivors(workers)
    else:
        wall, err, left = _interrupted(proc, workers)
        assert proc.returncode == 130 and err.strip().splitlines() == ["backlash-study: interrupted"], err
        assert wall < 5.0, f"the interrupted Monte Carlo took {wall:.1f} s to end"
    assert not left, f"workers {left} outlived the {how} of the Monte Carlo"


def test_a_second_campaign_on_the_same_folder_stops_with_one_line(tmp_path, cli):
    import fcntl

    out = tmp_path / "c"
    (out / "runs").mkdir(parents=True)
    with open(out / ".lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running campaign holds it
        r = cli("campaign", "--out", str(out), "--seeds", "0", "--generations", "1", "--population", "4")
    assert r.returncode == 2 and "another campaign is running" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not list((out / "runs").iterdir())


def test_the_code_hash_covers_what_computes_a_run_and_not_its_executors(tmp_path):
    # issue 8, item 4: error handling or a help text edited keeps every stored run; the engine or the run edited not
    src = Path(run.__file__).resolve().parent
    copy = tmp_path / "study"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert run.code_hash(copy) == run.code_hash()
    for name in ("campaign", "cli", "atomic", "plotting"):
        (copy / f"{name}.py").write_text((copy / f"{name}.py").read_text() + "\n# edited\n")
    assert run.code_hash(copy) == run.code_hash()
    for name in ("run", "kernel", "ga"):
        edited = copy / f"{name}.py"
        before = edited.read_text()
        edited.write_text(before + "\n# edited\n")
        assert run.code_hash(copy) != run.code_hash(), name
        edited.write_text(before)
    assert "campaign" not in run.NUMERICAL_MODULES and "cli" not in run.NUMERICAL_MODULES


def test_a_value_given_twice_is_one_grid_point(tmp_path):
    # --variants pi,pi or --backlash-deg 1,1.0 gave two identical rows and a summary of 2 runs for one seed
    df = run_campaign(tmp_path, variants=("pi", "pi"), backlash_degs=(1, 1.0), seeds=(0, 0), optimizers=("ga",),
                      ga_overrides=SMALL, progress=False)
    assert len(df) == 1 and summarise(df)["runs"].tolist() == [1]
    assert json.loads((tmp_path / "manifest.json").read_text())["grid"]["variants"] == ["pi"]

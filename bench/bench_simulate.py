"""Speed, accuracy and memory of the simulation engines, measured in one run (``make bench``).

Workload (issue 8): variant ``pi``, physical backlash of 1 degree (total play),
5 s, the paper's gains; and populations of 40 and 1000 gain sets drawn
uniformly within +-30 % of them. Every engine is timed here, in the same run:
the solve_ivp oracle of the tests, the kernel as it was before issue 8
(``bench/baseline``, frozen), today's exact engine and the CasADi cross-check.
A shared core moves absolute times by tens of percent; the ratios are the part
to trust, and so today's engine and the kernel before issue 8 are timed in
turn, a few calls of each at a time (``timeit_in_turn``). Accuracy is the relative ITAE
error against the oracle.

Also measured: the peak memory of ``simulate --json`` at 5 s and at 2000 s
(the delay register is a ring of ``m + 2`` entries, so it should not grow), and
the start-up of the command line.

Writes ``bench/results/simulate.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

import study  # noqa: E402
from study.accumulator import I_ITAE  # noqa: E402
from study.atomic import atomic_write  # noqa: E402
from study.engine import ExactEngine  # noqa: E402

VARIANT, BM, HORIZON = "pi", "physical", 5.0
# multiply-adds of one quiet step of the exact map for pi (study/kernel.py, lanes_map and lanes_metric): the state map
# 6 x 12; the contact guard's value 6 and slope 8; the slope of wl 8 and its curvature 8; the register entry
# 6 + 9 + 11; the metric quadrature of the quintic piece about 32, its bump 8 and its test 8. Two flops each. The
# same count and today's number of steps are used for every engine's "GFlop/s", so the column compares times, and
# "x flop limit" says how far each is from running today's work at SUSTAINED_FLOPS.
FLOPS_PER_STEP = 2 * (72 + 6 + 8 + 8 + 8 + 26 + 32 + 8 + 8)
SUSTAINED_FLOPS = 10e9  # a sustained SIMD rate of one core (the flop limit's convention of the issue)


def timeit_in_turn(fns: dict, rounds: int, calls: int = 1) -> dict:
    """Each of ``fns`` (name -> callable) timed ``calls`` times in a row, in turn, over ``rounds`` rounds (a a a,
    b b b, a a a, b b b, ...): a spell of this shared host's load then falls on all of them, so that their
    ratios hold within the run (timed one after the other, a ratio moved by a tenth between runs), while the
    calls in a row keep their caches warm, as a loop of calls does. Returns name -> (median, best, last
    result) of every call's time."""
    ts = {name: [] for name in fns}
    out = {}
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(calls):
                t0 = time.perf_counter()
                out[name] = fn()
                ts[name].append(time.perf_counter() - t0)
    return {name: (float(np.median(t)), float(np.min(t)), out[name]) for name, t in ts.items()}


def timeit(fn, repeat=7, number=1):
    """The median and the best time of ``repeat`` runs of ``number`` calls, per call, and the last result.

    This shared host adds its load to a run, never takes from it: the best is the code's own time, the median
    what a user sees in a spell of the host."""
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            out = fn()
        ts.append((time.perf_counter() - t0) / number)
    return float(np.median(ts)), float(np.min(ts)), out


# the child's own peak: Linux keeps a process's ru_maxrss across exec, so a child forked from this process (its
# RSS 0.4-1 GB after the oracle, the baseline and a compile) would report this process's size, not its own; VmHWM
# belongs to the memory the child maps after exec (ru_maxrss where /proc is missing)
_PEAK_CODE = """
import resource, sys
from study.cli import main
rc = main(sys.argv[1:])
try:
    kb = next(float(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
except OSError:
    kb = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
print(kb, file=sys.stderr)
"""


def peak_rss_mb(args) -> float:
    """Peak resident memory (MB) of one command-line run in a fresh process: its own, not this process's."""
    r = subprocess.run([sys.executable, "-c", _PEAK_CODE, *args], capture_output=True, text=True, cwd=ROOT)
    return float(r.stderr.strip().splitlines()[-1]) / 1024.0


def startup_s(args, repeat=3) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "study", *args], capture_output=True, cwd=ROOT)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main():
    from baseline import ITAE as ITAE_V1
    from baseline import evaluate_v1
    from oracle import simulate_oracle

    model = study.load_model()
    gains = np.array(model.published_gains)
    alpha = study.alpha_rad(model.backlash_deg)
    rng = np.random.default_rng(2024)
    G40 = gains * rng.uniform(0.7, 1.3, size=(40, 4))
    G1000 = gains * rng.uniform(0.7, 1.3, size=(1000, 4))
    sc = study.Scenario.from_model(model, variant=VARIANT, backlash_model=BM, horizon=HORIZON)
    n_steps = int(round(HORIZON / model.numerics.step(VARIANT)))
    rows = []

    params = model.plant.as_dict()
    print("oracle (scipy DOP853, method of steps, exact events) ...", flush=True)
    t_or, _, ref = timeit(lambda: simulate_oracle(params, VARIANT, tuple(gains), BM, alpha, HORIZON), repeat=1)
    itae_ref = ref.metrics["itae"]
    pop_ref = np.array([simulate_oracle(params, VARIANT, tuple(g), BM, alpha, HORIZON).metrics["itae"] or np.nan
                        for g in G40[:8]])

    def rel(a, b):
        return float(np.nanmax(np.abs(np.asarray(a) / np.asarray(b) - 1)))

    print("exact engine and the kernel before issue 8 ...", flush=True)
    study.simulate(model, scenario=sc)  # compile / load the caches
    evaluate_v1(model, VARIANT, G40[:2], BM, alpha, HORIZON)
    one = timeit_in_turn({
        "v1": lambda: evaluate_v1(model, VARIANT, gains[None, :], BM, alpha, HORIZON),
        "json": lambda: study.simulate(model, scenario=sc, trajectory=False),
        "traj": lambda: study.simulate(model, scenario=sc),
        "kern": lambda: ExactEngine.run_many(model, sc, gains[None, :]),
    }, rounds=10, calls=5)
    (t_v1, b_v1, (a1, _, n1)), (t_json, b_json, r_json), (t_traj, b_traj, r_traj), (t_kern, b_kern, (acc, _, _)) = (
        one[k] for k in ("v1", "json", "traj", "kern"))
    pop40 = timeit_in_turn({"v1": lambda: evaluate_v1(model, VARIANT, G40, BM, alpha, HORIZON),
                            "today": lambda: study.evaluate(model, gains=G40, scenario=sc)}, rounds=5, calls=2)
    (t_v1_40, b_v1_40, (a40, _, _)), (t_40, b_40, df40) = pop40["v1"], pop40["today"]
    pop1000 = timeit_in_turn({"v1": lambda: evaluate_v1(model, VARIANT, G1000, BM, alpha, HORIZON),
                              "today": lambda: study.evaluate(model, gains=G1000, scenario=sc)}, rounds=3)
    (t_v1_1000, b_v1_1000, _), (t_1000, b_1000, _) = pop1000["v1"], pop1000["today"]
    err = abs(r_json.metrics["itae"] / itae_ref - 1)
    err40 = rel(df40["itae"].to_numpy()[:8], pop_ref)
    rows += [
        ("before issue 8: kernel, one gain set", t_v1, b_v1, abs(a1[0, ITAE_V1] / itae_ref - 1), t_v1),
        ("before issue 8: population of 40, per simulation", t_v1_40 / 40, b_v1_40 / 40, rel(a40[:8, ITAE_V1], pop_ref),
         t_v1_40 / 40),
        ("before issue 8: population of 1000, per simulation", t_v1_1000 / 1000, b_v1_1000 / 1000, None, t_v1_1000 / 1000),
        ("exact: simulate(), metrics only (incl. Python)", t_json, b_json, err, t_v1),
        ("exact: simulate(), trajectory kept (incl. Python)", t_traj, b_traj, abs(r_traj.metrics["itae"] / itae_ref - 1),
         t_v1),
        ("exact: run_many(), one gain set, with its set-up", t_kern, b_kern, abs(acc[0, I_ITAE] / itae_ref - 1), t_v1),
        ("exact: evaluate() on 40 gain sets, per simulation", t_40 / 40, b_40 / 40, err40, t_v1_40 / 40),
        ("exact: evaluate() on 1000 gain sets, per simulation", t_1000 / 1000, b_1000 / 1000, None, t_v1_1000 / 1000),
    ]
    try:
        print("CasADi integrator with events ...", flush=True)
        t_ca, b_ca, rc = timeit(lambda: study.simulate(model, scenario=sc, engine="casadi"), repeat=3)
        rows.append(("casadi: erk, events, Pade(5)", t_ca, b_ca, abs(rc.metrics["itae"] / itae_ref - 1), t_v1))
    except ImportError as exc:  # pragma: no cover
        print(f"CasADi engine unavailable: {exc}")
    rows.append(("scipy solve_ivp oracle (DOP853 rtol 1e-12, method of steps, events)", t_or, t_or, 0.0, t_v1))

    df = pd.DataFrame(rows, columns=["engine", "time_per_sim_s", "best_per_sim_s", "rel_itae_error", "baseline_s"])
    df["ratio_to_oracle"] = t_or / df["time_per_sim_s"]
    df["speedup_vs_before"] = df["baseline_s"] / df["time_per_sim_s"]
    flop_limit_s = FLOPS_PER_STEP * n_steps / SUSTAINED_FLOPS
    df["gflops"] = FLOPS_PER_STEP * n_steps / df["time_per_sim_s"] / 1e9
    df["x_flop_limit"] = df["time_per_sim_s"] / flop_limit_s

    print("memory and start-up of the command line ...", flush=True)
    base = ["simulate", "--variant", VARIANT, "--backlash-model", BM, "--json"]
    mem5 = peak_rss_mb(base + ["--horizon", "5"])
    mem2000 = peak_rss_mb(base + ["--horizon", "2000"])
    t_help = startup_s(["--help"])
    t_cli = startup_s(base)

    atomic_write(ROOT / "bench" / "results" / "simulate.csv", lambda tmp: df.to_csv(tmp, index=False), make_dirs=True)

    print()
    print(f"workload: {VARIANT}, {BM} backlash 1 deg, {HORIZON} s, h = {model.numerics.step(VARIANT) * 1e3:g} ms ({n_steps} steps); "
          f"oracle ITAE {itae_ref:.10f}, {len(ref.switch_times)} switches; population of 40: "
          f"{df40['n_switches'].mean():.1f} switches on average")
    print()
    print("| engine | time per simulation: median | best | rel. ITAE error vs oracle | speed-up vs oracle | "
          "vs before issue 8 | GFlop/s | x flop limit |")
    print("|---|---|---|---|---|---|---|---|")
    for _, r in df.iterrows():
        e = "" if r.rel_itae_error is None or pd.isna(r.rel_itae_error) else f"{r.rel_itae_error:.1e}"
        print(f"| {r.engine} | {r.time_per_sim_s * 1e3:.3f} ms | {r.best_per_sim_s * 1e3:.3f} ms | {e} | "
              f"{r.ratio_to_oracle:,.0f}x | "
              f"{r.speedup_vs_before:.2f}x | {r.gflops:.2f} | {r.x_flop_limit:.0f}x |")
    print()
    print(f"flop limit of the exact map: {FLOPS_PER_STEP} flops x {n_steps} steps at "
          f"{SUSTAINED_FLOPS / 1e9:.0f} GFlop/s = {flop_limit_s * 1e3:.3f} ms a simulation")
    print(f"peak memory of simulate --json: {mem5:.0f} MB at 5 s, {mem2000:.0f} MB at 2000 s "
          f"(+{mem2000 - mem5:.0f} MB)")
    print(f"start-up: --help {t_help:.2f} s, simulate --json {t_cli:.2f} s (warm numba cache)")


if __name__ == "__main__":
    main()

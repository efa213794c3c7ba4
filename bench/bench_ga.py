"""Cost of the GA and of a campaign beside the simulator's own cost (``make bench``).

1. One full Table-2 GA run (Haupt reading, pi, physical backlash 1 deg, 5 s):
   wall time, simulations, the time spent inside the batched evaluation, and
   the GA's own overhead as a share of it; the same seeds on the kernel as it
   was before issue 8 (``bench/baseline``), in the same run, for the ratio.
2. A 50-seed campaign of one variant on 2 worker processes (a fresh folder):
   wall time and runs per minute.

Writes ``bench/results/ga.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baseline import V1Engine  # noqa: E402

import study  # noqa: E402
from study.atomic import atomic_write  # noqa: E402
from study.campaign import run_campaign  # noqa: E402
from study.ga import GASettings, run_ga  # noqa: E402
from study.objective import CachedObjective  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


class TimedObjective(CachedObjective):
    """The GA's objective, timing what it spends simulating."""

    t_eval = 0.0

    def __call__(self, G):
        t0 = time.perf_counter()
        try:
            return super().__call__(G)
        finally:
            self.t_eval += time.perf_counter() - t0


def ga_runs(model, sc, settings, engine):
    """Over seeds 0-2, the medians of (wall, time in evaluation, simulations) and of each seed's best wall of two
    runs (this shared host adds its load to a run, never takes from it), and the best J of seed 0."""
    run_ga(TimedObjective(model, sc, engine=engine), GASettings.from_model(model, population=4, generations=1), 0)
    runs, best = [], []
    for seed in (0, 1, 2):
        walls = []
        for _ in range(2):
            f = TimedObjective(model, sc, engine=engine)
            res = run_ga(f, settings, seed)
            walls.append(res.wall_s)
        runs.append((res.wall_s, f.t_eval, res.n_simulations, res.objective))
        best.append(min(walls))
    med = [sorted(r[i] for r in runs)[1] for i in range(3)]
    return (*med, sorted(best)[1], runs[0][3])


def main():
    model = study.load_model()
    settings = GASettings.from_model(model)
    sc = study.Scenario.from_model(model, variant="pi")
    wall, t_eval, n_sim, best, j0 = ga_runs(model, sc, settings, "exact")
    wall_v1, t_eval_v1, n_sim_v1, best_v1, j0_v1 = ga_runs(model, sc, settings, V1Engine)
    overhead = (wall - t_eval) / t_eval

    seeds = int(os.environ.get("BENCH_CAMPAIGN_SEEDS", "50"))
    out = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    try:
        t0 = time.perf_counter()
        df = run_campaign(out, variants=("pi",), seeds=tuple(range(seeds)), workers=2, progress=False)
        t_camp = time.perf_counter() - t0
    finally:
        shutil.rmtree(out, ignore_errors=True)
    rows = [
        ("GA run (Table 2, haupt), wall", wall, n_sim),
        ("GA run (Table 2, haupt), best wall of two", best, n_sim),
        ("GA run on the kernel before issue 8, wall", wall_v1, n_sim_v1),
        ("GA run on the kernel before issue 8, best wall of two", best_v1, n_sim_v1),
        ("  of which batched evaluation", t_eval, n_sim),
        ("  per simulation inside the GA", t_eval / n_sim, 1),
        ("  GA overhead / evaluation", overhead, None),
        (f"campaign: {seeds} seeds of pi on 2 workers, wall", t_camp, int(df["n_simulations"].sum())),
    ]
    res_df = pd.DataFrame(rows, columns=["what", "value", "simulations"])
    atomic_write(ROOT / "bench" / "results" / "ga.csv", lambda tmp: res_df.to_csv(tmp, index=False), make_dirs=True)
    print()
    print("| GA and campaign | value | simulations |")
    print("|---|---|---|")
    print(f"| one Table-2 GA run (median of 3 seeds) | {wall:.2f} s | {n_sim} |")
    print(f"| the same, each seed's best of two runs | {best:.2f} s | {n_sim} |")
    print(f"| the same on the kernel before issue 8 | {wall_v1:.2f} s ({wall_v1 / wall:.2f}x today's); best of two "
          f"{best_v1:.2f} s ({best_v1 / best:.2f}x) | {n_sim_v1} |")
    print(f"| best J of seed 0, today / before | {j0:.6g} / {j0_v1:.6g} | |")
    print(f"| time in batched evaluation | {t_eval:.2f} s | {n_sim} |")
    print(f"| per simulation inside the GA | {t_eval / n_sim * 1e3:.3f} ms | |")
    print(f"| GA's own overhead | {overhead * 100:.1f} % of evaluation | |")
    print(f"| {seeds}-seed campaign, pi, 2 workers | {t_camp:.1f} s ({seeds / t_camp * 60:.0f} runs/min) | "
          f"{int(df['n_simulations'].sum())} |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()

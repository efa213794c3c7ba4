"""The analyses after the paper at their working sizes (issue 9's speed targets; ``make bench``).

- a seeded Monte Carlo of Table 1 (1000 plants, +-20 %) for Table 3's gains,
  on 1 and on 2 worker processes (target: at most 30 s on 2 workers); every
  plant has its own exact maps, so this measures the maps as well as the
  simulations;
- one robust GA run at Table 2's size (40 x 100, pi, physical) over a sample of
  8 plants, mean ITAE (target: at most 2 minutes), beside the nominal GA run
  of the same seed, so the ratio is measured in the same run.

Writes ``bench/results/analyses.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import study  # noqa: E402
from study.atomic import atomic_write  # noqa: E402
from study.ga import GASettings, run_ga  # noqa: E402
from study.objective import CachedObjective  # noqa: E402
from study.robust_tuning import RobustObjective  # noqa: E402
from study.robustness import monte_carlo  # noqa: E402

N_MC, SPREAD, MC_SEED = 1000, 0.2, 0
N_TUNE, GA_SEED = 8, 0
TARGETS_S = {"monte carlo, 2 workers": 30.0, "robust GA": 120.0}


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main():
    model = study.load_model()
    gains = {"table3": model.published_gains}
    study.evaluate(model)  # compile / load the kernel
    rows = []
    for workers in (1, 2):
        print(f"Monte Carlo, {N_MC} plants, {workers} worker(s) ...", flush=True)
        t, df = timed(lambda w=workers: monte_carlo(model, "pi", gains, N_MC, SPREAD, MC_SEED, workers=w))
        ok = float((df["meets_overshoot_limit"] & df["stable"]).mean())
        rows.append({"task": f"monte carlo, {workers} worker" + ("s" if workers > 1 else ""), "wall_s": t,
                     "per_item_ms": 1e3 * t / N_MC, "note": f"{100 * ok:.1f} % of plants stable and within the limit"})
    settings = GASettings.from_model(model)
    print("nominal GA run ...", flush=True)
    t_nom, res_nom = timed(lambda: run_ga(CachedObjective.for_model(model, variant="pi"), settings, GA_SEED))
    rows.append({"task": "nominal GA (40 x 100)", "wall_s": t_nom, "per_item_ms": 1e3 * t_nom / res_nom.n_simulations,
                 "note": f"{res_nom.n_simulations} simulations, J {res_nom.objective:.6g}"})
    print(f"robust GA run over {N_TUNE} plants ...", flush=True)
    f = RobustObjective.for_sample(model, N_TUNE, SPREAD, seed=0, statistic="mean", variant="pi")
    t_rob, res_rob = timed(lambda: run_ga(f, settings, GA_SEED))
    rows.append({"task": "robust GA", "wall_s": t_rob, "per_item_ms": 1e3 * t_rob / max(1, f.n_simulations),
                 "note": f"{f.n_simulations} simulations over {N_TUNE} plants, J {res_rob.objective:.6g}, "
                         f"{t_rob / t_nom:.1f}x the nominal run"})
    df = pd.DataFrame(rows)
    df["target_s"] = df["task"].map(TARGETS_S)
    atomic_write(ROOT / "bench" / "results" / "analyses.csv", lambda tmp: df.to_csv(tmp, index=False), make_dirs=True)
    print()
    print("| task | wall time | per simulation | target | note |")
    print("|---|---|---|---|---|")
    for _, r in df.iterrows():
        target = "" if np.isnan(r.target_s) else f"{r.target_s:.0f} s"
        print(f"| {r.task} | {r.wall_s:.1f} s | {r.per_item_ms:.2f} ms | {target} | {r.note} |")


if __name__ == "__main__":
    main()

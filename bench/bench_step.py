"""The step ``h`` of the exact engine: what a longer step would buy in speed and cost in accuracy (``make bench``).

The engine's cost is nearly proportional to the number of steps, so the
obvious way to spend the accuracy budget of the contract (1e-6 relative on the
integrals, 1e-4 points on the overshoot, 1e-5 s on the times) is a longer step.
The step must divide the delay ``Td`` (6 ms): ``h = Td / m``. For each ``m``
this bench runs the accuracy corpus of ``tests/test_accuracy.py`` (every
stable variant and backlash model, 30 cases) against the solve_ivp oracle and
times a population of 40 gain sets (pi), in the same run. The worst errors are
given apart for ``pi`` (no derivative path: its delayed signal is smoother, and
the model gives it a step of its own, ``h_pi``) and for the other variants.

Writes ``bench/results/step.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from oracle import simulate_oracle  # noqa: E402

import study  # noqa: E402
from study.atomic import atomic_write  # noqa: E402

DELAY_STEPS = (6, 5, 4, 3, 2)  # m in h = Td / m; the model's h is Td/6, its h_pi Td/4
INTEGRALS = ("itae", "iae", "ise", "itse")
TIMES = ("rise_time_s", "peak_time_s", "settling_time_s")
# the contract (issue 2): relative on the integrals, points on the overshoot, seconds on the times
CONTRACT = {"integrals": 1e-6, "overshoot_pct": 1e-4, "times_s": 1e-5}


def corpus(model):
    paper = np.array(model.published_gains)
    gains = {"paper": paper, "softer": paper * [0.7, 0.8, 1.2, 0.9], "many-switches": paper * [1.137, 0.955, 0.997, 1.106]}
    cases = [(v, bm, gains[g]) for v in ("pi", "parallel", "feedback") for bm in ("none", "deadzone", "physical")
             for g in gains]
    return cases + [("series", bm, np.array([8.0, 16.0, 1.0, 0.05])) for bm in ("none", "deadzone", "physical")]


def worst_errors(model, cases, refs, pi: bool) -> dict:
    """The worst errors against the oracle over the cases of ``pi`` (or of the other variants), keys prefixed."""
    worst = {"integrals": 0.0, "overshoot_pct": 0.0, "times_s": 0.0, "switch_mismatches": 0}
    for (variant, bm, g), (om, n_sw) in zip(cases, refs):
        if (variant == "pi") != pi:
            continue
        m = study.simulate(model, variant, g, bm, trajectory=False).metrics
        worst["integrals"] = max([worst["integrals"]] + [abs(m[k] / om[k] - 1) for k in INTEGRALS])
        worst["overshoot_pct"] = max(worst["overshoot_pct"], abs(m["overshoot_pct"] - om["overshoot_pct"]))
        worst["times_s"] = max([worst["times_s"]] + [abs(m[k] - om[k]) for k in TIMES
                                                      if m[k] is not None and om[k] is not None])
        worst["switch_mismatches"] += int(m["n_switches"] != n_sw)
    worst["within_contract"] = bool(worst["integrals"] <= CONTRACT["integrals"]
                                    and worst["overshoot_pct"] <= CONTRACT["overshoot_pct"]
                                    and worst["times_s"] <= CONTRACT["times_s"] and worst["switch_mismatches"] == 0)
    return {("pi_" if pi else "others_") + k: v for k, v in worst.items()}


def main():
    model = study.load_model()
    Td = model.plant.Td
    cases = corpus(model)
    print(f"oracle on {len(cases)} cases ...", flush=True)
    refs = []
    for variant, bm, g in cases:
        alpha = 0.0 if bm == "none" else study.alpha_rad(model.backlash_deg)
        o = simulate_oracle(model.plant.as_dict(), variant, tuple(g), bm, alpha, model.horizon, max_step=Td)
        refs.append((o.metrics, len(o.switch_times)))
    rng = np.random.default_rng(2024)
    G40 = np.array(model.published_gains) * rng.uniform(0.7, 1.3, size=(40, 4))
    rows = []
    for m in DELAY_STEPS:
        mh = dataclasses.replace(model, numerics=dataclasses.replace(model.numerics, h=Td / m, h_pi=Td / m))
        print(f"h = Td/{m} ...", flush=True)
        study.evaluate(mh, gains=G40[:2])  # the maps of this step
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            study.evaluate(mh, gains=G40)
            best = min(best, time.perf_counter() - t0)
        rows.append({"delay_steps": m, "h_s": Td / m, "time_per_sim_s": best / 40, **worst_errors(mh, cases, refs, True),
                     **worst_errors(mh, cases, refs, False)})
    df = pd.DataFrame(rows)
    df["speedup_vs_td6"] = df["time_per_sim_s"].iloc[0] / df["time_per_sim_s"]
    atomic_write(ROOT / "bench" / "results" / "step.csv", lambda tmp: df.to_csv(tmp, index=False), make_dirs=True)
    print()
    print("| h | pi: evaluate(40), per simulation | speed-up | pi: worst integral error, overshoot (points), "
          "times (s), switch counts off | within the contract | other variants: the same | within the contract |")
    print("|---|---|---|---|---|---|---|")
    for _, r in df.iterrows():
        cells = []
        for g in ("pi_", "others_"):
            cells.append(f"{r[g + 'integrals']:.1e}, {r[g + 'overshoot_pct']:.1e}, {r[g + 'times_s']:.1e}, "
                         f"{r[g + 'switch_mismatches']} | {'yes' if r[g + 'within_contract'] else 'no'}")
        print(f"| Td/{r.delay_steps} = {r.h_s * 1e3:.2f} ms | {r.time_per_sim_s * 1e3:.3f} ms | {r.speedup_vs_td6:.2f}x | "
              f"{cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()

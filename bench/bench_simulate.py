"""Speed and accuracy of the simulation engines, measured in one run (``make bench``).

Workload (issue 2): variant ``pi``, physical backlash of 1 degree (total play),
5 s, the paper's gains; and a population of 40 gain sets drawn uniformly
within +-30 % of them. Every engine is timed here, in the same run, on the
same machine; the ratios are the part to trust (a shared core moves absolute
times by tens of percent). Accuracy is the relative ITAE error against the
solve_ivp oracle of the tests (DOP853, method of steps, exact events).

Writes ``bench/results/simulate.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import study  # noqa: E402
from study import engine, linear, plant, simulation  # noqa: E402

VARIANT, BM, HORIZON = "pi", "physical", 5.0
N_POP = 40
FLOPS_PER_STEP = 145  # the Phi x + Gamma U map and the register (PERFORMANCE-NOTES)


def timeit(fn, repeat=7, number=1):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            out = fn()
        ts.append((time.perf_counter() - t0) / number)
    return float(np.median(ts)), out


def python_control_response(model, gains, alpha, pade_order=5):
    """python-control's ``input_output_response`` on the CasADi model, delay by Pade.

    The mode is chosen from the state inside the right-hand side (no events:
    python-control has none), which is what a user of ``nlsys`` would write.
    """
    import casadi as ca
    import control as ct

    L = plant.symbolic_loop(BM, VARIANT)
    p = plant.param_vector(model.plant, alpha)
    Ca, Da, Cb, Db, _ = plant.controller_rows(BM, VARIANT, p, np.asarray(gains)[None, :])
    f = {m: ca.Function(f"f{m + 1}", [L.x, L.U, L.r, L.p], [L.f[m]]) for m in L.modes}
    Ap, Bp, Cp, Dp = linear._pade_ss(model.plant.Td, pade_order)
    npd = Ap.shape[0]
    k, c = model.plant.k, model.plant.b

    def rhs(t, z, u, params):
        x = z[:6]
        pa, pb = z[6:6 + npd], z[6 + npd:]
        a = Ca[0] @ x + Da[0] * u[0]
        b = Cb[0] @ x + Db[0] * u[0]
        U = np.array([(Cp @ pa)[0] + Dp[0, 0] * a, (Cp @ pb)[0] + Dp[0, 0] * b])
        v = x[0] - x[1] + (k / c) * (x[2] - x[3])
        mode = 1 if (x[3] >= alpha and v >= 0) else (-1 if (x[3] <= -alpha and v <= 0) else 0)
        dx = np.array(f[mode](x, U, u[0], p)).ravel()
        return np.concatenate([dx, Ap @ pa + Bp[:, 0] * a, Ap @ pb + Bp[:, 0] * b])

    sys_ = ct.nlsys(rhs, None, inputs=1, outputs=None, states=6 + 2 * npd)
    t = np.linspace(0, HORIZON, int(HORIZON / 5e-4) + 1)
    resp = ct.input_output_response(sys_, t, np.ones_like(t), X0=np.zeros(6 + 2 * npd),
                                    solve_ivp_method="RK45", solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-12})
    wl = resp.states[1]
    # metrics on the output grid with slopes from the same right-hand side
    dwl = np.array([rhs(ti, resp.states[:, i], [1.0], None)[1] for i, ti in enumerate(t)])
    return study.metrics.step_metrics(t, wl, dwl, 1.0)


def main():
    model = study.load_model()
    gains = np.array(model.published_gains)
    alpha = study.alpha_rad(model.backlash_deg)
    rng = np.random.default_rng(2024)
    G = gains * rng.uniform(0.7, 1.3, size=(N_POP, 4))
    h = model.numerics.h
    n_steps = int(round(HORIZON / h))
    rows = []

    from oracle import simulate_oracle

    params = model.plant.as_dict()
    print("oracle (scipy DOP853, method of steps, exact events) ...", flush=True)
    t_or, ref = timeit(lambda: simulate_oracle(params, VARIANT, tuple(gains), BM, alpha, HORIZON), repeat=2)
    itae_ref = ref.metrics["itae"]
    print("oracle on the population (accuracy of the batched path) ...", flush=True)
    pop_ref = np.array([simulate_oracle(params, VARIANT, tuple(g), BM, alpha, HORIZON).metrics["itae"] or np.nan
                        for g in G[:8]])

    study.simulate(model, VARIANT, gains, BM)  # compile
    t_sim, r = timeit(lambda: study.simulate(model, VARIANT, gains, BM), repeat=15)
    sc = simulation._scenario(model, VARIANT, BM, None, HORIZON, None, "total")
    args, (Ca, Da, Cb, Db), _ = simulation._run(model, sc, gains[None, :], False)
    acc, fl, ns = np.zeros((1, engine.N_ACC)), np.zeros(1, np.int64), np.zeros(1, np.int64)
    t_kern, _ = timeit(lambda: engine.run_population(*args, Ca, Da, Cb, Db, model.plant.Tc, acc, fl, ns), repeat=15)
    t_pop, df = timeit(lambda: study.evaluate(model, VARIANT, G, BM), repeat=7)
    err_pop = np.nanmax(np.abs(df["itae"].to_numpy()[:8] / pop_ref - 1))
    err = abs(r.metrics["itae"] / itae_ref - 1)
    rows += [
        ("exact engine: simulate() incl. Python, trajectory kept", t_sim, err, r.metrics["n_switches"]),
        ("exact engine: compiled kernel alone, one gain set", t_kern, err, r.metrics["n_switches"]),
        (f"exact engine: evaluate() on {N_POP} gain sets, per simulation", t_pop / N_POP, err_pop,
         float(df["n_switches"].mean())),
    ]

    try:
        from study.casadi_engine import simulate_casadi

        print("CasADi integrator with events ...", flush=True)
        t_ca, rc = timeit(lambda: simulate_casadi(model, VARIANT, gains, BM), repeat=3)
        rows.append(("CasADi integrator (erk, events, Pade(5))", t_ca, abs(rc.metrics["itae"] / itae_ref - 1),
                     rc.metrics["n_switches"]))
    except ImportError as exc:  # pragma: no cover
        print(f"CasADi engine unavailable: {exc}")

    print("python-control input_output_response ...", flush=True)
    t_pc, mpc = timeit(lambda: python_control_response(model, gains, alpha), repeat=1)
    rows.append(("python-control nlsys + input_output_response, Pade(5), RK45 rtol 1e-9", t_pc,
                 abs(mpc["itae"] / itae_ref - 1), None))
    rows.append(("scipy solve_ivp oracle (DOP853 rtol 1e-12, method of steps, events)", t_or, 0.0,
                 len(ref.switch_times)))

    df_out = pd.DataFrame(rows, columns=["engine", "time_per_sim_s", "rel_itae_error", "n_switches"])
    df_out["speedup_vs_oracle"] = t_or / df_out["time_per_sim_s"]
    df_out["ratio_to_exact_single"] = df_out["time_per_sim_s"] / t_sim
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".simulate.csv.tmp"
    df_out.to_csv(tmp, index=False)
    os.replace(tmp, out / "simulate.csv")

    flop_limit = FLOPS_PER_STEP * n_steps / 1e10  # at ~10 GFlop/s on one core
    print()
    print(f"workload: {VARIANT}, {BM} backlash 1 deg, {HORIZON} s, h = {h * 1e3} ms ({n_steps} steps); "
          f"oracle ITAE {itae_ref:.10f}, {len(ref.switch_times)} switches")
    print()
    print("| engine | time per simulation | rel. ITAE error vs oracle | switches | speed-up vs oracle |")
    print("|---|---|---|---|---|")
    for _, row in df_out.iterrows():
        ns_txt = "" if row.n_switches is None or pd.isna(row.n_switches) else f"{row.n_switches:g}"
        print(f"| {row.engine} | {row.time_per_sim_s * 1e3:.3f} ms | {row.rel_itae_error:.1e} | {ns_txt} | "
              f"{row.speedup_vs_oracle:,.0f}x |")
    print()
    print(f"flop limit of the exact map: about {FLOPS_PER_STEP} flops x {n_steps} steps = "
          f"{flop_limit * 1e3:.2f} ms at 10 GFlop/s; the kernel runs at "
          f"{t_kern / flop_limit:.0f}x that limit, the population at {t_pop / N_POP / flop_limit:.0f}x.")


if __name__ == "__main__":
    main()

"""Tables and figures -> ``report/report.md`` and a self-contained ``report/report.html``.

The text is written around the generated tables: every number in it is
formatted from a table of ``report/tables/`` (or a campaign manifest, for the
provenance), never typed in. The layout follows a ReScience C replication:
the claims and their verdicts first, then what was done, what was found, the
obstacles and the provenance.
"""

from __future__ import annotations

import base64
import datetime as dt
import json
import math
import os
import platform
import re
from pathlib import Path

import numpy as np
import pandas as pd

from .. import limit_cycle as lc
from ..atomic import atomic_write_text
from ..campaign import code_version, package_versions
from ..model_spec import Model
from ..robustness import MEETS, overshoot_limit_pct
from . import beyond as B
from . import tables as T
from .paper_gains import published
from .timing import latest_per_stage


def _steps_ms(model) -> str:
    """The exact engine's steps, in words: "1 ms" or "1.5 ms for `pi`, 1 ms for the others"."""
    h, h_pi = model.numerics.h, model.numerics.step("pi")
    return f"{1e3 * h:g} ms" if h_pi == h else f"{1e3 * h_pi:g} ms for `pi`, {1e3 * h:g} ms for the other structures"


def fmt(x, spec: str = ".4g") -> str:
    """A number for the text; ``-`` for missing."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, str):
        return x
    out = format(float(x), spec)
    return re.sub(r"^-(?=0(\.0*)?$)", "+" if spec.startswith("+") else "", out)  # no "-0.0"


def span(a, b, spec: str = ".0f", scale: float = 100.0) -> str:
    """``a to b`` (scaled), or one number when they agree at the printed precision."""
    x, y = fmt(scale * a, spec), fmt(scale * b, spec)
    return x if x == y else f"{x} to {y}"


def md_table(df: pd.DataFrame, columns: dict[str, tuple[str, str]]) -> str:
    """A GitHub markdown table of ``df``: ``columns`` maps a column to (header, format spec)."""
    heads = [h for h, _ in columns.values()]
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    for _, r in df.iterrows():
        cells = [fmt(r[c], spec).replace("|", "/") for c, (_, spec) in columns.items()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def active_gains_only(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with the gains its row's ``variant`` ignores (:data:`study.report.tables.ACTIVE_GENES`: pi has no
    compensator, so ``kp1`` and ``kd1``) set missing, so that a table shows ``-`` where any value would do."""
    out = df.copy()
    for g in T.GENES:
        idle = ~out["variant"].map(lambda v, g=g: g in T.ACTIVE_GENES.get(v, T.GENES)).astype(bool)
        out[g] = out[g].where(~idle, np.nan)
    return out


IDLE_GAINS_NOTE = "a `-` marks a gain the variant ignores: pi has no compensator, so no kp1 or kd1"


def figure(name: str, caption: str, anchor: str | None = None) -> str:
    a = f'<a id="{anchor}"></a>\n\n' if anchor else ""
    return f"{a}![{caption}](figures/{name}.png)\n\n*{caption}* ([SVG](figures/{name}.svg))\n"


def _reading_label(r) -> str:
    if r["backlash_model"] == "none":
        return "none (rigid)"
    return f"{r['backlash_model']}, {r['play']}"


def load_tables(tables: Path) -> dict[str, pd.DataFrame]:
    """Every table the document reads, by name (the beyond stage's as ``beyond_<name>``)."""
    names = ["ledger", "paper_gains", "consistency", "engine_check", "closest_reading", "ga_distribution",
             "ga_runs", "convergence", "gain_distance", "bounds", "readings", "baselines", "baselines_summary", "best_known",
             "margins"]
    out = {n: pd.read_csv(tables / f"{n}.csv") for n in names}
    out["paper_gains"]["stable"] = out["paper_gains"]["stable"].astype(bool)
    return out | load_beyond(tables)


def load_beyond(tables: Path) -> dict[str, pd.DataFrame]:
    """The beyond stage's tables (:data:`study.report.beyond.TABLE_NAMES`) as ``beyond_<name>``."""
    from .beyond import TABLE_NAMES

    out = {f"beyond_{n}": pd.read_csv(Path(tables) / f"beyond_{n}.csv") for n in TABLE_NAMES if n != "config"}
    out["beyond_config"] = pd.read_csv(Path(tables) / "beyond_config.csv", dtype=str)
    return out


def _manifests(results: Path) -> dict[str, dict]:
    return {n: json.loads((results / n / "manifest.json").read_text()) for n in T.CAMPAIGNS}


def provenance(model: Model, results: Path, timings: pd.DataFrame) -> dict:
    """What produced the report: code, model, packages, machine, seeds, run times."""
    man = _manifests(results)
    return {
        "generated_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "code_version": code_version(), "model_file": model.path, "model_sha256": model.sha256,
        "model_fingerprint": model.fingerprint, "python": platform.python_version(),
        "packages": package_versions(), "machine": platform.platform(), "processor": platform.machine(),
        "cpu_count": os.cpu_count(),
        "campaigns": {n: {"runs": m["n_runs"], "seeds": m["grid"]["seeds"], "workers": m["workers"],
                          "code_version": m["code_version"], "settings": m["settings"], "grid": m["grid"]}
                      for n, m in man.items()},
        "stage_seconds": {r["stage"]: float(r["seconds"]) for _, r in timings.iterrows()},
    }


def _seed_text(seeds) -> str:
    s = sorted(seeds)
    return f"{s[0]}-{s[-1]}" if s == list(range(s[0], s[-1] + 1)) and len(s) > 1 else ", ".join(map(str, s))


def render_markdown(model: Model, t: dict[str, pd.DataFrame], prov: dict) -> str:
    """The whole report as markdown: the sections of :data:`SECTIONS`, in order."""
    return "\n".join(section(model, t, prov) for section in SECTIONS)


def _lines(*parts: str) -> str:
    """Parts of a section, one after the other (each ends a paragraph with its own newline)."""
    return "\n".join(parts)


def _ga_dist(t: dict, campaign: str) -> pd.DataFrame:
    """The GA distribution of one campaign, by variant."""
    dist = t["ga_distribution"]
    return dist[dist.campaign == campaign].set_index("variant")


def _ga_campaigns(t: dict) -> pd.DataFrame:
    """The GA distribution rows of the two GA readings (the campaigns of section 4.3)."""
    dist = t["ga_distribution"]
    return dist[dist.campaign.isin(["ga-haupt", "ga-matlab"])]


def title_section(model: Model, t: dict, prov: dict) -> str:
    """The title and the line that says where the report came from."""
    return _lines(
        "# [Re] Motion control of mechanical systems with backlash: a GA-tuned PI + PD speed controller\n",
        f"*Generated by `make report` on {prov['generated_utc']} from code version `{prov['code_version']}` "
        f"and `{Path(model.path).name}` (sha256 `{model.sha256[:12]}`). Do not edit: every number below is "
        "formatted from the tables in [`tables/`](tables/).*\n")


def summary_section(model: Model, t: dict, prov: dict) -> str:
    """The summary: the verdict counts and the three headline findings."""
    pub = published(model)
    L = t["ledger"]
    dist = t["ga_distribution"]
    cons = t["consistency"].set_index("case")
    ga_h = _ga_dist(t, "ga-haupt")
    counts = L["verdict"].value_counts()
    closest = t["closest_reading"]
    overall = closest[closest["variant"].astype(str).str.startswith("all")].iloc[0]
    S = ["## Summary\n"]
    add = S.append
    add(f"The paper tunes a PI speed controller with a PD compensator for a two-mass drive with {model.backlash_deg:g} "
        f"degree of gear backlash, by a genetic algorithm that minimises ITAE under an overshoot limit of "
        f"{T.paper_overshoot_limit_pct(model):g} %, and reports gains (Table 3), ITAE {pub['itae']:g}, "
        f"{pub['overshoot_pct']:g} % overshoot and a {pub['rise_time_s']:g} s rise time. We rebuilt the plant, "
        "the backlash (three models, switches located exactly), the actuator and four readings of the controller "
        "structure, and reran the GA over many seeds. Of the "
        f"{len(L)} claims of the ledger, {counts.get('reproduced', 0)} are reproduced, "
        f"{counts.get('not reproduced', 0)} are not and {counts.get('underspecified', 0)} are underspecified.\n")
    add(f"- Table 3's gains never give the paper's numbers: across every variant, backlash model, play reading and "
        f"horizon, the closest stable reading ({overall['variant'].split(': ')[1].rstrip(')')}, "
        f"{_reading_label(overall)}, {overall['horizon_s']:g} s) has ITAE {fmt(overall['itae'])}, overshoot "
        f"{fmt(overall['overshoot_pct'], '.2f')} % and rise time {fmt(overall['rise_time_s'], '.3f')} s.")
    gd_all = dist[dist.campaign.isin(["ga-haupt", "ga-matlab"])]
    if "pi" in ga_h.index:
        med, own = ga_h.loc["pi", "itae_median"], ga_h.loc["pi", "paper_gains_itae"]
        add(f"- The GA (Haupt reading) ends {'below' if med < own else 'above'} the ITAE of Table 3's own gains "
            f"({fmt(own, '.4f')} for the PI alone): its median over {int(ga_h.loc['pi', 'runs'])} seeds is "
            f"{fmt(med)} (bootstrap 95 % CI {fmt(ga_h.loc['pi', 'itae_ci_low'])}-"
            f"{fmt(ga_h.loc['pi', 'itae_ci_high'])}), with other gains. Across variants and GA readings, "
            f"{span(gd_all['share_below_paper_itae'].min(), gd_all['share_below_paper_itae'].max())} % of the runs "
            f"beat the paper's {pub['itae']:g}.")
    add(f"- The three published numbers hardly fit together: a second-order response with {pub['overshoot_pct']:g} % "
        f"overshoot and a {pub['rise_time_s']:g} s rise time has ITAE {fmt(cons.loc['second_order', 'itae'], '.3f')}, "
        f"{fmt(cons.loc['second_order', 'itae_vs_paper'], '.1f')} times the paper's.\n")
    return _lines(*S)


def ledger_section(model: Model, t: dict, prov: dict) -> str:
    """Section 1: the claim ledger, with the tolerances of its verdicts."""
    Ld = t["ledger"].copy()
    Ld["evidence"] = [f"[{e.lstrip('#')}]({e})" for e in Ld["evidence"]]
    Ld["verdict"] = [f"**{v}**" for v in Ld["verdict"]]
    R = T.RULES
    return _lines(
        '## 1. Claim ledger <a id="ledger"></a>\n',
        "Verdicts: *reproduced* (within the tolerance below), *not reproduced*, or *underspecified* (the paper "
        "does not say enough; the choice made and its effect are given). Tolerances against the paper's printed "
        f"numbers: ITAE {100 * R['Table 3 ITAE'].threshold:g} % relative, overshoot "
        f"{R['Fig. 4 overshoot'].threshold:g} percentage points, rise time {R['Fig. 4 rise time'].threshold:g} s. "
        "Table: [`tables/ledger.csv`](tables/ledger.csv).\n",
        md_table(Ld, {"claim": ("claim", ""), "paper_value": ("paper", ""), "reproduced": ("reproduced", ""),
                      "reading": ("reading", ""), "verdict": ("verdict", ""), "evidence": ("evidence", "")}) + "\n",
        "How each verdict is decided (`study.report.tables.RULES`): *reproduced* when the measure passes the "
        "threshold, *not reproduced* otherwise:\n",
        md_table(_rules_text(T.ledger_rules_table()), {"claim": ("claim", ""), "when": ("reproduced when", ""),
                                                       "why": ("why", "")}) + "\n")


def _rules_text(rules: pd.DataFrame) -> pd.DataFrame:
    """The ledger's rules with ``when``: the measure, the comparison and the threshold in words."""
    out = rules.copy()
    out["when"] = [m if op == "-" else f"{m} {op} {fmt(th, 'g')} {u}"
                   for m, op, th, u in zip(out["measure"], out["op"], out["threshold"], out["unit"])]
    return out


def claims_section(model: Model, t: dict, prov: dict) -> str:
    """Section 2: what the paper gives (Tables 1-3, Fig. 4), from the model file."""
    pub = published(model)
    P = model.plant
    g = model.published_gains
    ga = model.ga
    return _lines(
        "## 2. The original claims\n",
        "The paper (*Motion Control of Mechanical Systems with Backlash*; text in `shared/paper/`) models a motor and "
        "a load joined by an elastic shaft and a gear with backlash, driven through an actuator with a transport "
        "delay and a lag, with the motor speed fed back. It gives:\n",
        f"- Table 1: Jm {P.Jm:g} kg m², Jl {P.Jl:g} kg m², bm {P.bm:g} and bl {P.bl:g} N m s/rad, shaft stiffness "
        f"{P.k:g} N m/rad and damping {P.b:g} N m s/rad, delay {1e3 * P.Td:g} ms, lag {1e3 * P.Tc:g} ms;",
        f"- backlash {model.backlash_deg:g} degree; the controller `C(s) = kp + ki/s` with the compensator "
        "`P(s) = kp1 + kd1 s`, their connection shown only in a block diagram that the text does not carry;",
        f"- Table 2 (GA: population {ga['population']:g}, mutation rate {ga['mutation_rate']:g}, selection rate "
        f"{ga['selection_rate']:g}, {ga['generations']:g} generations, uniform mutation) "
        f"and Table 3: kp {g[0]:g}, ki {g[1]:g}, kp1 {g[2]:g}, kd1 {g[3]:g}, ITAE {pub['itae']:g};",
        f"- Fig. 4: overshoot {pub['overshoot_pct']:g} %, rise time about {pub['rise_time_s']:g} s, \"stable\" with "
        "\"negligible oscillation\".\n")


def methods_section(model: Model, t: dict, prov: dict) -> str:
    """Section 3: the plant, the engine, the GA, the baselines and the statistics."""
    ec = t["engine_check"]
    ec_itae = ec[ec.metric == "itae"]
    hs = prov["campaigns"]["ga-haupt"]
    s = hs["settings"]
    return _lines(
        '## 3. What was done <a id="methods"></a>\n',
        "- **Plant** (SPEC sections 2-6, `study/plant.py`): a CasADi symbolic hybrid model, two masses, the shaft, "
        "three backlash models (`none`, `deadzone`, `physical`: the play in series with the damped shaft), the delay "
        "and lag of the actuator, and four controller structures: `pi` (no compensator), `parallel` "
        "(`C e + P e`), `series` (`P C e`) and `feedback` (`C e - P wm`).",
        f"- **Simulation** (`study/kernel.py`, behind `study/engine.py`): exact per-mode step maps with every "
        f"backlash switch located in time; steps of {_steps_ms(model)}. Against the independent CasADi "
        f"event-driven integrator, the ITAE of Table 3's gains agrees to {fmt(ec_itae['rel_diff'].max(), '.1e')} relative or better "
        "([`tables/engine_check.csv`](tables/engine_check.csv)); the test suite checks the engine against a "
        "tight-tolerance `solve_ivp` oracle.",
        f"- **GA** (`study/ga.py`): Table 2's knobs read two ways, Haupt & Haupt's continuous GA (keep the best "
        f"half, rank-weighted pairing, blend crossover, uniform mutation of {s['mutation_rate']:g} of the genes) and "
        f"MATLAB `ga`'s defaults ({s['elite_count']} elites, crossover fraction {s['crossover_fraction']:g}, "
        f"scattered crossover, uniform mutation). Bounds kp [{s['lower'][0]:g}, {s['upper'][0]:g}], ki "
        f"[{s['lower'][1]:g}, {s['upper'][1]:g}], kp1 [{s['lower'][2]:g}, {s['upper'][2]:g}], kd1 "
        f"[{s['lower'][3]:g}, {s['upper'][3]:g}]; J = ITAE when stable with overshoot below the limit, a finite "
        f"penalty above any feasible J otherwise. Seeds {_seed_text(hs['seeds'])} per variant and reading.",
        "- **Baselines** (`study/optimizers.py`): SciPy differential evolution, multi-start Nelder-Mead, CMA-ES and "
        f"pymoo's GA at the same simulation budget, seeds {_seed_text(prov['campaigns']['baselines']['seeds'])} per "
        "optimiser and variant.",
        f"- **Statistics**: medians with percentile-bootstrap 95 % confidence intervals ({T.BOOTSTRAP_RESAMPLES} "
        "resamples, fixed seed), interquartile ranges, shares of runs.\n")


def results_section(model: Model, t: dict, prov: dict) -> str:
    """Section 4, "What was found": its subsections (:data:`RESULTS`) in order."""
    return _lines("## 4. What was found\n", *(sub(model, t) for sub in RESULTS))


def paper_gains_section(model: Model, t: dict) -> str:
    """4.1: Table 3's gains under every variant and backlash reading; the closest reading; the Fig. 4 figures."""
    pg = t["paper_gains"]
    at5 = pg[pg.horizon_s == model.horizon].copy()
    at5["reading"] = [_reading_label(r) for _, r in at5.iterrows()]
    cr = t["closest_reading"].copy()
    cr["reading"] = [_reading_label(r) for _, r in cr.iterrows()]
    hor = pg[(pg.backlash_model == "physical") & (pg.play == "total") & pg.stable]
    piv = hor.pivot(index="variant", columns="horizon_s", values="itae")
    S = ['### 4.1 What Table 3\'s gains do <a id="paper-gains"></a>\n',
         f"Table 3's gains in every variant and backlash reading, {model.horizon:g} s horizon "
         "([`tables/paper_gains.csv`](tables/paper_gains.csv) has the 2, 5 and 10 s horizons and every metric). "
         "*total*: the 1 degree is the total play (SPEC default, alpha = 0.5 deg); *half*: it is the half-play. "
         "ITAE is in rad s throughout (the error is a speed, rad/s).\n",
         md_table(at5, {"variant": ("variant", ""), "reading": ("backlash, play", ""), "stable": ("stable", ""),
                        "itae": ("ITAE", ".4f"), "overshoot_pct": ("overshoot %", ".2f"),
                        "rise_time_s": ("rise 10-90 % (s)", ".3f"), "time_to_r0_s": ("0-100 % (s)", ".3f"),
                        "settling_time_s": ("settling 2 % (s)", ".3f"), "n_switches": ("switches", ""),
                        "t_diverged_s": ("diverged at (s)", ".3f"), "distance": ("distance", ".3f")}) + "\n",
         "*distance*: the three relative errors against ITAE, overshoot and rise time combined "
         "(0 would be the paper's numbers). Closest reading per variant, over all horizons "
         "([`tables/closest_reading.csv`](tables/closest_reading.csv)):\n",
         md_table(cr, {"variant": ("variant", ""), "reading": ("backlash, play", ""), "horizon_s": ("horizon (s)", "g"),
                       "itae": ("ITAE", ".4f"), "overshoot_pct": ("overshoot %", ".2f"),
                       "rise_time_s": ("rise (s)", ".3f"), "distance": ("distance", ".3f")}) + "\n",
         "The horizon matters little once the response has settled (ITAE, physical, total play): " + "; ".join(
             f"{v}: " + ", ".join(f"{fmt(piv.loc[v, c], '.4f')} ({c:g} s)" for c in piv.columns) for v in piv.index)
         + ".\n"]
    for v in ("pi", "parallel", "feedback", "series"):
        lab = f"Fig. 4 reproduced for the {v} variant: load speed, motor speed, torques and backlash mode for " \
              f"Table 3's gains and the best-known optimum (physical backlash, total play)."
        S.append(figure(f"fig4_{v}", lab, anchor="fig4" if v == "pi" else None))
    return _lines(*S)


def consistency_section(model: Model, t: dict) -> str:
    """4.2: can the paper's ITAE, overshoot and rise time hold together (reference shapes, no plant)?"""
    pub = published(model)
    pg = t["paper_gains"]
    cons = t["consistency"].set_index("case")
    S = [f"### 4.2 Can ITAE {pub['itae']:g}, {pub['overshoot_pct']:g} % and {pub['rise_time_s']:g} s hold together? "
         '<a id="consistency"></a>\n',
         f"Whatever the plant, a response whose 10-90 % rise takes {pub['rise_time_s']:g} s keeps an error of at "
         f"least 0.1 r0 until then, so its ITAE is at least {fmt(cons.loc['bound', 'itae'], '.4f')}. Reference shapes "
         "with the paper's rise time and overshoot ([`tables/consistency.csv`](tables/consistency.csv)):\n",
         md_table(t["consistency"], {"case": ("case", ""), "shape": ("shape", ""),
                                     "overshoot_pct": ("overshoot %", ".2f"), "rise_time_s": ("rise (s)", ".3f"),
                                     "itae": ("ITAE", ".4f"), "itae_vs_paper": ("/ paper's ITAE", ".2f")}) + "\n",
         f"A smooth response with {pub['overshoot_pct']:g} % overshoot and a {pub['rise_time_s']:g} s rise has an "
         f"ITAE of about {fmt(cons.loc['second_order', 'itae'], '.3f')}; the paper's ITAE {pub['itae']:g} needs a "
         f"rise in about {fmt(cons.loc['second_order_at_paper_itae', 'rise_time_s'], '.3f')} s at that overshoot, and "
         f"even a straight ramp from 10 % at t = 0 has ITAE {fmt(cons.loc['ramp', 'itae'], '.4f')}."]
    pi_sim = pg[(pg.variant == "pi") & (pg.backlash_model == "physical") & (pg.play == "total")
                & (pg.horizon_s == model.horizon)]
    together = T.RULES["ITAE, overshoot and rise time together"]
    if not together.passes(float(cons.loc["second_order", "itae_vs_paper"]) - 1) and \
            float(cons.loc["ramp", "itae_vs_paper"]) > 1:
        S.append("The three numbers can hold together only for a response that jumps most of the way at once and "
                 "then creeps, faster than a ramp at the start and slower than any smooth response later.")
    else:
        S.append("A response of ordinary shape can carry the three numbers together.")
    if len(pi_sim):
        r = pi_sim.iloc[0]
        S.append(f"The simulated Table 3 response (pi, physical) rises in {fmt(r['rise_time_s'], '.3f')} s, "
                 f"{fmt(r['rise_time_s'] / pub['rise_time_s'], '.2f')} of the paper's rise time, with ITAE "
                 f"{fmt(r['itae'], '.4f')}.\n")
    S.append(figure("consistency", "The paper's overshoot and rise time (dotted lines) against second-order responses "
                    "and the simulated Table 3 response."))
    return _lines(*S)


def ga_section(model: Model, t: dict) -> str:
    """4.3: the GA rerun over the seeds, per variant and GA reading, against the paper's ITAE."""
    pub = published(model)
    gd = _ga_campaigns(t)
    ga_h, ga_m = _ga_dist(t, "ga-haupt"), _ga_dist(t, "ga-matlab")
    S = ['### 4.3 The GA, rerun <a id="ga-distribution"></a>\n',
         "Best ITAE of each seed (physical backlash, 1 deg total play, 5 s), per variant and GA reading "
         "([`tables/ga_distribution.csv`](tables/ga_distribution.csv), every run in "
         "[`tables/ga_runs.csv`](tables/ga_runs.csv)):\n",
         md_table(gd, {"variant": ("variant", ""), "ga": ("GA", ""), "runs": ("runs", ""),
                       "itae_median": ("median ITAE", ".5f"), "itae_ci_low": ("95 % CI low", ".5f"),
                       "itae_ci_high": ("95 % CI high", ".5f"), "itae_q25": ("Q1", ".5f"), "itae_q75": ("Q3", ".5f"),
                       "itae_min": ("min", ".5f"), "itae_max": ("max", ".5f"),
                       "overshoot_median": ("median overshoot %", ".2f"),
                       "feasible_share": (f"share overshoot < {T.paper_overshoot_limit_pct(model):g} %", ".2f"),
                       "share_below_paper_itae": (f"share below {pub['itae']:g}", ".2f"),
                       "paper_gains_itae": ("Table 3 gains' ITAE", ".4f"),
                       "median_gap_pct": ("median above best known %", ".1f")}) + "\n"]
    verdict = t["ledger"].set_index("claim")["verdict"].get("Table 3 gains are the GA's optimum", "")
    S.append(f"Where the paper falls: its ITAE {pub['itae']:g} lies above "
             f"{span(gd['share_below_paper_itae'].min(), gd['share_below_paper_itae'].max())} % of the runs, per variant "
             "and reading; the ITAE that Table 3's gains themselves give (same reading) lies above "
             f"{span(gd['share_below_paper_gains'].min(), gd['share_below_paper_gains'].max())} % of them. "
             + ("Table 3 is not where this GA ends, under either reading."
                if verdict == "not reproduced" else "A typical run of this GA ends no better than Table 3."))
    if "pi" in ga_h.index and "pi" in ga_m.index:
        hi = ga_m.loc["pi", "itae_median"] > ga_h.loc["pi", "itae_median"]
        S.append(f"The MATLAB-style reading lands {'higher' if hi else 'lower'} (pi: median "
                 f"{fmt(ga_m.loc['pi', 'itae_median'])} against {fmt(ga_h.loc['pi', 'itae_median'])} for Haupt's), with "
                 f"{fmt(ga_m.loc['pi', 'n_simulations_median'], '.0f')} distinct simulations per run against "
                 f"{fmt(ga_h.loc['pi', 'n_simulations_median'], '.0f')}"
                 + (": its elites and scattered crossover make the population collapse sooner.\n" if hi else ".\n"))
    S.append(figure("itae_distribution", "Best ITAE of each seed per variant and GA reading; the paper's ITAE (dashed), "
                    "the ITAE of Table 3's gains (solid) and the best known (dotted)."))
    S.append(figure("convergence", "Median and interquartile band of the best objective against generation.",
                    anchor="convergence"))
    return _lines(*S)


def gains_section(model: Model, t: dict) -> str:
    """4.4: how far the GA's gains are from Table 3's."""
    return _lines(
        '### 4.4 The gains <a id="gains"></a>\n',
        "Distance of the GA's gains from Table 3's, in decades (`log10(g / g_Table3)`, median over the seeds; pi "
        "ignores kp1 and kd1) ([`tables/gain_distance.csv`](tables/gain_distance.csv)):\n",
        md_table(t["gain_distance"], {"variant": ("variant", ""), "ga": ("GA", ""),
                                      "median_kp_ratio": ("kp / Table 3", ".2f"),
                                      "median_ki_ratio": ("ki / Table 3", ".2f"),
                                      "median_kp1_ratio": ("kp1 / Table 3", ".2f"),
                                      "median_kd1_ratio": ("kd1 / Table 3", ".2f"),
                                      "median_gain_distance_log10": ("RMS distance (decades)", ".2f"),
                                      "share_within_1p5x": ("share within 1.5x in every gain", ".2f")}) + "\n",
        figure("gains_pairs", "The GA's gains over the seeds, both readings; Table 3 as a star."))


def bounds_section(model: Model, t: dict) -> str:
    """4.5: the GA under bounds around Table 3 and five times wider."""
    pg = t["paper_gains"]
    S = ['### 4.5 Sensitivity to the search bounds <a id="bounds"></a>\n',
         "The paper gives no bounds. The Haupt GA under bounds held to Table 3 +-50 % (*tight*: can a GA near the "
         "paper's gains find the paper's ITAE?) and five times wider (*wide*), against the default bounds on the same "
         "seeds ([`tables/bounds.csv`](tables/bounds.csv)):\n",
         md_table(t["bounds"], {"bounds": ("bounds", ""), "variant": ("variant", ""), "lower": ("lower", ""),
                                "upper": ("upper", ""), "runs": ("runs", ""), "itae_median": ("median ITAE", ".5f"),
                                "itae_ci_low": ("CI low", ".5f"), "itae_ci_high": ("CI high", ".5f"),
                                "itae_min": ("min", ".5f"), "feasible_share": ("feasible", ".2f"),
                                "median_change_pct": ("vs default %", "+.1f")}) + "\n"]
    bt = t["bounds"][t["bounds"].bounds == "tight"].set_index("variant")
    own = pg[(pg.backlash_model == "physical") & (pg.play == "total") & (pg.horizon_s == model.horizon)]
    own = own.set_index("variant")["itae"]
    parts = [f"{v}: median {fmt(r.itae_median, '.4f')} against {fmt(own.get(v), '.4f')} for Table 3's gains"
             for v, r in bt.iterrows()]
    if parts:
        below = all(r.itae_median < own.get(v, np.inf) for v, r in bt.iterrows())
        S.append("Held within +-50 % of Table 3, the GA still ends " + ("below" if below else "near or above")
                 + " the ITAE of Table 3's own gains (" + "; ".join(parts) + "): "
                 + ("Table 3 is not the optimum even of a box around itself." if below else
                    "Table 3 is close to what a GA confined there finds.") + "\n")
    return _lines(*S)


def readings_section(model: Model, t: dict) -> str:
    """4.6: the GA under each backlash model and play reading."""
    return _lines(
        '### 4.6 Sensitivity to the backlash reading <a id="readings"></a>\n',
        "The paper's \"1 degree\" and its backlash block leave two choices open: the model (play in series with "
        "the damped shaft, or a deadzone on the twist) and whether 1 degree is the total play or the half-play. "
        "The Haupt GA for pi under each, on the same seeds ([`tables/readings.csv`](tables/readings.csv)):\n",
        md_table(t["readings"], {"variant": ("variant", ""), "backlash_model": ("backlash", ""), "play": ("play", ""),
                                 "runs": ("runs", ""), "itae_median": ("median ITAE", ".5f"),
                                 "itae_ci_low": ("CI low", ".5f"), "itae_ci_high": ("CI high", ".5f"),
                                 "itae_min": ("min", ".5f"), "feasible_share": ("feasible", ".2f"),
                                 "kp": ("kp", ".4g"), "ki": ("ki", ".4g"),
                                 "paper_gains_itae": ("Table 3 gains' ITAE", ".4f"),
                                 "median_change_pct": ("vs physical, total %", "+.1f")}) + "\n")


def _optimizer_label(r) -> str:
    """An optimiser of the baselines' summary for the text: the GA's reference row with its campaign."""
    return f"GA ({r['campaign']}, reference)" if bool(r["reference"]) else r["optimizer"]


def _stall_sentence(summary: pd.DataFrame) -> str:
    """Which optimiser stalls most often, pooled over the variants (``summary``: the baselines' summary with
    ``label``, the optimiser as the text names it)."""
    pooled = summary.groupby("label", sort=False)[["stalled", "runs"]].sum()
    pooled["share"] = pooled["stalled"] / pooled["runs"]
    each = "; ".join(f"{k} {int(r.stalled)} of {int(r.runs)} runs ({fmt(100 * r.share, '.0f')} %)"
                     for k, r in pooled.iterrows())
    top = pooled[pooled["share"] == pooled["share"].max()]
    if not len(top) or top["share"].iloc[0] == 0:
        return f"No run of any optimiser stalls on these seeds ({each}).\n"
    worst = " and ".join(top.index)
    return f"Pooled over the variants, {worst} stall{'s' if len(top) == 1 else ''} most often: {each}.\n"


def baselines_section(model: Model, t: dict) -> str:
    """4.7: the other optimisers over the seeds, the GA on the same seeds, and the best-known optimum per variant."""
    summary = t["baselines_summary"].copy()
    summary["label"] = [_optimizer_label(r) for _, r in summary.iterrows()]
    margin = fmt(100 * T.STALL_MARGIN, "g")
    return _lines(
        '### 4.7 Baselines and the best-known optimum <a id="baselines"></a>\n',
        f"Other optimisers at the GA's budget, seeds {_seed_text(t['baselines']['seed'].unique())} per optimiser and "
        "variant, beside the Haupt GA on the same seeds. A run *stalls* when it is infeasible or its ITAE ends more "
        f"than {margin} % above the best known of its variant (below; `study.report.tables.STALL_MARGIN`) "
        "([`tables/baselines_summary.csv`](tables/baselines_summary.csv), every run in "
        "[`tables/baselines.csv`](tables/baselines.csv)):\n",
        md_table(summary, {"variant": ("variant", ""), "label": ("optimiser", ""), "runs": ("runs", ""),
                           "itae_median": ("median ITAE", ".5f"), "itae_ci_low": ("95 % CI low", ".5f"),
                           "itae_ci_high": ("95 % CI high", ".5f"), "itae_min": ("min", ".5f"),
                           "itae_max": ("max", ".5f"), "feasible_share": ("feasible", ".2f"),
                           "stall_itae": (f"stalls above (best known + {margin} %)", ".5f"),
                           "stall_share": ("stall share", ".2f")}) + "\n",
        _stall_sentence(summary),
        "Best known per variant, over every run of every campaign "
        "([`tables/best_known.csv`](tables/best_known.csv)); these are the *reproduced optimum* of the Fig. 4 "
        f"reproductions ({IDLE_GAINS_NOTE}):\n",
        md_table(active_gains_only(t["best_known"]), {"variant": ("variant", ""), "itae": ("ITAE", ".6f"),
                                   "overshoot_pct": ("overshoot %", ".3f"), "rise_time_s": ("rise (s)", ".3f"),
                                   "kp": ("kp", ".5g"), "ki": ("ki", ".5g"), "kp1": ("kp1", ".5g"),
                                   "kd1": ("kd1", ".5g"), "campaign": ("found by", ""),
                                   "optimizer": ("optimiser", ""), "seed": ("seed", "")}) + "\n")


def margins_section(model: Model, t: dict) -> str:
    """4.8: the contact loop's margins (Pade(5)), Bode and Nyquist."""
    m = t["margins"].copy()
    m["gains"] = m["gains_source"].map({"table3": "Table 3", "best_known": "best known"})
    S = ['### 4.8 Stability and margins <a id="margins"></a>\n',
         "The loop with the gear in contact, the delay by a Pade(5) approximant, broken at the motor-speed "
         "measurement ([`tables/margins.csv`](tables/margins.csv)):\n",
         md_table(m, {"variant": ("variant", ""), "gains": ("gains", ""), "stable_linear": ("stable", ""),
                      "max_real_pole": ("max Re(pole) (1/s)", ".3g"), "gain_margin_db": ("gain margin (dB)", ".2f"),
                      "phase_margin_deg": ("phase margin (deg)", ".1f"),
                      "gain_crossover_rad_s": ("crossover (rad/s)", ".1f"),
                      "delay_margin_s": ("delay margin (s)", ".2e")}) + "\n"]
    mb = m[m.gains_source == "best_known"]
    if len(mb):
        S.append("Minimising ITAE on the load speed leaves the contact loop with little margin: the best-known optima "
                 "have phase margins of " + ", ".join(f"{fmt(r.phase_margin_deg, '.1f')} deg ({r.variant})"
                                                       for r in mb.itertuples())
                 + " and gain margins of " + ", ".join(f"{fmt(r.gain_margin_db, '.2f')} dB ({r.variant})"
                                                        for r in mb.itertuples())
                 + ". The objective does not see the motor speed ringing in the contact loop.\n")
    S.append(figure("bode", "Bode plot of the loop gain with the margins marked."))
    S.append(figure("nyquist", "Nyquist plot of the loop gain near -1."))
    return _lines(*S)


def obstacles_section(model: Model, t: dict, prov: dict) -> str:
    """Section 6: what the paper leaves open, the choice made, and where its effect is measured."""
    obstacles = pd.DataFrame([
        ("how C and P are connected (the block diagram is not in the text)",
         "four variants, all reported", "[4.1](#paper-gains), [4.3](#ga-distribution)"),
        ("where the backlash sits; deadzone or play in series with the shaft",
         f"`{model.backlash_model}` by default, `deadzone` and `none` reported", "[4.1](#paper-gains), [4.6](#readings)"),
        ("1 degree: total play or half-play", "total play by default, half-play reported",
         "[4.1](#paper-gains), [4.6](#readings)"),
        ("horizon of the ITAE", f"{model.horizon:g} s; 2 and 10 s reported", "[4.1](#paper-gains)"),
        ("the rise-time definition", "10-90 % (SPEC); 0-100 % reported", "[4.1](#paper-gains)"),
        ("GA selection, crossover, elitism", "Haupt & Haupt by default; MATLAB `ga` defaults reported",
         "[4.3](#ga-distribution)"),
        ("search bounds and initial population", "bounds above, uniform start; Table 3 +-50 % and 5x wider reported",
         "[4.5](#bounds)"),
        ("handling of infeasible or unstable candidates", "finite penalties above any feasible ITAE", "[3](#methods)"),
        ("solver and step of Simulink", f"exact switching, steps of {_steps_ms(model)}", "[3](#methods)"),
    ], columns=["open point", "choice", "measured in"])
    return _lines('## 6. Obstacles: what the paper leaves open, and what was chosen <a id="obstacles"></a>\n',
                  md_table(obstacles, {c: (c, "") for c in obstacles.columns}) + "\n")


def provenance_section(model: Model, t: dict, prov: dict) -> str:
    """Section 7: code, model, packages, machine, campaigns and the stages' wall times."""
    S = ['## 7. Provenance <a id="provenance"></a>\n',
         f"- code version `{prov['code_version']}`; model `{Path(model.path).name}` sha256 `{prov['model_sha256']}`",
         f"- Python {prov['python']} on {prov['machine']} ({prov['processor']}, {prov['cpu_count']} cores)",
         "- packages: " + ", ".join(f"{k} {v}" for k, v in prov["packages"].items() if v)]
    for name, c in prov["campaigns"].items():
        S.append(f"- campaign `{name}` ({T.CAMPAIGNS[name]}): {c['runs']} runs, seeds {_seed_text(c['seeds'])}, "
                 f"optimisers {', '.join(c['grid']['optimizers'])}, variants {', '.join(c['grid']['variants'])}, "
                 f"{c['workers']} workers, code `{c['code_version']}`")
    if prov["stage_seconds"]:
        S.append("- wall time of the stages that built these files (s): " + ", ".join(
            f"{k} {v:.1f}" for k, v in prov["stage_seconds"].items())
            + f"; total {sum(prov['stage_seconds'].values()):.1f}")
    S.append("\nRebuild everything with `make report`; the tables are in [`tables/`](tables/), the figures in "
             "[`figures/`](figures/) as PNG and SVG, the campaigns' raw runs in `results/report/`.\n")
    return _lines(*S)


# -- section 5: beyond the paper (the tables of study/report/beyond.py) -----------------------------------------

MARGIN_AGREEMENT_DEG = 0.01  # exact-delay and Pade(5) phase margins "agree" when within this, deg
FRONT_PHRASE = {"overshoot": "an overshoot", "delay-margin": "a delay margin"}  # "at ... at least as good"


def _set_labels(df: pd.DataFrame) -> list[str]:
    """``variant, Table 3`` / ``variant, optimum`` for each row of a beyond table."""
    return [f"{v}, {B.SET_LABELS[g]}" for v, g in zip(df["variant"], df["gains"])]


def _with_labels(df: pd.DataFrame) -> pd.DataFrame:
    out = df.copy()
    out.insert(0, "set", _set_labels(df))
    return out


def _pct(x, spec: str = ".1f") -> str:
    """A share (0-1) as a percentage."""
    return fmt(100 * x, spec) + " %"


def _config(t: dict) -> pd.Series:
    return t["beyond_config"].set_index("name")["value"]


def beyond_section(model: Model, t: dict[str, pd.DataFrame], prov: dict) -> str:
    """Section 5, "Beyond the paper": margins, limit cycles, robustness, robust and multi-objective tuning, load steps."""
    return "\n".join([_beyond_intro(model, t, prov), _beyond_margins(t), _beyond_limit_cycles(model, t),
                      _beyond_robustness(model, t), _beyond_tuning(t, prov), _beyond_load(model, t)])


def _beyond_intro(model: Model, t: dict, prov: dict) -> str:
    m = t["margins"]
    left_out = sorted(set(m.loc[(m.gains_source == "table3") & ~m["stable_linear"].astype(bool), "variant"])
                      - set(B.VARIANTS))
    sec = prov["stage_seconds"].get("beyond")
    sets = _with_labels(t["beyond_gain_sets"])
    return "\n".join([
        '## 5. Beyond the paper <a id="beyond"></a>\n',
        "The paper judges its controller from one step response of one nominal plant. An engineer deciding whether "
        "to put these gains on a geared drive asks four more questions: will the backlash make the loop oscillate "
        "forever, does the tuning survive the real plant, can a GA tune for that directly, and does the speed hold "
        "when the load pushes back. Each is answered for Table 3's gains and for each variant's reproduced optimum "
        "(the best-known gains of [4.7](#baselines)), under the variants " + ", ".join(B.VARIANTS)
        + (f" ({', '.join(left_out)} left out: Table 3's gains make its contact loop unstable, [4.8](#margins))"
           if left_out else "")
        + f", with the model's backlash ({model.backlash_model}, {model.backlash_deg:g} deg) and horizon "
        f"({model.horizon:g} s) unless said otherwise. Sizes, seeds and budgets: "
        "[`tables/beyond_config.csv`](tables/beyond_config.csv)"
        + (f"; the stage ran in {sec:.0f} s" if sec is not None else "") + f" ({IDLE_GAINS_NOTE}).\n",
        md_table(active_gains_only(sets), {"set": ("gain set", ""), "kp": ("kp", ".5g"), "ki": ("ki", ".5g"), "kp1": ("kp1", ".5g"),
                        "kd1": ("kd1", ".5g")}) + "\n"])


def _beyond_margins(t: dict) -> str:
    m = _with_labels(t["beyond_margins"])
    ok = m[m["stable_linear"].astype(bool)]
    S = ['### 5.1 Margins with the delay exact <a id="beyond-margins"></a>\n',
         "The contact loop broken at the motor-speed measurement, with the delay exact in the frequency response "
         "(`exp(-j w Td)` as python-control frequency-response data, `study/frequency.py`), beside the Pade(5) state "
         "space of [4.8](#margins); Ms is the sensitivity peak, max |1/(1 + L)| "
         "([`tables/beyond_margins.csv`](tables/beyond_margins.csv)):\n",
         md_table(m, {"set": ("gain set", ""), "stable_linear": ("stable", ""),
                      "phase_margin_deg": ("PM exact (deg)", ".4f"), "phase_margin_deg_pade": ("PM Pade(5) (deg)", ".4f"),
                      "gain_margin_db": ("GM exact (dB)", ".4f"), "gain_margin_db_pade": ("GM Pade(5) (dB)", ".4f"),
                      "gain_crossover_rad_s": ("crossover (rad/s)", ".1f"),
                      "delay_margin_s": ("delay margin (s)", ".3e"), "sensitivity_peak": ("Ms", ".3g"),
                      "sensitivity_peak_rad_s": ("Ms at (rad/s)", ".1f")}) + "\n"]
    if len(ok):
        dpm, dgm = ok["phase_margin_diff_deg"].abs().max(), ok["gain_margin_diff_db"].abs().max()
        agree = dpm <= MARGIN_AGREEMENT_DEG
        S.append(("The two agree" if agree else "The two differ") + f": the phase margins by at most {fmt(dpm, '.1e')} "
                 f"deg, the gain margins by {fmt(dgm, '.1e')} dB"
                 + (", so the Pade-based margins of the report stand. " if agree else ". ")
                 + f"The sensitivity peaks, {fmt(ok['sensitivity_peak'].min(), '.3g')} to "
                 f"{fmt(ok['sensitivity_peak'].max(), '.3g')}, say how close each loop passes to -1.\n")
    return "\n".join(S)


def _cycle_text(r) -> str:
    """What the simulation shows and what the describing function predicts, for one row of beyond_limit_cycles."""
    if r["simulated_sustained"]:
        sim = (f"a sustained cycle of {fmt(r['simulated_amplitude_rad'], '.3g')} rad at "
               f"{fmt(r['simulated_frequency_rad_s'], '.1f')} rad/s")
    else:
        sim = "divergence" if r["diverged"] else "no sustained cycle"
    if r["n_predicted_stable"]:
        pred = (f"predicted: {fmt(r['predicted_amplitude_rad'], '.3g')} rad at "
                f"{fmt(r['predicted_frequency_rad_s'], '.1f')} rad/s")
    else:
        pred = "none predicted" + (f", {int(r['n_predicted'])} unstable" if r["n_predicted"] else "")
    return f"{sim} ({pred})"


def _map_text(model: Model, t: dict) -> str:
    """Per mapped variant: the cells of each class, the agreement where both see a cycle, the marked sets' place."""
    lm, sets = t["beyond_limit_cycle_map"], t["beyond_gain_sets"]
    parts = []
    for v, d in lm.groupby("variant", sort=False):
        counts = d["class"].value_counts()
        txt = f"{v}: " + ", ".join(f"{counts.get(c, 0)} {c}" for c in lc.MAP_CLASSES) + f" of {len(d)} cells"
        both = d[d["class"] == "both"]
        if len(both):
            fe = 100 * (both["predicted_frequency_rad_s"] / both["simulated_frequency_rad_s"] - 1)
            ae = 100 * (both["predicted_amplitude_rad"] / both["simulated_amplitude_rad"] - 1)
            txt += (f"; where both see a cycle the predicted frequency is {fmt(fe.min(), '+.2f')} to "
                    f"{fmt(fe.max(), '+.2f')} % and the amplitude {fmt(ae.min(), '+.1f')} to {fmt(ae.max(), '+.1f')} % "
                    "off the simulated one")
        opt = sets[(sets.variant == v) & (sets.gains == B.OPTIMUM)]
        for r in opt.itertuples():
            inside = d["kp"].min() <= r.kp <= d["kp"].max() and d["ki"].min() <= r.ki <= d["ki"].max()
            if not inside:
                txt += f"; its optimum (kp {fmt(r.kp, '.3g')}, ki {fmt(r.ki, '.3g')}) lies outside the map"
        parts.append(txt)
    lo, hi = lc.MAP_SPAN
    size = int(np.sqrt(len(lm) / max(lm["variant"].nunique(), 1)))
    return (f"The (kp, ki) maps ({size} x {size} points, {lo:g} to {hi:g} times Table 3's, log-spaced; kp1 and kd1 "
            "at Table 3's; [`tables/beyond_limit_cycle_map.csv`](tables/beyond_limit_cycle_map.csv)): "
            + "; ".join(parts) + ".\n")


def _beyond_limit_cycles(model: Model, t: dict) -> str:
    c = _config(t)
    lcy = _with_labels(t["beyond_limit_cycles"])
    t3 = lcy[lcy["gains"] == B.TABLE3]
    oscillating = T.oscillating_variants(t["beyond_limit_cycles"])
    holds = t["ledger"].set_index("claim")["verdict"].get(T.LIMIT_CYCLE_CLAIM) == T.REPRODUCED
    S = ['### 5.2 Limit cycles <a id="limit-cycles"></a>\n',
         "*Will the backlash make the loop oscillate forever?* The describing function is the dual-input (biased) one "
         "of the dead zone on the twist `theta_d` across the play: at a steady speed the shaft carries the load's "
         "damping torque `bl r0`, so the gear rests on one edge of the play, and the bias is set so that the mean "
         "transmitted torque is that torque (`study/limit_cycle.py`). The linear part is the loop as the dead zone "
         "sees it, `G(jw)`, with the delay exact; harmonic balance `1 + N(A) G(jw) = 0` at each phase crossover gives "
         "the cycles, Loeb's criterion their stability. The physical model (play in series with the damped shaft) is "
         "analysed with the same describing function. Each prediction is checked by a "
         f"{c['lc_horizon_s']} s exact simulation of the step from rest, measured on its last {c['lc_window_s']} s: "
         f"*sustained* when the backlash keeps switching mode in each of {lc.WINDOW_PARTS} parts of that window "
         "([`tables/beyond_limit_cycles.csv`](tables/beyond_limit_cycles.csv); amplitudes are half the peak-to-peak "
         "twist, rad):\n",
         md_table(lcy, {"set": ("gain set", ""), "n_predicted": ("cycles predicted", ""),
                        "n_predicted_stable": ("stable", ""), "predicted_frequency_rad_s": ("predicted (rad/s)", ".2f"),
                        "predicted_amplitude_rad": ("predicted amplitude (rad)", ".3e"),
                        "simulated_sustained": ("sustained", ""), "simulated_frequency_rad_s": ("simulated (rad/s)", ".2f"),
                        "simulated_amplitude_rad": ("simulated amplitude (rad)", ".3e"), "class": ("verdict", ""),
                        "frequency_error_pct": ("frequency error %", "+.2f"),
                        "amplitude_error_pct": ("amplitude error %", "+.1f")}) + "\n",
         f"Table 3's gains at {model.backlash_deg:g} deg: " + "; ".join(
             f"{r['variant']}: {_cycle_text(r)}" for _, r in t3.iterrows()) + ". "
         + ("The paper's \"negligible oscillation, which indicates system stability\" holds in this sense: no limit "
            "cycle persists under any of these variants, the oscillation dies out (though the contact loop rings, "
            "[5.1](#beyond-margins))." if not oscillating else
            "The paper's \"negligible oscillation\" does not hold under " + ", ".join(
                f"{v} ({how})" for v, how in oscillating.items())
            + (": the backlash keeps the loop in a permanent limit cycle." if "sustained limit cycle" in oscillating.values()
               else "."))
         + f" Ledger verdict ([1](#ledger)): {'reproduced' if holds else 'not reproduced'}.\n",
         _map_text(model, t),
         "Where the describing function fails: (1) it assumes a near-sinusoidal twist about a slowly varying bias, "
         "and a one-sided rattle is clipped at the edge for part of its period (the amplitude errors above); "
         "(2) Loeb's criterion is local and says nothing of the basin: a stable cycle whose basin the step from rest "
         "(which starts in the middle of the play) misses is *predicted only*; (3) when the loop with the gear out of "
         "mesh is itself unstable, the crossing near the resonance is gone and nothing is predicted while the "
         "simulation diverges or cycles (*simulated only* or neither).\n"]
    for v in B.FULL.map_variants:
        if v in set(t["beyond_limit_cycle_map"]["variant"]):
            S.append(figure(f"beyond_limit_cycle_map_{v}", f"Limit cycles over (kp, ki), {v}: describing function "
                            "and simulation; Table 3's gains (star) and the optimum marked."))
    label, _ = B.describing_function_case(t["beyond_gain_sets"], t["beyond_limit_cycle_map"])
    S.append(figure("beyond_describing_function", f"G(jw) (delay exact) against -1/N(A) of the biased dead zone, "
                    f"{label}; predicted cycles where they meet."))
    return "\n".join(S)


def _limit_text(x, stop: float) -> str:
    return f"held to {stop:g}" if x == np.inf else fmt(x, ".3f")


def _limit_sentence(bl: pd.DataFrame, start: float, stop: float) -> str:
    held = bl[bl["limit_backlash_deg"] == np.inf]
    lost = bl[bl["limit_backlash_deg"] < np.inf]
    if not len(lost):
        return f"No gain set breaks the limit anywhere from {start:g} to {stop:g} deg.\n"
    return ("The limit is lost at " + ", ".join(f"{fmt(r.limit_backlash_deg, '.2f')} deg ({r.set})" for r in lost.itertuples())
            + (f"; {len(held)} of the sets hold it to {stop:g} deg" if len(held) else "") + ".\n")


def _sweep_ranges(ps: pd.DataFrame) -> pd.DataFrame:
    """Per swept parameter and gain set: the factors at which the set is stable and meets the limit."""
    rows = []
    for (p, v, g), d in ps.groupby(["parameter", "variant", "gains"], sort=False):
        good = d[d["stable"].astype(bool) & d[MEETS].astype(bool)]["factor"]
        rows.append({"parameter": p, "set": f"{v}, {B.SET_LABELS[g]}", "points": len(d), "good": len(good),
                     "lowest": good.min() if len(good) else math.nan, "highest": good.max() if len(good) else math.nan})
    return pd.DataFrame(rows)


def _beyond_robustness(model: Model, t: dict) -> str:
    c = _config(t)
    start, stop, step = (float(x) for x in c["backlash_sweep"].split(","))
    lo, hi, n = c["plant_factors"].split(",")
    bl = _with_labels(t["beyond_backlash_limit"])
    bl["limit"] = [_limit_text(x, stop) for x in bl["limit_backlash_deg"]]
    mcs = _with_labels(t["beyond_monte_carlo_summary"])
    limit = overshoot_limit_pct(model)
    pi3 = mcs[(mcs.variant == B.TUNING_VARIANT) & (mcs.gains == B.TABLE3)]
    S = ['### 5.3 Robustness <a id="robustness"></a>\n',
         f"*Does the tuning survive the real plant?* The backlash from {start:g} to {stop:g} deg in steps of {step:g}, "
         f"and the backlash at which each gain set first breaks the {limit:g} % overshoot limit, refined by Brent's "
         "method on the sweep's bracket ([`tables/beyond_backlash_sweep.csv`](tables/beyond_backlash_sweep.csv), "
         "[`tables/beyond_backlash_limit.csv`](tables/beyond_backlash_limit.csv)):\n",
         md_table(bl, {"set": ("gain set", ""), "overshoot_at_model_pct": (f"overshoot at {model.backlash_deg:g} deg %", ".2f"),
                       "limit": ("limit lost at (deg)", "")}) + "\n",
         _limit_sentence(bl, start, stop),
         figure("beyond_backlash_sweep", "Overshoot and ITAE against the backlash size; the limit lost where dotted."),
         f"Jl/Jm (at a fixed total inertia), the shaft stiffness k and the delay Td, each from {lo.strip()} to "
         f"{hi.strip()} times Table 1's ({n.strip()} points, log-spaced): the range of factors over which each set "
         "stays stable and within the limit "
         "([`tables/beyond_plant_sweeps.csv`](tables/beyond_plant_sweeps.csv)):\n",
         md_table(_sweep_ranges(t["beyond_plant_sweeps"]),
                  {"parameter": ("parameter", ""), "set": ("gain set", ""), "good": ("points stable and within", ""),
                   "points": ("of", ""), "lowest": ("lowest factor", ".3g"), "highest": ("highest factor", ".3g")}) + "\n"]
    for p in B.PLANT_SWEEPS:
        col = p.replace("-", "_")
        S.append(figure(f"beyond_sweep_{col}", f"Overshoot and ITAE against {p} (hollow: linearised loop unstable)."))
    S.append(figure("beyond_backlash_gain_map", f"Overshoot of {B.TUNING_VARIANT} with Table 3's gains over the "
                    "backlash and a common scale of the gains; the limit contour in red "
                    "([`tables/beyond_backlash_gain_map.csv`](tables/beyond_backlash_gain_map.csv))."))
    S.append(f"A Monte Carlo of Table 1: {c['mc_samples']} plants, each parameter drawn uniformly within "
             f"+-{100 * float(c['mc_spread']):g} % of Table 1's, seed {c['mc_seed']} (the same plants for every gain "
             "set; bit-identical for any number of workers) "
             "([`tables/beyond_monte_carlo.csv`](tables/beyond_monte_carlo.csv), summary in "
             "[`tables/beyond_monte_carlo_summary.csv`](tables/beyond_monte_carlo_summary.csv); worst ITAE over the "
             "samples that are stable and within the limit):\n")
    S.append(md_table(mcs, {"set": ("gain set", ""), "share_meets_limit": ("within limit", ".3f"),
                            "share_stable": ("stable", ".3f"), "share_meets_and_stable": ("both", ".3f"),
                            "share_diverged": ("diverged", ".3f"), "itae_median": ("median ITAE", ".4f"),
                            "itae_p95": ("95th pct ITAE", ".4f"), "itae_worst_ok": ("worst ITAE (both)", ".4f"),
                            "overshoot_max_pct": ("max overshoot %", ".1f")}) + "\n")
    if len(pi3):
        r = pi3.iloc[0]
        best = mcs.loc[mcs["share_meets_and_stable"].idxmax()]
        gap = mcs["share_meets_limit"] - mcs["share_meets_and_stable"]
        S.append(f"Table 3's gains ({B.TUNING_VARIANT}) stay stable and within the limit on "
                 f"{_pct(r['share_meets_and_stable'])} of the plants; the most robust set here is {best['set']} "
                 f"({_pct(best['share_meets_and_stable'])}). Between {_pct(gap.min())} and {_pct(gap.max())} of the "
                 "plants, per set, meet the limit over the step although their linearised contact loop is unstable "
                 "(SPEC's `stable` is that linear test): over the horizon their simulated response neither diverges nor "
                 "breaks the limit.\n")
    for v in B.VARIANTS:
        S.append(figure(f"beyond_monte_carlo_{v}", f"Monte Carlo of Table 1, {v}: ITAE, overshoot and settling time."))
    return "\n".join(S)


def _beyond_tuning(t: dict, prov: dict) -> str:
    c = _config(t)
    rt_ = t["beyond_robust_tuning"]
    mc = t["beyond_margin_cost"]
    pts = t["beyond_pareto_points"].copy()
    front = t["beyond_pareto_front"]
    camp = prov["campaigns"]["ga-haupt"]["settings"]
    v = rt_["variant"].iloc[0]
    S = ['### 5.4 Robust and multi-objective tuning <a id="robust-tuning"></a>\n',
         f"*Can a GA tune for that directly?* On {v}, with small budgets so that the stage stays short: each GA has a "
         f"population of {c['ga_population']} for {c['ga_generations']} generations (seed {c['ga_seed']}; the "
         f"campaigns of section 4 use {camp['population']} for {camp['generations']}). The robust GA's objective is "
         f"the mean (or the worst) ITAE over {c['n_tune']} plants drawn as in the Monte Carlo (seed "
         f"{c['tuning_seed']}), with the overshoot limit on every one of them; nominal tuning uses Table 1 alone. "
         f"All are judged on {c['n_holdout']} fresh plants (seed {c['holdout_seed']}) "
         f"([`tables/beyond_robust_tuning.csv`](tables/beyond_robust_tuning.csv); {IDLE_GAINS_NOTE}):\n",
         md_table(active_gains_only(rt_), {"name": ("tuning", ""), "kp": ("kp", ".4g"), "ki": ("ki", ".4g"), "kp1": ("kp1", ".4g"),
                        "kd1": ("kd1", ".4g"), "share_stable": ("held-out stable", ".3f"),
                        "share_feasible": ("held-out feasible", ".3f"), "itae_mean": ("mean ITAE", ".4f"),
                        "itae_worst": ("worst ITAE", ".4f"), "overshoot_pct_worst": ("worst overshoot %", ".2f"),
                        "n_simulations": ("simulations", "")}) + "\n"]
    r = rt_.set_index("name")
    if {"nominal", "robust-mean"} <= set(r.index):
        a, b = r.loc["robust-mean"], r.loc["nominal"]
        S.append(f"What robust tuning buys on the held-out plants: {_pct(a['share_feasible'])} of them stable and "
                 f"within the limit with the mean-ITAE robust gains, against {_pct(b['share_feasible'])} with the "
                 f"nominal GA's at the same budget"
                 + (f" and {_pct(r.loc['optimum', 'share_feasible'])} with the campaign optimum"
                    if "optimum" in r.index else "")
                 + f"; the price is a mean ITAE of {fmt(a['itae_mean'], '.4f')} against {fmt(b['itae_mean'], '.4f')} "
                 "(over the stable plants).\n")
    S.append("Margins as constraints: the ITAE optimum at the same budget under a phase-margin, gain-margin or "
             "sensitivity-peak limit of the contact loop (Pade(5) margins, which agree with the exact delay, "
             "[5.1](#beyond-margins)) ([`tables/beyond_margin_cost.csv`](tables/beyond_margin_cost.csv)):\n")
    S.append(md_table(mc, {"constraint": ("constraint", ""), "feasible": ("feasible", ""), "itae": ("ITAE", ".4f"),
                           "itae_cost_pct": ("ITAE cost %", "+.0f"), "overshoot_pct": ("overshoot %", ".2f"),
                           "phase_margin_deg": ("PM (deg)", ".1f"), "gain_margin_db": ("GM (dB)", ".2f"),
                           "sensitivity_peak": ("Ms", ".2f"), "delay_margin_s": ("delay margin (s)", ".2e")}) + "\n")
    pm = mc[mc["name"] == B.CONSTRAINED_POINT]
    if len(pm):
        S.append(f"{B.CONSTRAINED_POINT} costs {fmt(pm['itae_cost_pct'].iloc[0], '+.0f')} % ITAE against the "
                 f"unconstrained run and multiplies the delay margin by "
                 f"{fmt(pm['delay_margin_s'].iloc[0] / mc.loc[mc.name == 'unconstrained', 'delay_margin_s'].iloc[0], '.1f')}.\n")
    S.append(f"Pareto fronts by pymoo's NSGA-II (population {c['pareto_population']}, {c['pareto_generations']} "
             f"generations, seed {c['pareto_seed']}, the GA's bounds): ITAE against overshoot (no limit imposed) "
             "and against the delay margin of the contact loop (limit imposed); every feasible gain set evaluated "
             "counts, and the named sets are placed on them "
             "([`tables/beyond_pareto_front.csv`](tables/beyond_pareto_front.csv), "
             "[`tables/beyond_pareto_points.csv`](tables/beyond_pareto_points.csv)):\n")
    pts["against"] = pts["front"]
    S.append(md_table(pts, {"against": ("front", ""), "name": ("gain set", ""), "itae": ("ITAE", ".4f"),
                            "overshoot_pct": ("overshoot %", ".2f"), "delay_margin_s": ("delay margin (s)", ".2e"),
                            "dominated": ("dominated", ""), "n_dominating": ("by points", ""),
                            "itae_gap_pct": ("ITAE gap to the front %", ".1f")}) + "\n")
    sizes = front.groupby("front", sort=False).size()
    S.append("Front sizes: " + ", ".join(f"{k} {int(n)} points" for k, n in sizes.items()) + ". " + _pareto_text(pts) + "\n")
    S.append(figure("beyond_pareto_overshoot", "ITAE against overshoot: the NSGA-II front and the named gain sets."))
    S.append(figure("beyond_pareto_delay_margin", "ITAE against the delay margin of the contact loop."))
    return "\n".join(S)


def _pareto_text(pts: pd.DataFrame) -> str:
    """Which named sets the fronts dominate, and which lie beyond them (the front's budget did not reach them)."""
    out = []
    for against, d in pts.groupby("front", sort=False):
        dom = d[d["dominated"].astype(bool)]
        beyond = d[~d["dominated"].astype(bool) & (d["itae_gap_pct"] < 0)]
        txt = f"Against {against}: " + ("; ".join(
            f"{r.name} is dominated (the front reaches {fmt(r.itae_gap_pct, '.1f')} % less ITAE at {FRONT_PHRASE[against]} at "
            "least as good)" for r in dom.itertuples()) or "no named set is dominated")
        if len(beyond):
            txt += "; " + "; ".join(f"{r.name} lies below the front ({fmt(-r.itae_gap_pct, '.1f')} % less ITAE than "
                                    f"any front point at {FRONT_PHRASE[against]} at least as good)"
                                    for r in beyond.itertuples())
            txt += ": NSGA-II's small budget does not reach it"
        out.append(txt + ".")
    return " ".join(out)


def _beyond_load(model: Model, t: dict) -> str:
    c = _config(t)
    ls = _with_labels(t["beyond_load_step"])
    step, steady = float(c["load_step_nm"]), float(c["steady_torque_nm"])
    peak = ls["peak_motor_torque_nm"]
    unrecovered = list(ls.loc[~np.isfinite(ls["recovery_time_s"]), "set"])
    return "\n".join([
        '### 5.5 Disturbance rejection <a id="load-step"></a>\n',
        f"*Does the speed hold when the load pushes back?* A load-torque step of {step:g} N m against the motion at "
        f"{c['load_step_time_s']} s (SPEC section 9, `--load-step {step:g} --load-step-time {c['load_step_time_s']}`): "
        f"{fmt(step / steady, '.2g')} times the motor's steady torque `(bm + bl) r0` ({fmt(steady, '.3g')} N m) and "
        f"{fmt(100 * step / peak.max(), '.2g')} to {fmt(100 * step / peak.min(), '.2g')} % of the peak motor torque of "
        "the responses. The dip of "
        "`wl` below r0, the time from the step until it stays within 2 %, and the IAE after the step "
        "([`tables/beyond_load_step.csv`](tables/beyond_load_step.csv)):\n",
        md_table(ls, {"set": ("gain set", ""), "load_dip_pct": ("dip %", ".2f"), "load_dip_time_s": ("dip at (s)", ".3f"),
                      "recovery_time_s": ("recovery (s)", ".3f"), "iae_load": ("IAE after (rad)", ".4f"),
                      "itae": ("ITAE (rad s)", ".4f"), "peak_motor_torque_nm": ("peak Tm (N m)", ".1f")}) + "\n",
        f"The dip spans {fmt(ls['load_dip_pct'].min(), '.2f')} to {fmt(ls['load_dip_pct'].max(), '.2f')} %, the "
        f"recovery {fmt(ls['recovery_time_s'].min(), '.3f')} to {fmt(ls['recovery_time_s'].max(), '.3f')} s"
        + (f"; no return to within 2 % before the horizon for {'; '.join(unrecovered)}." if unrecovered
           else "; every set comes back to within 2 % before the horizon.") + "\n",
        figure("beyond_load_step", "The load speed around the load-torque step."),
    ])


# the report's sections in order, each ``(model, tables, provenance) -> markdown``; section 4's subsections
SECTIONS = (title_section, summary_section, ledger_section, claims_section, methods_section, results_section,
            beyond_section, obstacles_section, provenance_section)
RESULTS = (paper_gains_section, consistency_section, ga_section, gains_section, bounds_section, readings_section,
           baselines_section, margins_section)


HTML_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
line-height:1.45;color:#222}
table{border-collapse:collapse;font-size:0.85em;margin:0.8em 0;display:block;overflow-x:auto}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}th{background:#f2f2f2}
img{max-width:100%;height:auto}code{background:#f5f5f5;padding:0 3px}h1{font-size:1.6em}h2{border-bottom:1px solid #ddd}
"""


def render_html(markdown_text: str, out_dir: Path) -> str:
    """The markdown as one self-contained HTML page: PNG figures embedded as data URIs."""
    import mistune

    body = mistune.create_markdown(escape=False, plugins=["table"])(markdown_text)

    def embed(m):
        src = m.group(1)
        p = out_dir / src
        if src.endswith(".png") and p.exists():
            data = base64.b64encode(p.read_bytes()).decode()
            return f'src="data:image/png;base64,{data}"'
        return m.group(0)

    body = re.sub(r'src="([^"]+)"', embed, body)
    title = markdown_text.splitlines()[0].lstrip("# ").strip()
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{title}</title>"
            f"<style>{HTML_CSS}</style></head><body>\n{body}\n</body></html>\n")


def build_document(model: Model, results: Path, tables: Path, figures: Path, out: Path) -> tuple[Path, Path]:
    """Write ``out/report.md`` and ``out/report.html`` (and ``tables/provenance.json``)."""
    results, tables, out = Path(results), Path(tables), Path(out)
    t = load_tables(tables)
    timings = latest_per_stage(results / "timings.tsv")
    prov = provenance(model, results, timings)
    atomic_write_text(tables / "provenance.json", json.dumps(prov, indent=1, default=str))
    md = render_markdown(model, t, prov)
    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, md)
    atomic_write_text(html_path, render_html(md, out))
    return md_path, html_path

"""The command line: ``backlash-study simulate ...`` (SPEC section 8).

Exit status (:mod:`study.errors`): 0 done; 2 bad input, with one line on
standard error saying what is wrong and what to change; 1 a failure of the
tool (an integrator, a disk, a worker, a scheduler) or a bug, with one line
saying what failed and how to see the details (``--debug`` or
``BACKLASH_STUDY_DEBUG=1`` print the traceback); 130 interrupted. There is
never a raw traceback.

A command is added in one place: a function ``cmd_x(args) -> int`` and a call
of :func:`add_command` in :func:`build_parser` (which gives it ``--debug``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path

from .atomic import atomic_write, check_writable
from .errors import DEBUG_ENV, StudyError, run_guarded
from .model_spec import BACKLASH_MODELS
from .scenario import R0_RANGE_RAD_S, VARIANTS, check_r0

PROG = "backlash-study"
PLOT_FORMATS = ("png", "svg", "pdf")
GAIN_FLAGS = ("--gains", "--lower", "--upper")
GAINS_HELP = "kp,ki,kp1,kd1 (default: the paper's Table 3, 48.1875,96.7149,5.9591,0.5060)"


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one-line StudyErrors (exit 2), not a usage block."""

    def error(self, message):
        if "expected one argument" in message and any(f in message for f in GAIN_FLAGS):
            message += "; a value starting with '-' needs '=', e.g. --gains=-1,2,3,4"
        raise StudyError(f"{message} (see '{self.prog} --help')")


def add_command(sub, name: str, func, help_text: str, simulates: bool = True) -> argparse.ArgumentParser:
    """A subcommand ``name`` run by ``func(args)``, with the options every command has (``--debug``);
    ``simulates``: whether it runs the exact engine (and so compiles it on a fresh clone)."""
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.set_defaults(func=func, simulates=simulates)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help=f"print the traceback of a failure (also: {DEBUG_ENV}=1)")
    return p


# ---------------------------------------------------------------------------------------------- values


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid float value: {text!r}") from None


def _gains(text: str):
    parts = text.replace(" ", "").split(",")
    if any(p == "" for p in parts):
        raise argparse.ArgumentTypeError(f"--gains has an empty field in {text!r}; give 4 numbers kp,ki,kp1,kd1")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"--gains needs 4 comma-separated numbers kp,ki,kp1,kd1; got {text!r}")
    try:
        return tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--gains must be numbers kp,ki,kp1,kd1; got {text!r}") from None


def _bounds(text: str):
    """``kp,ki,kp1,kd1`` search bounds: four finite numbers, none above the largest gain simulated."""
    from .simulation import MAX_GAIN

    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bounds must be 4 numbers kp,ki,kp1,kd1, got {text!r}") from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"bounds must be 4 finite numbers kp,ki,kp1,kd1, got {text!r}")
    if max(vals) > MAX_GAIN:
        raise argparse.ArgumentTypeError(f"bounds must be at most {MAX_GAIN:g} (the largest gain), got {text!r}")
    return vals


# ---------------------------------------------------------------------------------------------- options


def _add_scenario(p: argparse.ArgumentParser, horizon_help: str = "default 5") -> None:
    p.add_argument("--variant", default="pi", help=f"controller structure: {', '.join(VARIANTS)} (default pi)")
    p.add_argument("--backlash-model", default=None,
                   help=f"backlash model: {', '.join(BACKLASH_MODELS)} (default: the model file's, physical)")
    p.add_argument("--backlash-deg", type=_float, default=None, help="backlash size in degrees (default 1)")
    p.add_argument("--play", default="total", choices=["total", "half"],
                   help="reading of --backlash-deg: total play (alpha = deg/2, default) or half-play (alpha = deg)")
    _add_run_settings(p, horizon_help)


def _add_load_step(p: argparse.ArgumentParser) -> None:
    from .scenario import LOAD_STEP_TIME_S

    p.add_argument("--load-step", type=_float, default=None, metavar="NM",
                   help="a load torque step in N m, opposing the motion when positive (default off; SPEC section 9)")
    p.add_argument("--load-step-time", type=_float, default=None, metavar="S",
                   help=f"when the load torque is applied, s (default {LOAD_STEP_TIME_S:g}; a multiple of the step h)")


def _add_run_settings(p: argparse.ArgumentParser, horizon_help: str = "default 5") -> None:
    lo, hi = R0_RANGE_RAD_S
    p.add_argument("--horizon", type=_float, default=None, help=f"simulated time in s ({horizon_help}, at most 1e5)")
    p.add_argument("--r0", type=_float, default=None, help=f"step amplitude in rad/s (default 1; {lo:g} to {hi:g})")
    p.add_argument("--model", default=None, help="model file (default models/paper.toml)")


def _add_ga_knobs(p, rates: bool = True) -> None:
    """Table 2's knobs and the search bounds, overriding the model file's ``[ga]`` (the rates: the GA's only)."""
    p.add_argument("--population", type=int, default=None, help="override the GA population (Table 2: 40)")
    p.add_argument("--generations", type=int, default=None, help="override the GA generations (Table 2: 100)")
    if rates:
        p.add_argument("--mutation-rate", type=_float, default=None, help="override the mutation rate (Table 2: 0.2)")
        p.add_argument("--selection-rate", type=_float, default=None,
                       help="override the selection rate, the share kept each generation (Table 2: 0.5; haupt reading)")
    p.add_argument("--lower", type=_bounds, default=None, metavar="KP,KI,KP1,KD1",
                   help="lower search bounds (default: the model file's [ga] lower)")
    p.add_argument("--upper", type=_bounds, default=None, metavar="KP,KI,KP1,KD1",
                   help="upper search bounds (default: the model file's [ga] upper)")


def ga_overrides(args) -> dict:
    """The GASettings overrides of the parsed options (None: the model file's value)."""
    return {"population": args.population, "generations": args.generations,
            "mutation_rate": getattr(args, "mutation_rate", None), "selection_rate": getattr(args, "selection_rate", None),
            "lower": args.lower, "upper": args.upper}


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description="Reproduction of a GA-tuned PI + PD speed controller with gear "
                           "backlash. Exit status: 0 done, 2 bad input, 1 a failure of the tool.")
    parser.add_argument("--debug", action="store_true", help=f"print the traceback of a failure (also: {DEBUG_ENV}=1)")
    sub = parser.add_subparsers(dest="command", parser_class=OneLineParser)

    sim = add_command(sub, "simulate", cmd_simulate, "simulate one step response and print its metrics")
    _add_scenario(sim)
    _add_load_step(sim)
    sim.add_argument("--gains", type=_gains, default=None, help=GAINS_HELP)
    sim.add_argument("--engine", default="exact", choices=["exact", "casadi"],
                     help="exact per-mode engine (default) or the CasADi-integrator cross-check")
    sim.add_argument("--json", action="store_true", help="print the SPEC section 8 JSON object")
    sim.add_argument("--csv", metavar="FILE", help="write the trajectory (t, wm, wl, Ts, Tm, u, mode, ...)")
    sim.add_argument("--plot", metavar="FILE.png", help="plot speeds and torques, periods in the play shaded "
                     "(format from the extension: .png, .svg, .pdf)")

    tune = add_command(sub, "tune", cmd_tune, "run the paper's GA (or a baseline optimiser) once, seeded")
    _add_scenario(tune)
    _add_load_step(tune)
    tune.add_argument("--ga", default=None, help="GA reading: haupt (default) or matlab")
    tune.add_argument("--optimizer", default="ga", help="ga (default), de, nelder-mead, cma, pymoo-ga")
    tune.add_argument("--budget", type=int, default=None,
                      help="simulations for a baseline optimiser, a hard limit (default 4000; not for the GA)")
    _add_ga_knobs(tune)
    tune.add_argument("--seed", type=int, default=0, help="seed of the run (SeedSequence entropy, default 0)")
    tune.add_argument("--json", action="store_true", help="print one JSON object")
    tune.add_argument("--history", metavar="FILE", help="write the per-generation record (CSV)")

    camp = add_command(sub, "campaign", cmd_campaign, "a resumable grid of seeded runs into a folder")
    camp.add_argument("--variants", default="pi", help="comma list of variants (default pi)")
    camp.add_argument("--backlash-model", default="physical", help="comma list of backlash models")
    camp.add_argument("--backlash-deg", default="1", help="comma list of backlash sizes in degrees")
    camp.add_argument("--play", default="total", help="comma list of play readings: total, half")
    camp.add_argument("--ga", default=None, help="comma list of GA readings: haupt, matlab (default: the model file's)")
    camp.add_argument("--optimizer", default="ga", help="comma list: ga, de, nelder-mead, cma, pymoo-ga")
    camp.add_argument("--seeds", default="0-9", help="seeds: ranges and lists, e.g. 0-49 or 0,3,7")
    camp.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    camp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                      help="a Dask distributed scheduler instead, e.g. tcp://host:8786 (10 s to connect)")
    camp.add_argument("--out", required=True, help="output folder (resumed if it holds runs; runs of other "
                      "settings are kept in OUT/superseded/)")
    _add_run_settings(camp)
    camp.add_argument("--budget", type=int, default=None, help="simulations per baseline run (default 4000)")
    _add_ga_knobs(camp)
    camp.add_argument("--no-progress", action="store_true", help="no progress bar")

    _add_analyses(sub)
    return parser


def _add_analyses(sub) -> None:
    """The questions after the paper (issue 9): limit cycles, robustness, margins."""
    from .scenario import LIMIT_CYCLE_HORIZON_S as HORIZON_S
    from .scenario import LIMIT_CYCLE_WINDOW_S as WINDOW_S

    lc = add_command(sub, "limit-cycle", cmd_limit_cycle,
                     "limit cycles: describing-function prediction and a long exact simulation (SPEC section 9)")
    _add_scenario(lc, f"default {HORIZON_S:g}: the window is its last {WINDOW_S:g} s")
    lc.set_defaults(horizon=HORIZON_S)
    lc.add_argument("--gains", type=_gains, default=None, help=GAINS_HELP)
    lc.add_argument("--window", type=_float, default=WINDOW_S,
                    help=f"the measuring window at the end of the simulation, s (default {WINDOW_S:g})")
    lc.add_argument("--json", action="store_true", help="print the SPEC section 9 JSON object")
    lc.add_argument("--plot", metavar="FILE.png", help="the loop's frequency response against -1/N(A)")

    rb = add_command(sub, "robustness", cmd_robustness,
                     "the metrics over a parameter sweep or a seeded Monte Carlo of Table 1 (SPEC section 9)")
    _add_scenario(rb)
    _add_load_step(rb)
    rb.add_argument("--gains", type=_gains, default=None, help=GAINS_HELP)
    rb.add_argument("--sweep", default=None, metavar="NAME=START:STOP:STEP",
                    help="NAME: backlash-deg, inertia-ratio, or a Table 1 parameter (Jm, Jl, bm, bl, k, b, Td, Tc)")
    rb.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                    help="N plants, every Table 1 parameter uniform within +-SPREAD")
    rb.add_argument("--spread", type=_float, default=None, help="relative spread of the Monte Carlo (default 0.2)")
    rb.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo (default 0)")
    rb.add_argument("--workers", type=int, default=1, help="local worker processes for the Monte Carlo")
    rb.add_argument("--limit-cycles", action="store_true",
                    help="with --monte-carlo: also whether each plant oscillates forever (a 30 s run more per plant)")
    rb.add_argument("--json", action="store_true", help="print the SPEC section 9 JSON object")
    rb.add_argument("--plot", metavar="FILE.png", help="the sweep, or the Monte Carlo's distributions")

    mg = add_command(sub, "margins", cmd_margins,
                     "gain, phase and delay margins and the sensitivity peak, the delay exact (and by Pade)",
                     simulates=False)
    _add_scenario(mg)
    mg.add_argument("--gains", type=_gains, default=None, help=GAINS_HELP)
    mg.add_argument("--json", action="store_true", help="print one JSON object")
    mg.add_argument("--plot", metavar="FILE.png", help="Bode plot of the loop gain, delay exact beside Pade")

    pa = add_command(sub, "pareto", cmd_pareto,
                     "a Pareto front of ITAE against overshoot or delay margin (pymoo's NSGA-II), seeded")
    _add_scenario(pa)
    pa.add_argument("--against", default="overshoot", choices=["overshoot", "delay-margin"],
                    help="the second objective (default overshoot)")
    pa.add_argument("--gains", type=_gains, default=None, help="a gain set to place on the front (default Table 3)")
    _add_ga_knobs(pa, rates=False)  # NSGA-II has its own operators
    pa.add_argument("--seed", type=int, default=0, help="NSGA-II's seed (default 0)")
    pa.add_argument("--json", action="store_true", help="print one JSON object: the front and the placed gain set")
    pa.add_argument("--plot", metavar="FILE.png", help="the front, the gain set marked")


# ---------------------------------------------------------------------------------------------- commands


def _scenario(args, model):
    """The scenario of the options (which checks ``r0`` against :data:`R0_RANGE_RAD_S`)."""
    from .scenario import Scenario

    sc = Scenario.from_model(model, variant=args.variant, backlash_model=args.backlash_model,
                             backlash_deg=args.backlash_deg, play=args.play, horizon=args.horizon, r0=args.r0,
                             load_step_nm=getattr(args, "load_step", None),
                             load_step_time_s=getattr(args, "load_step_time", None))
    # --backlash-deg with the model none is taken, as SPEC's command line gives it with every model: the output's
    # alpha_rad of 0 says that no play was simulated
    return sc


def _output(path, flag: str):
    """An output file named by ``flag``, checked to be writable before any work (None if not asked for)."""
    if path is None:
        return None
    if str(path).strip() == "":
        raise StudyError(f"{flag} is empty; name a file")
    return check_writable(Path(path))


def cmd_simulate(args) -> int:
    from .model_spec import load_model
    from .simulation import simulate

    if args.plot is not None and Path(args.plot).suffix.lstrip(".").lower() not in PLOT_FORMATS:
        raise StudyError(f"--plot {args.plot}: the extension names the format; use .png, .svg or .pdf")
    csv, plot = _output(args.csv, "--csv"), _output(args.plot, "--plot")
    if csv and plot and Path(csv).resolve() == Path(plot).resolve():
        raise StudyError(f"--csv and --plot name the same file {args.csv}; give each its own")
    if args.load_step_time is not None and args.load_step is None:
        raise StudyError("--load-step-time needs --load-step NM (the torque); without it there is no load step")
    model = load_model(args.model)
    # the metrics alone need memory that does not grow with the horizon; the trajectory only for a file
    resp = simulate(model, gains=args.gains, scenario=_scenario(args, model), engine=args.engine,
                    trajectory=bool(csv or plot))
    d = resp.to_json_dict()
    if csv:
        atomic_write(csv, lambda tmp: resp.to_pandas().to_csv(tmp, index=False))
    if plot:
        from . import plotting  # matplotlib: only for a plot

        fmt = plot.suffix.lstrip(".").lower()
        atomic_write(plot, lambda tmp: plotting.plot_response(resp, tmp, fmt=fmt))
    if args.json:
        print(json.dumps(d, allow_nan=False))
    else:
        _print_summary(d)
    return 0


def _print_summary(d: dict) -> None:
    g = d["gains"]
    print(f"{d['variant']} | backlash {d['backlash_model']} {d['backlash_deg']} deg ({d['play']} play) | "
          f"horizon {d['horizon_s']} s | r0 {d['r0']} rad/s")
    print(f"gains kp {g['kp']} ki {g['ki']} kp1 {g['kp1']} kd1 {g['kd1']}")
    if d.get("diverged"):
        print(f"  diverged at t = {d['t_diverged_s']:.6g} s (|wm| or |wl| beyond the divergence bound): "
              "no metrics; the gains are not stabilising in this scenario")
        return
    from .metrics import LOAD_METRIC_KEYS

    if "load_step_nm" in d:
        print(f"load step {d['load_step_nm']:g} N m at {d['load_step_time_s']:g} s")
    for key in ("stable", "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s",
                "peak_time_s", "steady_state_error", "settled", "n_switches", "chattering") + LOAD_METRIC_KEYS:
        if key in d:
            v = d[key]
            print(f"  {key:20s} {v:.6g}" if isinstance(v, float) else f"  {key:20s} {v}")


def _check_budget(budget, optimizers) -> None:
    if budget is None:
        return
    if budget < 1:
        raise StudyError(f"--budget must be >= 1, got {budget}")
    if all(o == "ga" for o in optimizers):
        raise StudyError("--budget limits the baseline optimisers (de, nelder-mead, cma, pymoo-ga); the GA's "
                         "cost is set by --population and --generations")


def cmd_tune(args) -> int:
    from .ga import GASettings
    from .model_spec import load_model
    from .objective import CachedObjective
    from .optimizers import run_optimizer

    if args.seed < 0:
        raise StudyError(f"--seed must be >= 0 (it seeds numpy's SeedSequence), got {args.seed}")
    _check_budget(args.budget, [args.optimizer])
    _check_ga_only(args, [args.optimizer])
    history = _output(args.history, "--history")
    model = load_model(args.model)
    settings = GASettings.from_model(model, reading=args.ga, **ga_overrides(args))
    sc = _scenario(args, model)
    budget = int(model.ga.get("budget", 4000) if args.budget is None else args.budget)
    from tqdm import tqdm

    # the GA's generations on standard error when it is a terminal (a long run said nothing)
    with tqdm(total=settings.generations, unit="gen", file=sys.stderr, desc="GA", dynamic_ncols=True,
              disable=None if args.optimizer == "ga" else True) as bar:
        res = run_optimizer(args.optimizer, CachedObjective(model, sc), settings, args.seed, budget,
                            progress=lambda _gen: bar.update(1))
    d = {
        **sc.as_dict(), "ga": settings.reading,
        "optimizer": args.optimizer, "gains": _gains_dict(res.gains),
        **{k: (None if isinstance(v, float) and v != v else v) for k, v in res.metrics.items()},
        "objective": res.objective, "seed": res.seed, "n_simulations": res.n_simulations, "wall_s": res.wall_s,
    }
    if history:
        atomic_write(history, lambda tmp: res.history.to_csv(tmp, index=False))
    if args.json:
        print(json.dumps(d, allow_nan=False))
    else:
        g = d["gains"]
        print(f"{d['optimizer']} ({d['ga']}) seed {d['seed']}: {d['variant']}, {d['backlash_model']} "
              f"{d['backlash_deg']} deg")
        print(f"  gains kp {g['kp']:.4f} ki {g['ki']:.4f} kp1 {g['kp1']:.4f} kd1 {g['kd1']:.4f}")
        print(f"  ITAE {_num(d['itae'], '.6g')}  overshoot {_num(d['overshoot_pct'], '.3f')} %  objective "
              f"{d['objective']:.6g}" + ("  (unstable or diverged: the objective is a penalty)" if d.get("itae") is None else ""))
        print(f"  {d['n_simulations']} simulations in {d['wall_s']:.2f} s")
    return 0


def _gains_dict(gains) -> dict:
    """A gain set as the JSON's ``{kp, ki, kp1, kd1}`` (imported here: the plant's module loads CasADi)."""
    from .plant import GAIN_NAMES

    return dict(zip(GAIN_NAMES, map(float, gains)))


def _check_ga_only(args, optimizers) -> None:
    """The GA's own options with a baseline optimiser only: they would be ignored (and --ga reported as used)."""
    given = [flag for flag, v in (("--ga", args.ga), ("--mutation-rate", args.mutation_rate),
                                  ("--selection-rate", args.selection_rate)) if v is not None]
    if given and "ga" not in optimizers:
        raise StudyError(f"{', '.join(given)} belong to the GA; --optimizer {','.join(optimizers)} does not use them")


def cmd_campaign(args) -> int:
    from .campaign import parse_list, parse_seeds, run_campaign, summarise
    from .model_spec import load_model

    model = load_model(args.model)
    gas = parse_list(args.ga, ("haupt", "matlab"), "ga") if args.ga else [str(model.ga.get("reading", "haupt"))]
    try:
        degs = [float(x) for x in parse_list(args.backlash_deg, name="backlash-deg")]
    except ValueError:
        raise StudyError(f"--backlash-deg must be numbers, got {args.backlash_deg!r}") from None
    optimizers = parse_list(args.optimizer, name="optimizer")
    _check_budget(args.budget, optimizers)
    _check_ga_only(args, optimizers)
    check_r0(model.r0 if args.r0 is None else args.r0)
    df = run_campaign(
        args.out, args.model, variants=parse_list(args.variants, name="variants"),
        backlash_models=parse_list(args.backlash_model, name="backlash-model"), backlash_degs=degs,
        plays=parse_list(args.play, ("total", "half"), "play"), gas=gas, optimizers=optimizers,
        seeds=parse_seeds(args.seeds), horizon=args.horizon, r0=args.r0, budget=args.budget, workers=args.workers,
        scheduler=args.scheduler, progress=not args.no_progress, ga_overrides=ga_overrides(args),
    )
    summary = summarise(df)
    with __import__("pandas").option_context("display.width", 200, "display.max_columns", 30):
        print(summary.to_string(index=False, float_format=lambda v: f"{v:.5g}"))
    manifest = json.loads((Path(args.out) / "manifest.json").read_text())
    print(f"{len(df)} runs in {args.out} ({manifest['n_computed_now']} computed now): results.parquet, "
          "results.csv, manifest.json")
    if manifest.get("n_set_aside_now"):
        print(f"{manifest['n_set_aside_now']} finished runs of other settings, model or code kept in "
              f"{Path(args.out) / 'superseded'}")
    return 0


def _plot_output(path):
    """A ``--plot`` file, its format from the extension, checked before any work (None if not asked for)."""
    if path is not None and Path(path).suffix.lstrip(".").lower() not in PLOT_FORMATS:
        raise StudyError(f"--plot {path}: the extension names the format; use .png, .svg or .pdf")
    return _output(path, "--plot")


def _save_figure(fig, plot: Path) -> None:
    fmt = plot.suffix.lstrip(".").lower()
    atomic_write(plot, lambda tmp: fig.savefig(tmp, format=fmt, dpi=150))


def cmd_limit_cycle(args) -> int:
    from .limit_cycle import limit_cycle_report
    from .model_spec import load_model

    plot = _plot_output(args.plot)
    model = load_model(args.model)
    sc = _scenario(args, model)
    d = limit_cycle_report(model, sc.variant, args.gains, sc.backlash_model, sc.backlash_deg, play=sc.play, r0=sc.r0,
                           horizon=sc.horizon, window=args.window)
    if plot:
        from .report.limit_cycle_figures import fig_describing_function_nyquist

        _save_figure(fig_describing_function_nyquist(model, sc.variant, args.gains, backlash_model=sc.backlash_model,
                                                     backlash_deg=sc.backlash_deg), plot)
    d = {**sc.as_dict(), "gains": _gains_dict(model.published_gains if args.gains is None else args.gains), **d}
    if args.json:
        print(json.dumps(d, allow_nan=False))
        return 0
    print(f"{sc.variant} | backlash {sc.backlash_model} {sc.backlash_deg} deg | r0 {sc.r0} rad/s")
    if not d["predicted"]:
        print("  predicted: no limit cycle (describing function)")
    for c in d["predicted"]:
        print(f"  predicted: {c['frequency_rad_s']:.5g} rad/s, amplitude {c['amplitude_rad']:.4g} rad, "
              f"{'stable' if c['stable'] else 'unstable'}")
    sim = d["simulated"]
    if sim["sustained"]:
        print(f"  simulated: sustained, {sim['frequency_rad_s']:.5g} rad/s, amplitude {sim['amplitude_rad']:.4g} rad "
              f"(window {sim['window_s']})")
    elif sim["diverged"]:
        print(f"  simulated: diverged (|wm| or |wl| beyond the divergence bound) before the end of the {sc.horizon:g} "
              "s horizon: no oscillation to measure")
    else:
        print(f"  simulated: no sustained oscillation (window {sim['window_s']})")
    return 0


def cmd_robustness(args) -> int:
    from .model_spec import load_model
    from .robustness import DEFAULT_SPREAD, robustness_report

    plot = _plot_output(args.plot)
    model = load_model(args.model)
    sc = _scenario(args, model)
    if args.seed < 0:
        raise StudyError(f"--seed must be >= 0, got {args.seed}")
    from .workers import check_workers

    check_workers(args.workers)
    for flag, given in (("--spread", args.spread is not None), ("--limit-cycles", args.limit_cycles),
                        ("--workers", args.workers != 1)):
        if args.monte_carlo is None and given:
            raise StudyError(f"{flag} belongs to --monte-carlo N; give both, or use --sweep")
    d = robustness_report(model, None, args.gains, sweep_spec=args.sweep, monte_carlo_n=args.monte_carlo,
                          spread=DEFAULT_SPREAD if args.spread is None else args.spread, seed=args.seed,
                          workers=args.workers, scenario=sc, limit_cycles=args.limit_cycles, progress=True)
    if plot:
        _save_figure(_robustness_figure(d), plot)
    if args.json:
        print(json.dumps(d, allow_nan=False))
        return 0
    import pandas as pd

    rows = pd.DataFrame(d["rows"])
    key = d["sweep"].replace("-", "_") if "sweep" in d else "sample"
    cols = [c for c in (key, "gains", "itae", "overshoot_pct", "settling_time_s", "stable", "meets_overshoot_limit")
            if c in rows]
    with pd.option_context("display.width", 200, "display.max_rows", 60):
        print(rows[cols].to_string(index=False, float_format=lambda v: f"{v:.5g}"))
    limit = d["overshoot_limit_pct"]
    for name, deg in (d.get("overshoot_limit_backlash_deg") or {}).items():
        print(f"{name}: the {limit:g} % overshoot limit " + ("holds over the whole sweep" if deg is None
                                                              else f"is lost at {deg:.4g} deg of backlash"))
    for s in d.get("summary") or ():
        print(f"{s['gains']}: {s['n']} plants, {100 * s['share_meets_and_stable']:.1f} % stable and within the "
              f"{limit:g} % limit, {100 * s['share_diverged']:.1f} % diverged; ITAE mean {_num(s['itae_mean'])}, "
              f"worst {_num(s['itae_worst'])}" + (f"; {100 * s['share_limit_cycle']:.1f} % oscillate forever"
                                                    if "share_limit_cycle" in s else ""))
    return 0


def _num(v, spec: str = ".4g") -> str:
    """``v`` formatted, or ``-`` where it is null (None or NaN: an unstable or diverged response's metric)."""
    return "-" if v is None or v != v else format(v, spec)


def _robustness_figure(d: dict):
    import pandas as pd

    from .report.robustness_figures import fig_monte_carlo, fig_sweep

    rows = pd.DataFrame(d["rows"])
    if "sweep" in d:
        return fig_sweep(rows, d["sweep"], d["overshoot_limit_pct"], limit_at=d.get("overshoot_limit_backlash_deg"))
    return fig_monte_carlo(rows, d["overshoot_limit_pct"])


def cmd_margins(args) -> int:
    from . import frequency, linear
    from .model_spec import load_model
    from .robustness import json_value

    unused = [flag for flag, v in (("--horizon", args.horizon), ("--r0", args.r0), ("--backlash-model", args.backlash_model),
                                   ("--backlash-deg", args.backlash_deg)) if v is not None]
    if unused or args.play != "total":
        raise StudyError(f"{', '.join(unused) or '--play'}: the margins are the linear contact loop's, with no "
                         "backlash, horizon or step in them; leave these out")
    model = load_model(args.model)
    sc = _scenario(args, model)
    gains = model.published_gains if args.gains is None else args.gains
    plot = _plot_output(args.plot)
    exact = frequency.margins(model.plant, sc.variant, gains)
    pade = linear.margins(model.plant, sc.variant, gains)
    stable = bool(linear.stable_mask(model.plant, sc.variant, [gains])[0])
    if not stable:  # no delay keeps an unstable loop stable: a "margin" there would read as a safe distance
        exact["delay_margin_s"] = pade["delay_margin_s"] = float("nan")
    if plot:
        from .report.margin_figures import fig_loop_bode

        _save_figure(fig_loop_bode(model.plant, sc.variant, gains), plot)
    d = {"variant": sc.variant, "gains": _gains_dict(gains), "stable": stable,
         "exact_delay": {k: json_value(v) for k, v in exact.items()},
         f"pade_{linear.PADE_ORDER}": {k: json_value(v) for k, v in pade.items()}}
    if args.json:
        print(json.dumps(d, allow_nan=False))
        return 0
    print(f"{sc.variant}: margins of the contact loop cut at the motor-speed measurement (delay exact | Pade "
          f"{linear.PADE_ORDER})")
    if not stable:
        print("  the closed contact loop is unstable (SPEC's linear test): the margins say how far past the "
              "boundary it is; no delay margin")
    for k, v in exact.items():
        print(f"  {k:24s} {_num(v, '12.6g'):>12s}" + (f" | {_num(pade[k], '.6g')}" if k in pade else ""))
    return 0


def cmd_pareto(args) -> int:
    from .ga import GASettings
    from .model_spec import load_model
    from .pareto import FRONTS, pareto_front, place_on_front, point_metrics
    from .robustness import json_rows

    if args.seed < 0:
        raise StudyError(f"--seed must be >= 0, got {args.seed}")
    plot = _plot_output(args.plot)
    model = load_model(args.model)
    sc = _scenario(args, model)
    settings = GASettings.from_model(model, **ga_overrides(args))
    scenario = {k: getattr(sc, k) for k in ("backlash_model", "backlash_deg", "play", "horizon", "r0")}
    front = pareto_front(model, sc.variant, args.against, settings, seed=args.seed, **scenario)
    name = "table3" if args.gains is None else "given"
    gains = model.published_gains if args.gains is None else args.gains
    placed = place_on_front(front, point_metrics(model, sc.variant, {name: gains}, **scenario), args.against)
    if plot:
        from .objective import Objective
        from .report.tuning_figures import fig_pareto

        _save_figure(fig_pareto(front, placed, args.against, Objective.from_model(model).overshoot_limit_pct), plot)
    d = {**sc.as_dict(), "against": args.against, "seed": args.seed, "population": settings.population,
         "generations": settings.generations, **{k: int(front.attrs[k]) for k in ("n_evaluated", "n_feasible")},
         "front": json_rows(front), "placed": json_rows(placed)}
    if args.json:
        print(json.dumps(d, allow_nan=False))
        return 0
    col = FRONTS[args.against]
    print(f"{sc.variant}: {len(front)} non-dominated gain sets of {d['n_evaluated']} evaluated, ITAE against {col}")
    print(front[["kp", "ki", "kp1", "kd1", "itae", col]].to_string(index=False, float_format=lambda v: f"{v:.5g}"))
    p = d["placed"][0]
    print(f"{name}: ITAE {_num(p['itae'])}, {col} {_num(p[col])}: "
          + (f"dominated by {p['n_dominating']} front points" if p["dominated"] else "not dominated by the front"))
    return 0


def _first_compile_notice(args):
    """A context in which the exact engine's first compile (a fresh clone or cache) is announced by one line on
    standard error, when it starts; nothing for a command that does not run it (``margins``,
    ``simulate --engine casadi``)."""
    if not args.simulates or getattr(args, "engine", "exact") != "exact":
        return contextlib.nullcontext()
    from .engine import compile_notice

    return compile_notice(lambda: print(f"{PROG}: compiling the exact engine for its first run (about 1.5 min on 2 "
                                        "cores; cached for the next runs)", file=sys.stderr, flush=True))


def main(argv=None) -> int:
    """Run the command line; returns the exit status (the module's docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)

    def run() -> int:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        with _first_compile_notice(args):
            return args.func(args)

    return run_guarded(PROG, run, debug="--debug" in argv)


if __name__ == "__main__":
    sys.exit(main())

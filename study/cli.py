"""The command line: ``backlash-study simulate ...`` (SPEC section 8).

Bad input exits with status 2 and one line on standard error saying what is
wrong and how to fix it; there is no traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from .errors import StudyError
from .model_spec import BACKLASH_MODELS
from .plant import VARIANTS

PROG = "backlash-study"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise StudyError(f"{message} (see '{self.prog} --help')")


def _gains(text: str):
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"--gains needs 4 comma-separated numbers kp,ki,kp1,kd1; got {text!r}")
    try:
        return tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--gains must be numbers kp,ki,kp1,kd1; got {text!r}") from None


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename: never half a file."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise StudyError(f"cannot write {path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise StudyError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variant", default="pi", help=f"controller structure: {', '.join(VARIANTS)} (default pi)")
    p.add_argument("--backlash-model", default=None,
                   help=f"backlash model: {', '.join(BACKLASH_MODELS)} (default: the model file's, physical)")
    p.add_argument("--backlash-deg", type=float, default=None, help="backlash size in degrees (default 1)")
    p.add_argument("--play", default="total", choices=["total", "half"],
                   help="reading of --backlash-deg: total play (alpha = deg/2, default) or half-play (alpha = deg)")
    p.add_argument("--horizon", type=float, default=None, help="simulated time in s (default 5)")
    p.add_argument("--r0", type=float, default=None, help="step amplitude in rad/s (default 1)")
    p.add_argument("--model", default=None, help="model file (default models/paper.toml)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Reproduction of a GA-tuned PI + PD speed controller with gear backlash.")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sim = sub.add_parser("simulate", help="simulate one step response and print its metrics")
    _add_scenario(sim)
    sim.add_argument("--gains", type=_gains, default=None,
                     help="kp,ki,kp1,kd1 (default: the paper's Table 3, 48.1875,96.7149,5.9591,0.5060)")
    sim.add_argument("--engine", default="exact", choices=["exact", "casadi"],
                     help="exact per-mode engine (default) or the CasADi-integrator cross-check")
    sim.add_argument("--json", action="store_true", help="print the SPEC section 8 JSON object")
    sim.add_argument("--csv", metavar="FILE", help="write the trajectory (t, wm, wl, Ts, Tm, u, mode, ...)")
    sim.add_argument("--plot", metavar="FILE.png", help="plot speeds and torques, periods in the play shaded")
    return parser


def _print_summary(d: dict) -> None:
    g = d["gains"]
    print(f"{d['variant']} | backlash {d['backlash_model']} {d['backlash_deg']} deg ({d['play']} play) | "
          f"horizon {d['horizon_s']} s | r0 {d['r0']} rad/s")
    print(f"gains kp {g['kp']} ki {g['ki']} kp1 {g['kp1']} kd1 {g['kd1']}")
    for key in ("stable", "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s",
                "peak_time_s", "steady_state_error", "settled", "n_switches", "chattering"):
        v = d.get(key)
        print(f"  {key:20s} {v:.6g}" if isinstance(v, float) else f"  {key:20s} {v}")


def cmd_simulate(args) -> int:
    from . import plotting
    from .model_spec import load_model
    from .simulation import simulate

    model = load_model(args.model)
    kw = dict(variant=args.variant, gains=args.gains, backlash_model=args.backlash_model,
              backlash_deg=args.backlash_deg, horizon=args.horizon, r0=args.r0, play=args.play)
    if args.engine == "casadi":
        from .casadi_engine import simulate_casadi
        resp = simulate_casadi(model, **kw)
    else:
        resp = simulate(model, **kw)
    d = resp.to_json_dict()
    if args.csv:
        _atomic_write(Path(args.csv), lambda tmp: resp.to_pandas().to_csv(tmp, index=False))
    if args.plot:
        _atomic_write(Path(args.plot), lambda tmp: plotting.plot_response(resp, tmp))
    if args.json:
        print(json.dumps(d, allow_nan=False))
    else:
        _print_summary(d)
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        if args.command == "simulate":
            return cmd_simulate(args)
        raise StudyError(f"unknown command {args.command!r}")
    except StudyError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""Campaigns: a grid of seeded optimiser runs, resumable, on local workers or Dask.

Each run (variant x backlash model x backlash size x GA reading x optimiser x
seed) is one task. Its result is written atomically to ``runs/<key>.json`` and
its per-generation history to ``histories/<key>.csv`` as soon as it finishes;
a run file carries the hash of everything that determines it (model file,
settings, code version), so a resumed campaign reuses exactly the runs that
are still valid and recomputes the rest. Nothing half-written is ever read:
files appear by ``os.replace`` of a finished temporary file.

Output folder::

    runs/<key>.json        one finished run (gains, metrics, objective, seed, ...)
    histories/<key>.csv    per-generation record of the run
    results.parquet/.csv   the tidy table, one row per run (columns: RESULT_COLUMNS)
    manifest.json          model file hash, code version, package versions, settings

The executor is local worker processes (``workers``) or a Dask distributed
cluster (``scheduler``); the results are the same bit for bit.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from .atomic import atomic_write, atomic_write_text
from .errors import StudyError
from .ga import READINGS, GASettings
from .model_spec import load_model
from .objective import GENES, CachedObjective, Objective
from .optimizers import OPTIMIZERS, run_optimizer
from .scenario import Scenario

RESULT_COLUMNS = (
    "variant", "backlash_model", "backlash_deg", "play", "ga", "optimizer", "seed",
    "kp", "ki", "kp1", "kd1", "objective", "feasible",
    "itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error",
    "peak_time_s", "stable", "settled", "n_switches", "n_simulations", "wall_s", "key",
)


@dataclass(frozen=True)
class RunSpec:
    """One task of a campaign; everything a worker needs, and nothing else."""

    model_path: str
    variant: str
    backlash_model: str
    backlash_deg: float
    play: str
    ga: str
    optimizer: str
    seed: int
    horizon: float
    budget: int

    @property
    def key(self) -> str:
        deg = f"{self.backlash_deg:g}".replace(".", "p")
        opt = self.ga if self.optimizer == "ga" else self.optimizer
        return f"{self.variant}-{self.backlash_model}-{deg}deg-{self.play}-{opt}-s{self.seed}"


def parse_list(text: str, allowed=None, name="value") -> list[str]:
    items = [t for t in text.replace(" ", "").split(",") if t]
    if not items:
        raise StudyError(f"--{name} needs at least one value")
    if allowed is not None:
        bad = [t for t in items if t not in allowed]
        if bad:
            raise StudyError(f"unknown {name} {bad}; use {', '.join(allowed)}")
    return items


MAX_RUNS = 100_000  # runs of one campaign: at a few seconds each, days of compute; beyond, a typo is likelier


def parse_seeds(text: str) -> list[int]:
    """``0-49`` or ``1,2,5`` or ``0-4,10``."""
    out: list[int] = []
    try:
        for part in parse_list(text, name="seeds"):
            if "-" in part:
                a, b = part.split("-", 1)
                a, b = int(a), int(b)
                if b < a:
                    raise StudyError(f"seed range {part} is reversed")
                if b - a + 1 + len(out) > MAX_RUNS:
                    raise StudyError(f"--seeds {text} asks for more than {MAX_RUNS} runs; split the campaign")
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except StudyError:
        raise
    except ValueError:
        raise StudyError(f"--seeds must be integers or ranges like 0-49, got {text!r}") from None
    if any(s < 0 for s in out):
        raise StudyError("seeds must be >= 0")
    return sorted(set(out))


# what computes a run: model file -> plant -> maps -> kernel -> metrics -> objective -> optimiser -> row
NUMERICAL_MODULES = ("model_spec", "scenario", "plant", "discretise", "kernel", "accumulator", "engine", "linear",
                     "metrics", "simulation", "objective", "ga", "optimizers", "campaign")


def code_version() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+{rev}" if rev else __version__


def _code_hash() -> str:
    """Hash of the modules that compute a run's result: a changed engine or optimiser invalidates old runs.

    Help texts (cli), plotting, file handling and the report are left out, so editing them keeps every
    stored run (:data:`NUMERICAL_MODULES`).
    """
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in NUMERICAL_MODULES:
        p = here / f"{name}.py"
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def run_hash(spec: RunSpec, model_fingerprint: str, settings: GASettings, code: str) -> str:
    blob = json.dumps({"spec": asdict(spec) | {"model_path": None}, "model": model_fingerprint, "ga": asdict(settings),
                       "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _atomic_frame(df: pd.DataFrame, path: Path, kind: str) -> None:
    if kind == "parquet":
        atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False), make_dirs=True)
    else:
        atomic_write(path, lambda tmp: df.to_csv(tmp, index=False), make_dirs=True)


def execute_run(spec: RunSpec, settings: GASettings) -> dict:
    """Run one task: pure in its arguments, so any worker gives the same result."""
    model = load_model(spec.model_path)
    scenario = Scenario.from_model(model, variant=spec.variant, backlash_model=spec.backlash_model,
                                   backlash_deg=spec.backlash_deg, play=spec.play, horizon=spec.horizon)
    objective = Objective.from_model(model)
    s = GASettings(**{**asdict(settings), "reading": spec.ga})
    res = run_optimizer(spec.optimizer, CachedObjective(model, scenario, objective), s, spec.seed, spec.budget)
    row = {
        "variant": spec.variant, "backlash_model": spec.backlash_model, "backlash_deg": spec.backlash_deg,
        "play": spec.play, "ga": spec.ga, "optimizer": spec.optimizer, "seed": spec.seed,
        **dict(zip(GENES, map(float, res.gains))), "objective": res.objective,
        "feasible": bool(objective.feasible(res.objective)),
        **{k: res.metrics[k] for k in ("itae", "iae", "ise", "itse", "overshoot_pct", "rise_time_s",
                                       "settling_time_s", "steady_state_error", "peak_time_s", "stable",
                                       "settled", "n_switches")},
        "n_simulations": res.n_simulations, "wall_s": res.wall_s, "key": spec.key,
    }
    row = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}
    return {"row": row, "history": res.history.to_dict("list")}


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: end this worker when the campaign's process dies, however it dies (even kill -9).

    Linux's ``PR_SET_PDEATHSIG`` sends SIGKILL to the worker when its parent goes;
    a parent that is already gone is caught by comparing the parent's pid.
    Elsewhere the workers end when their task pipe closes.
    """
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            return
        if os.getppid() != parent_pid:
            os._exit(1)


def _store(out: Path, spec: RunSpec, h: str, result: dict) -> dict:
    hist = pd.DataFrame(result["history"])
    hist.insert(0, "key", spec.key)
    _atomic_frame(hist, out / "histories" / f"{spec.key}.csv", "csv")
    rec = {"hash": h, "row": result["row"]}
    atomic_write_text(out / "runs" / f"{spec.key}.json", json.dumps(rec, allow_nan=False, indent=1))
    return result["row"]


def _load_done(out: Path, spec: RunSpec, h: str):
    path = out / "runs" / f"{spec.key}.json"
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if rec.get("hash") != h or not (out / "histories" / f"{spec.key}.csv").exists():
        return None
    return rec["row"]


def package_versions() -> dict:
    import importlib.metadata as md

    names = ("numpy", "scipy", "casadi", "numba", "control", "pandas", "pyarrow", "cma", "pymoo", "distributed")
    out = {}
    for n in names:
        try:
            out[n] = md.version(n)
        except md.PackageNotFoundError:
            out[n] = None
    return out


def run_campaign(out, model_path=None, variants=("pi",), backlash_models=("physical",), backlash_degs=(1.0,),
                 plays=("total",), gas=("haupt",), optimizers=("ga",), seeds=(0,), horizon=None, budget=None,
                 workers=1, scheduler=None, progress=True, ga_overrides=None) -> pd.DataFrame:
    """Run (or resume) a campaign into folder ``out``; return the tidy results table.

    Raises
    ------
    StudyError
        On bad settings, before anything is written.
    """
    model = load_model(model_path)
    for v, b, d, p in itertools.product(variants, backlash_models, backlash_degs, plays):
        Scenario.from_model(model, variant=v, backlash_model=b, backlash_deg=d, play=p, horizon=horizon)
    for g in gas:
        if g not in READINGS:
            raise StudyError(f"unknown GA reading {g!r}; use one of {', '.join(READINGS)}")
    for o in optimizers:
        if o not in OPTIMIZERS:
            raise StudyError(f"unknown optimiser {o!r}; use one of {', '.join(OPTIMIZERS)}")
    if workers < 1:
        raise StudyError(f"--workers must be >= 1, got {workers}")
    settings = GASettings.from_model(model, **(ga_overrides or {}))
    horizon = float(model.horizon if horizon is None else horizon)
    budget = int(model.ga.get("budget", 4000) if budget is None else budget)
    specs = []
    for v in variants:
        for b in backlash_models:
            for d in backlash_degs:
                for pl in plays:
                    for o in optimizers:
                        for g in (gas if o == "ga" else gas[:1]):
                            for sd in seeds:
                                specs.append(RunSpec(str(Path(model.path).resolve()), v, b, float(d), pl, g, o,
                                                     int(sd), horizon, budget))
    if len(specs) > MAX_RUNS:
        raise StudyError(f"the campaign has {len(specs)} runs, above the limit of {MAX_RUNS}; split it")
    out = _output_folder(out)
    grid = {"horizon_s": horizon, "budget": budget,
            "grid": {"variants": list(variants), "backlash_models": list(backlash_models),
                     "backlash_degs": list(backlash_degs), "plays": list(plays), "gas": list(gas),
                     "optimizers": list(optimizers), "seeds": list(seeds)}}
    with _lock(out):
        return _run_specs(out, specs, model, settings, workers, scheduler, progress, grid)


def _output_folder(out) -> Path:
    """The campaign's folder, created (with ``runs/``) after the arguments were checked."""
    if str(out).strip() == "":
        raise StudyError("--out is empty; name the campaign's folder")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out} is a file, not a folder; choose another --out")
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StudyError(f"cannot create the campaign folder {out}: {exc.strerror}; choose another --out") from None
    return out


class _lock:
    """An exclusive lock on the campaign folder: a second campaign on the same --out stops at once, one line."""

    def __init__(self, out: Path):
        self.path = out / ".lock"

    def __enter__(self):
        import fcntl

        try:
            self.fh = open(self.path, "a+")
        except OSError as exc:
            raise StudyError(f"cannot write in the campaign folder {self.path.parent}: {exc.strerror}") from None
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise StudyError(f"another campaign is running on {self.path.parent}; wait for it to end or choose "
                             "another --out") from None
        return self

    def __exit__(self, *exc):
        self.fh.close()  # closing releases the lock
        return False


def _run_specs(out: Path, specs, model, settings, workers, scheduler, progress, grid) -> pd.DataFrame:
    """Run what is not on disk yet, store each run as it finishes, then the tables and the manifest."""
    code = _code_hash()
    hashes = {s.key: run_hash(s, model.fingerprint, settings, code) for s in specs}
    rows: dict[str, dict] = {}
    todo = []
    for s in specs:
        done = _load_done(out, s, hashes[s.key])
        if done is not None:
            rows[s.key] = done
        else:
            todo.append(s)
    t0 = time.perf_counter()
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="run", file=sys.stderr,
                   desc="campaign", dynamic_ncols=True)
    try:
        if scheduler:
            from distributed import Client

            with Client(scheduler) as client:
                futs = {client.submit(execute_run, s, settings, pure=False): s for s in todo}
                from distributed import as_completed as das_completed

                for fut in das_completed(list(futs)):
                    s = futs[fut]
                    rows[s.key] = _store(out, s, hashes[s.key], fut.result())
                    if bar:
                        bar.update(1)
        elif workers == 1:
            for s in todo:
                rows[s.key] = _store(out, s, hashes[s.key], execute_run(s, settings))
                if bar:
                    bar.update(1)
        else:
            ex = ProcessPoolExecutor(max_workers=workers, initializer=_die_with_parent, initargs=(os.getpid(),))
            try:
                futs = {ex.submit(execute_run, s, settings): s for s in todo}
                for fut in as_completed(futs):
                    s = futs[fut]
                    rows[s.key] = _store(out, s, hashes[s.key], fut.result())
                    if bar:
                        bar.update(1)
            except BaseException:
                # do not wait for the queued runs: what finished is on disk, a rerun resumes
                ex.shutdown(wait=False, cancel_futures=True)
                raise
            ex.shutdown(wait=True)
    finally:
        if bar:
            bar.close()
    df = pd.DataFrame([rows[s.key] for s in specs], columns=list(RESULT_COLUMNS))
    _atomic_frame(df, out / "results.parquet", "parquet")
    _atomic_frame(df, out / "results.csv", "csv")
    manifest = {
        "model_path": model.path, "model_sha256": model.sha256, "model_fingerprint": model.fingerprint,
        "code_version": code_version(), "code_hash": code,
        "packages": package_versions(), "python": sys.version.split()[0], "machine": platform.platform(),
        "settings": asdict(settings), **grid,
        "n_runs": len(specs), "n_computed_now": len(todo), "wall_s_now": time.perf_counter() - t0,
        "workers": workers, "scheduler": scheduler,
    }
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1, default=str))
    return df


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    """Per variant, reading and optimiser: median and spread of the best ITAE, share feasible, median gains."""
    g = df.groupby(["variant", "backlash_model", "backlash_deg", "play", "optimizer", "ga"], dropna=False)
    return g.agg(
        runs=("seed", "count"), itae_median=("itae", "median"),
        itae_q25=("itae", lambda x: x.quantile(0.25)), itae_q75=("itae", lambda x: x.quantile(0.75)),
        itae_min=("itae", "min"), itae_max=("itae", "max"), overshoot_median=("overshoot_pct", "median"),
        feasible_share=("feasible", "mean"), kp=("kp", "median"), ki=("ki", "median"), kp1=("kp1", "median"),
        kd1=("kd1", "median"), n_simulations=("n_simulations", "median"), wall_s=("wall_s", "median"),
    ).reset_index()



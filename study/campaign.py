"""Campaigns: a grid of seeded optimiser runs, resumable, on local workers or Dask.

Each run (variant x backlash model x backlash size x GA reading x optimiser x
seed) is one task. Its result is written atomically to ``runs/<key>.json`` and
its per-generation history to ``histories/<key>.csv`` as soon as it finishes;
a run file carries the hash of everything that determines it (model file,
settings, the code that computes it: :func:`study.run.code_hash`), so a resumed campaign reuses exactly the runs that
are still valid and recomputes the rest. Nothing half-written is ever read:
files appear by ``os.replace`` of a finished temporary file.

Output folder::

    runs/<key>.json        one finished run (gains, metrics, objective, seed, ...)
    histories/<key>.csv    per-generation record of the run
    superseded/<key>.<hash>.json, .csv
                           finished runs of other settings, model or code, set aside
    results.parquet/.csv   the tidy table, one row per run (columns: RESULT_COLUMNS)
    manifest.json          model file hash, code version, package versions, settings
    .lock                  held while a campaign runs on the folder

Finished work is never lost: a run whose stored hash differs from the one
asked for (another ``--generations``, model file or engine) is moved to
``superseded/`` under its hash before the new result takes its place, and
is moved back, not recomputed, when the campaign asks for it again.
``superseded/`` may be deleted by hand at any time.

The executor is local worker processes (``workers``) or a Dask distributed
cluster (``scheduler``, reached within :data:`SCHEDULER_TIMEOUT_S`); the
results are the same bit for bit. A worker that dies, or a scheduler that
cannot be reached, is a :class:`~study.errors.ToolError`; the runs finished
before it are on disk and the same command resumes.
"""

from __future__ import annotations

import itertools
import json
import platform
import subprocess
import sys
import time
from concurrent.futures import as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict
from pathlib import Path

import pandas as pd

from . import __version__
from .atomic import atomic_write, atomic_write_text, check_folder, move, write_error
from .errors import StudyError, ToolError
from .ga import READINGS, GASettings
from .model_spec import load_model
from .optimizers import OPTIMIZERS
from .run import RESULT_COLUMNS, RunSpec, code_hash, execute_run, run_hash
from .scenario import Scenario
from .workers import check_workers, worker_pool

__all__ = ["RESULT_COLUMNS", "RunSpec", "parse_list", "parse_seeds", "run_campaign", "summarise"]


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
SCHEDULER_TIMEOUT_S = 10.0  # how long to try to reach a Dask scheduler before giving up
SUPERSEDED = "superseded"  # the sub-folder of finished runs that other settings replaced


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


def _atomic_frame(df: pd.DataFrame, path: Path, kind: str) -> None:
    if kind == "parquet":
        atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False), make_dirs=True)
    else:
        atomic_write(path, lambda tmp: df.to_csv(tmp, index=False), make_dirs=True)


def _files(out: Path, key: str) -> tuple[Path, Path]:
    """The run file and the history file of the run stored under ``key``."""
    return out / "runs" / f"{key}.json", out / "histories" / f"{key}.csv"


def _set_aside_files(out: Path, key: str, h: str) -> tuple[Path, Path]:
    """Where a superseded run of hash ``h`` is kept."""
    return out / SUPERSEDED / f"{key}.{h}.json", out / SUPERSEDED / f"{key}.{h}.csv"


def _read_run(path: Path):
    """The record of a finished run file (``hash``, ``row``), or None if missing or unreadable."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and "hash" in rec and "row" in rec else None


def _set_aside(out: Path, key: str, h: str | None = None) -> bool:
    """Move the finished run stored under ``key`` (if any, and of a hash other than ``h``) into ``superseded/``.

    Returns True if a run was moved.

    The history goes first: a kill between the two moves leaves the run file,
    which the next store moves after it.
    """
    run, hist = _files(out, key)
    rec = _read_run(run)
    if rec is None or rec["hash"] == h:
        return False  # nothing finished there (a torn file is not work to keep), or this very run
    kept_run, kept_hist = _set_aside_files(out, key, str(rec["hash"]))
    if hist.exists():
        move(hist, kept_hist)
    move(run, kept_run)
    return True


def _store(out: Path, spec: RunSpec, h: str, result: dict) -> tuple[dict, bool]:
    """Write a finished run; returns its row and whether an older run of the key was set aside for it."""
    hist = pd.DataFrame(result["history"])
    hist.insert(0, "key", spec.key)
    set_aside = _set_aside(out, spec.key, h)
    run_path, hist_path = _files(out, spec.key)
    _atomic_frame(hist, hist_path, "csv")
    rec = {"hash": h, "row": result["row"]}
    atomic_write_text(run_path, json.dumps(rec, allow_nan=False, indent=1))
    return result["row"], set_aside


def _load_done(out: Path, spec: RunSpec, h: str) -> tuple[dict | None, bool]:
    """The row of the run of ``spec`` with hash ``h`` if it is on disk (stored or set aside), else None.

    A run found in ``superseded/`` is moved back into place; the second value
    says whether the run stored there before was set aside for it.
    """
    run, hist = _files(out, spec.key)
    rec = _read_run(run)
    if rec is not None and rec["hash"] == h and hist.exists():
        return rec["row"], False
    kept_run, kept_hist = _set_aside_files(out, spec.key, h)
    rec = _read_run(kept_run)
    if rec is None or rec["hash"] != h or not kept_hist.exists():
        return None, False
    moved = _set_aside(out, spec.key, h)  # the run now stored there is kept in its turn
    move(kept_hist, hist)
    move(kept_run, run)
    return rec["row"], moved


def code_version() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+{rev}" if rev else __version__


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
                 workers=1, scheduler=None, progress=True, ga_overrides=None, r0=None) -> pd.DataFrame:
    """Run (or resume) a campaign into folder ``out``; return the tidy results table.

    ``horizon`` (s) and ``r0`` (rad/s) default to the model file's; ``ga_overrides``
    are :class:`~study.ga.GASettings` fields (population, generations, mutation_rate,
    selection_rate, lower, upper). The manifest's ``n_computed_now`` and
    ``n_set_aside_now`` count the runs computed and the stored runs of other
    hashes moved to ``superseded/`` by this call.

    Raises
    ------
    StudyError
        On bad settings, before anything is written.
    ToolError
        A scheduler that cannot be reached (before anything is written) or a worker that died.
    """
    model = load_model(model_path)
    # a value given twice is one grid point: counted twice, it skewed the summary's medians and shares
    variants, backlash_models, backlash_degs, plays, gas, optimizers, seeds = (tuple(dict.fromkeys(x)) for x in (
        variants, backlash_models, backlash_degs, plays, gas, optimizers, seeds))  # 1 and 1.0 are one value
    for v, b, d, p in itertools.product(variants, backlash_models, backlash_degs, plays):
        Scenario.from_model(model, variant=v, backlash_model=b, backlash_deg=d, play=p, horizon=horizon, r0=r0)
    for g in gas:
        if g not in READINGS:
            raise StudyError(f"unknown GA reading {g!r}; use one of {', '.join(READINGS)}")
    for o in optimizers:
        if o not in OPTIMIZERS:
            raise StudyError(f"unknown optimiser {o!r}; use one of {', '.join(OPTIMIZERS)}")
    workers = check_workers(workers)
    settings = GASettings.from_model(model, **(ga_overrides or {}))
    base = Scenario.from_model(model, horizon=horizon, r0=r0)
    horizon, r0 = base.horizon, base.r0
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
                                                     int(sd), horizon, budget, r0))
    if len(specs) > MAX_RUNS:
        raise StudyError(f"the campaign has {len(specs)} runs, above the limit of {MAX_RUNS}; split it")
    out = _check_output_folder(out)
    grid = {"horizon_s": horizon, "r0": r0, "budget": budget,
            "grid": {"variants": list(variants), "backlash_models": list(backlash_models),
                     "backlash_degs": list(backlash_degs), "plays": list(plays), "gas": list(gas),
                     "optimizers": list(optimizers), "seeds": list(seeds)}}
    client = _connect(scheduler) if scheduler else None  # before the folder: an unreachable one leaves nothing
    try:
        _make_output_folder(out)
        with _lock(out):
            return _run_specs(out, specs, model, settings, workers, client, progress, grid | {"scheduler": scheduler})
    finally:
        if client is not None:
            client.close()


def _check_output_folder(out) -> Path:
    """The campaign's folder: not empty, not a file (checked before anything is written)."""
    if str(out).strip() == "":
        raise StudyError("--out is empty; name the campaign's folder")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out} is a file, not a folder; choose another --out")
    return check_folder(out)


def _make_output_folder(out: Path) -> None:
    """Create the folder (with ``runs/``) and check that it takes files; a one-line error otherwise."""
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out / "runs", exc) from None


def _connect(scheduler: str):
    """A Dask client of ``scheduler``, reached within :data:`SCHEDULER_TIMEOUT_S`; one-line errors otherwise."""
    import gc

    from distributed import Client

    try:
        return Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
    except ValueError as exc:  # the address itself: unknown scheme, bad port
        problem: Exception = StudyError(f"--scheduler {scheduler!r} is not a Dask address ({exc}); "
                                        "give one like tcp://HOST:8786")
    except (OSError, TimeoutError) as exc:
        problem = ToolError(f"cannot reach the Dask scheduler {scheduler} within {SCHEDULER_TIMEOUT_S:g} s "
                            f"({exc}); start it, or run without --scheduler")
    # the half-built client must go while its event loop still runs, or its close() stalls the exit
    gc.collect()
    raise problem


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


def _run_specs(out: Path, specs, model, settings, workers, client, progress, grid) -> pd.DataFrame:
    """Run what is not on disk yet, store each run as it finishes, then the tables and the manifest."""
    code = code_hash()
    hashes = {s.key: run_hash(s, model.fingerprint, settings, code) for s in specs}
    rows: dict[str, dict] = {}
    todo = []
    n_set_aside = 0
    for s in specs:
        done, moved = _load_done(out, s, hashes[s.key])
        n_set_aside += moved
        if done is not None:
            rows[s.key] = done
        else:
            todo.append(s)
    t0 = time.perf_counter()
    bar = None
    if progress and todo:
        from tqdm import tqdm

        # a bar only on a terminal (None: tqdm asks the stream), as the GA's and the Monte Carlo's: a log of
        # `make report` took an update a run
        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="run", file=sys.stderr,
                   desc="campaign", dynamic_ncols=True, disable=None)

    def finished(spec, result):
        nonlocal n_set_aside
        rows[spec.key], moved = _store(out, spec, hashes[spec.key], result)
        n_set_aside += moved
        if bar:
            bar.update(1)

    try:
        if client is not None:
            _run_dask(client, todo, settings, finished)
        elif workers == 1:
            for s in todo:
                finished(s, execute_run(s, settings))
        else:
            _run_local(workers, todo, settings, finished, out)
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
        "n_runs": len(specs), "n_computed_now": len(todo), "n_set_aside_now": n_set_aside,
        "wall_s_now": time.perf_counter() - t0, "workers": workers,
    }
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1, default=str))
    return df


def _run_local(workers: int, todo, settings, finished, out: Path) -> None:
    """The runs on local worker processes that end with this one (:mod:`study.workers`); a worker that dies is a
    ToolError. An interrupted campaign drops its queued runs: what finished is on disk, a rerun resumes."""
    try:
        with worker_pool(workers) as ex:
            futs = {ex.submit(execute_run, s, settings): s for s in todo}
            for fut in as_completed(futs):
                finished(futs[fut], fut.result())
    except BrokenProcessPool:
        raise ToolError(f"a campaign worker process died (killed, or out of memory); the finished runs are in "
                        f"{out}, the same command resumes") from None


def _run_dask(client, todo, settings, finished) -> None:
    """The runs on a Dask cluster; a worker lost there is a ToolError."""
    from distributed import KilledWorker
    from distributed import as_completed as das_completed

    futs = {client.submit(execute_run, s, settings, pure=False): s for s in todo}
    try:
        for fut in das_completed(list(futs)):
            finished(futs[fut], fut.result())
    except KilledWorker as exc:
        raise ToolError(f"Dask workers died running a campaign task ({exc}); the scheduler's log has the details, "
                        "the same command resumes") from None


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



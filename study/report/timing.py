"""Wall time of each stage of ``make report``, logged and summarised.

``python -m study.report.timing LOG STAGE -- CMD ...`` runs ``CMD``, appends one
tab-separated row ``run_id, stage, seconds, status, finished_utc`` to ``LOG``
and exits with the command's status. ``run_id`` comes from the environment
variable ``REPORT_RUN_ID`` (the Makefile sets it once per ``make``), so the
summary at the end shows the stages of this run only:
``python -m study.report.timing LOG --summary``.
"""

from __future__ import annotations

import datetime as dt
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

COLUMNS = ("run_id", "stage", "seconds", "status", "finished_utc")


def read_log(path) -> pd.DataFrame:
    """The timing log as a DataFrame (empty, with :data:`COLUMNS`, if there is none)."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.read_csv(path, sep="\t", names=list(COLUMNS), dtype={"run_id": str})


def latest_per_stage(path) -> pd.DataFrame:
    """The last successful time of every stage: what built the files now on disk."""
    df = read_log(path)
    df = df[df["status"] == 0]
    return df.groupby("stage", sort=False).tail(1).reset_index(drop=True)


def run_stage(log: Path, stage: str, cmd: list[str]) -> int:
    t0 = time.perf_counter()
    status = subprocess.call(cmd)
    seconds = time.perf_counter() - t0
    log.parent.mkdir(parents=True, exist_ok=True)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    with open(log, "a") as fh:
        fh.write(f"{os.environ.get('REPORT_RUN_ID', 'manual')}\t{stage}\t{seconds:.2f}\t{status}\t{stamp}\n")
    print(f"[{stage}] {seconds:.1f} s" + ("" if status == 0 else f" (failed, status {status})"), flush=True)
    return status


def summary(log: Path) -> int:
    run_id = os.environ.get("REPORT_RUN_ID", "manual")
    df = read_log(log)
    df = df[df["run_id"] == run_id]
    if df.empty:
        print("make report: everything is up to date; no stage ran.")
        return 0
    width = max(len(s) for s in df["stage"])
    print("make report: time of each stage (s)")
    for _, r in df.iterrows():
        print(f"  {r['stage']:<{width}}  {float(r['seconds']):8.1f}" + ("" if r["status"] == 0 else "  failed"))
    print(f"  {'total':<{width}}  {df['seconds'].astype(float).sum():8.1f}")
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) == 2 and argv[1] == "--summary":
        return summary(Path(argv[0]))
    if len(argv) < 4 or argv[2] != "--":
        print("usage: python -m study.report.timing LOG STAGE -- CMD ... | LOG --summary", file=sys.stderr)
        return 2
    return run_stage(Path(argv[0]), argv[1], argv[3:])


if __name__ == "__main__":
    sys.exit(main())

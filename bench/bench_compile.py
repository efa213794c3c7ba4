"""The kernel's first compile, with numba as it ships and as ``study.jitcache`` mends it.

A fresh clone, ``make test`` and ``make report`` all start with the exact
engine's first compile (numba), and a new user waits for it. Most of the
kernel's pieces are inlined in numba's IR (``inline="always"``), and numba's
inliner copies a callee's IR block by block, each copy with its own memo, and
rebuilds the callee at every call site (``study.jitcache._faster_inlining``);
its SSA pass rewrites every block of a function for each variable assigned
more than once (``study.jitcache._faster_ssa``).
Each compile here runs in a child Python with an empty numba cache of its own,
what :func:`study.engine.compile_kernel` compiles (every piece, both block
widths), numba as shipped and mended alternated, ``--rounds`` times (default 1).

Writes ``bench/results/compile.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from study.atomic import atomic_write  # noqa: E402
from study.jitcache import MENDS_ENV  # noqa: E402

CHILD = "from study.engine import compile_kernel; compile_kernel()"  # it compiles in this child, not a grandchild
NUMBAS = {"as shipped": "plain", "mended (study.jitcache)": ""}


def compile_seconds(mends: str) -> float:
    """Wall time of one first compile of the kernel in a child Python (its start-up included)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
        env[MENDS_ENV] = mends
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", CHILD], env=env, check=True, stdin=subprocess.DEVNULL)
        return time.perf_counter() - t


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1)
    rounds = parser.parse_args().rounds
    rows = []
    for r in range(rounds):
        for label, mends in NUMBAS.items():
            rows.append({"round": r, "numba": label, "seconds": compile_seconds(mends)})
            print(f"round {r}: {label}: {rows[-1]['seconds']:.1f} s", flush=True)
    df = pd.DataFrame(rows)
    atomic_write(ROOT / "bench" / "results" / "compile.csv", lambda tmp: df.to_csv(tmp, index=False), make_dirs=True)
    best = df.groupby("numba", sort=False)["seconds"].min()
    plain = best[next(iter(NUMBAS))]
    print(f"\n| the kernel's first compile | best of {rounds}, s | vs numba as shipped |\n|---|---|---|")
    for label, s in best.items():
        print(f"| numba {label} | {s:.1f} | {plain / s:.2f}x |")


if __name__ == "__main__":
    main()
